"""What each ballistic backend can do: the one table the API, the registry, the CLI and the docs read.

An estimator's name is ``<backend>[_drag][_spin][_bounce]``: the backend (a row of `BACKENDS`),
the physical parameters it ESTIMATES (drag constant k, spin omega) and, with ``_bounce``, a
flight that bounces on a table (`estim.Table`; the backends with a nonlinear motion model).
Which names
exist, which run online or in batch, and which options each takes all follow from
this table; nothing else lists backends.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

from estim.errors import InvalidInputError

PARAMETERS = ("drag", "spin")  # estimable parameters, in the order their suffixes are written
BOUNCE_SUFFIX = "_bounce"      # the last suffix: the flight bounces on a table
ROBUST_KERNELS = (None, "huber", "cauchy")   # robust= of the backends that take one


def check_robust(robust: object) -> None:
    """Raise unless `robust` names a kernel of `ROBUST_KERNELS`."""
    if robust not in ROBUST_KERNELS:
        raise InvalidInputError(f"robust must be None, 'huber' or 'cauchy', got {robust!r}")


@dataclass(frozen=True)
class Capabilities:
    """One backend's row of the table.

    Attributes
    ----------
    name : str
        The backend's name (the first part of an estimator name).
    batch, online : bool
        Whether it solves a whole track at once / runs causally frame by frame.
    estimates : frozenset of {"drag", "spin"}
        The parameters it can estimate (``_drag`` / ``_spin`` names).
    nonlinear_motion : bool
        Whether it takes a motion model with drag, spin or a bounce at all (known or
        estimated); the linear backends take gravity only.
    robust : bool
        Whether it takes a robust kernel (``robust="huber" | "cauchy"``).
    process_noise : bool
        Whether it takes white acceleration noise (``process_noise_q``).
    sensors : {"any", "pixels or points", "2-camera pixels"}
        Which sensor models it takes: any `SensorModel` (it reads measurements through
        the protocol only), the shipped `PixelModel` / `PointModel` (a closed form
        written for them), or a two-camera `PixelModel` (the thesis's method).
    library : str
        What it is built on.
    summary : str
        One line for listings and docs.
    """

    name: str
    batch: bool
    online: bool
    estimates: frozenset[str]
    nonlinear_motion: bool
    robust: bool
    process_noise: bool
    sensors: str
    library: str
    summary: str


ANY, SHIPPED, STEREO = "any", "pixels or points", "2-camera pixels"
_BOTH = frozenset(PARAMETERS)
_NONE: frozenset[str] = frozenset()

BACKENDS: Mapping[str, Capabilities] = MappingProxyType({c.name: c for c in (
    Capabilities("thesis", True, False, _NONE, False, True, False, STEREO, "numpy",
                 "DLT triangulation per frame + the eq. 8.7 regression (Lund 2002)"),
    Capabilities("lsq", True, False, _NONE, False, True, False, SHIPPED, "numpy",
                 "one linear least-squares solve of [p, v] from the raw measurements"),
    Capabilities("kf", True, True, _NONE, False, False, True, ANY, "filterpy",
                 "linear Kalman filter on triangulated points (batch: + RTS smoother)"),
    Capabilities("ekf", True, True, _BOTH, True, False, True, ANY, "filterpy",
                 "extended Kalman filter on the raw measurements"),
    Capabilities("ukf", True, True, _BOTH, True, False, True, ANY, "filterpy",
                 "unscented Kalman filter on the raw measurements"),
    Capabilities("gtsam", True, False, _BOTH, True, True, True, ANY, "gtsam",
                 "batch factor-graph smoothing (Gauss-Newton, LM fallback)"),
    Capabilities("isam2", False, True, _BOTH, True, True, True, ANY, "gtsam",
                 "incremental smoothing, one ISAM2 update per frame"),
    Capabilities("fixed_lag", False, True, _BOTH, True, True, True, ANY, "gtsam",
                 "fixed-lag smoothing (IncrementalFixedLagSmoother)"),
)})

BATCH_BACKENDS: tuple[str, ...] = tuple(n for n, c in BACKENDS.items() if c.batch)
ONLINE_BACKENDS: tuple[str, ...] = tuple(n for n, c in BACKENDS.items() if c.online)


def split_bounce(name: str) -> tuple[str, bool]:
    """(``<backend>[_drag][_spin]``, bounces) of a name with or without the ``_bounce`` suffix."""
    if name.endswith(BOUNCE_SUFFIX):
        return name[:-len(BOUNCE_SUFFIX)], True
    return name, False


def split_name(name: str) -> tuple[str, bool, bool]:
    """(backend, estimates drag, estimates spin) of ``<backend>[_drag][_spin][_bounce]``, unchecked
    (`split_bounce` tells the bounce)."""
    name = split_bounce(name)[0]
    rest, spin = (name[:-5], True) if name.endswith("_spin") else (name, False)
    rest, drag = (rest[:-5], True) if rest.endswith("_drag") else (rest, False)
    return rest, drag, spin


def name_of(backend: str, estimate_drag: bool, estimate_spin: bool, bounce: bool = False) -> str:
    """The estimator name of a backend estimating the given parameters (through a bounce)."""
    return backend + ("_drag" if estimate_drag else "") + ("_spin" if estimate_spin else "") + \
        (BOUNCE_SUFFIX if bounce else "")


def estimator_names(online: bool | None = None, bounce: bool | None = False) -> tuple[str, ...]:
    """Every estimator name (online=True: those with an online form; False: batch), without
    ``_bounce`` (bounce=False, the default), only with it (True) or both (None)."""
    out = []
    for backend, caps in BACKENDS.items():
        if online is not None and not (caps.online if online else caps.batch):
            continue
        for with_bounce in (False, True):
            if (bounce is not None and with_bounce != bounce) or (with_bounce and not caps.nonlinear_motion):
                continue
            for drag in (False, True):
                for spin in (False, True):
                    if {p for p, on in (("drag", drag), ("spin", spin)) if on} <= caps.estimates:
                        out.append(name_of(backend, drag, spin, with_bounce))
    return tuple(out)


def markdown_table() -> str:
    """The table as Markdown (docs/architecture.md shows it; a test keeps the two equal)."""
    yes = {True: "yes", False: "-"}
    lines = ["| backend | batch | online | estimates | drag/spin model | robust | process noise | sensors | built on "
             "| what |", "|---|---|---|---|---|---|---|---|---|---|"]
    for c in BACKENDS.values():
        est = ", ".join(p for p in PARAMETERS if p in c.estimates) or "-"
        lines.append(f"| `{c.name}` | {yes[c.batch]} | {yes[c.online]} | {est} | {yes[c.nonlinear_motion]} | "
                     f"{yes[c.robust]} | {yes[c.process_noise]} | {c.sensors} | {c.library} | {c.summary} |")
    return "\n".join(lines)
