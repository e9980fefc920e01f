"""A campaign of seeded, reproducible attacks on every public function and every `estim` command.

    .venv/bin/python -m tests.fuzz.campaign --json campaign.json        # the whole campaign
    .venv/bin/python -m tests.fuzz.campaign --only cli/ --jobs 2        # the attacks whose id holds "cli/"
    .venv/bin/python -m tests.fuzz.campaign --list                      # the ids, one a line

Each attack runs in a fresh process forked from this one (so a crash, a hang or a change of
directory cannot leak into the next), in its own scratch folder, under a deadline
(`TIMEOUT_S`, 10 s; the commands whose valid run takes seconds get `COMMAND_DEADLINES`, the
attacks that start interpreters `PROCESS_TIMEOUT_S`); the process group is killed at the deadline
and the attack is a hang. The attacks are generated from tables
(hostile values per kind of argument, damaged variants per file, options per command), so
each has a stable id, e.g. ``api/estimate_ballistic/sigma_px=nan``, and the seed of its random
numbers is the CRC-32 of that id: the same attacks, with the same data, on every run.

Each ends in one class:

- ``well``: ``refused`` (an `estim.errors.EstimError`, or a command's status 2 with the one
  line ``estim: error: ...``), or ``correct`` (a result checked against a reference: a finite
  estimate within a tolerance of the truth, a file read back equal to what was written, a
  command's status 0 with its outputs whole and every file the user had untouched);
- ``bad``: ``raw-exception`` (any other exception: a traceback for a user), ``silent-accept``
  (a value that must be refused was taken), ``silent-nan`` / ``wrong-answer`` (a result that
  is not finite or not near the truth), ``data-loss`` (a file the user had changed or removed,
  or a temporary left behind), ``cli-output`` (a command's status is not 0/2/130 or its error is
  not one line), ``hang`` (killed at the deadline) or ``crash`` (the process died); ``harness``
  is a defect of the campaign itself (none is expected).

The report (``--json``) holds the totals by class, kind and group, and every attack with
its verdict; the bad ones are printed, each with the file of a known open defect
(`KNOWN_OPEN`). docs/hardening.md describes the campaign and its totals.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
os.environ.setdefault("MPLBACKEND", "Agg")

import argparse
import contextlib
import dataclasses
import io
import json
import math
import re
import shutil
import signal
import sys
import tempfile
import time
import traceback
import warnings
import zlib
from collections import Counter
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
TIMEOUT_S = 10.0
PROCESS_TIMEOUT_S = 40.0
LUND = ROOT / "datasets" / "lund2002_seed0.npz"


# ====================================================================== verdicts
@dataclasses.dataclass(frozen=True)
class Verdict:
    cls: str      # "well" | "bad"
    kind: str     # refused, correct | raw-exception, silent-accept, silent-nan, wrong-answer, data-loss, ...
    detail: str = ""


def well(kind: str, detail: str = "") -> Verdict:
    return Verdict("well", kind, detail)


def bad(kind: str, detail: str) -> Verdict:
    return Verdict("bad", kind, detail)


class Bad(Exception):
    """Raised by a check: the attack found a defect of this kind."""

    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(detail)
        self.kind = kind
        self.detail = detail


def _where(exc: BaseException) -> str:
    """The innermost frame of estim / estim_cli / sim where `exc` was raised, else the innermost."""
    frames = traceback.extract_tb(exc.__traceback__)
    ours = [f for f in frames if any(f"/{p}/" in f.filename for p in ("estim", "estim_cli", "sim"))
            and "/tests/" not in f.filename]
    f = (ours or frames or [None])[-1]
    if f is None:
        return "?"
    name = f.filename
    with contextlib.suppress(ValueError):
        name = str(Path(name).resolve().relative_to(ROOT))
    return f"{name}:{f.lineno} in {f.name}"


def _short(value: Any, n: int = 160) -> str:
    text = repr(value)
    return text if len(text) <= n else text[: n - 3] + "..."


def raw(exc: BaseException) -> Verdict:
    return bad("raw-exception", f"{type(exc).__name__}: {_short(str(exc), 300)} [{_where(exc)}]")


def finite_tree(value: Any, depth: int = 0) -> str | None:
    """None if every number reachable in `value` is finite, else what is not."""
    if depth > 4 or value is None or isinstance(value, (str, bytes, bool, Path)):
        return None
    if isinstance(value, (float, int, np.floating, np.integer)):
        return None if math.isfinite(float(value)) else f"a non-finite number {value!r}"
    if isinstance(value, np.ndarray):
        if value.dtype.kind in "fc" and not np.isfinite(value).all():
            return f"an array {value.shape} holding {int((~np.isfinite(value)).sum())} non-finite values"
        return None
    if isinstance(value, (list, tuple)):
        for i, v in enumerate(value[:64]):
            why = finite_tree(v, depth + 1)
            if why:
                return f"[{i}]: {why}"
        return None
    if isinstance(value, dict):
        for k, v in list(value.items())[:64]:
            why = finite_tree(v, depth + 1)
            if why:
                return f"[{k!r}]: {why}"
        return None
    if dataclasses.is_dataclass(value):
        if getattr(value, "status", "ok") != "ok":
            return None   # a result that says it has no answer (NaN fields are its "missing")
        for f in dataclasses.fields(value):
            if f.name.startswith("_"):
                continue  # private caches (a camera's _r2_max = inf: no distortion limit)
            if f.name == "size_m" and type(value).__name__ == "Table":
                continue  # an unbounded table is (inf, inf)
            if f.name in ("info", "model", "anchors", "rollout", "report"):
                continue
            why = finite_tree(getattr(value, f.name, None), depth + 1)
            if why:
                return f".{f.name}: {why}"
    return None


def judge(fn: Callable[[], Any], expect: str = "either", check: Callable[[Any], None] | None = None,
          allow_nan: bool = False) -> Verdict:
    """Run `fn`: an EstimError is `refused`; any other exception is `raw-exception`; a result is
    `silent-accept` when `expect` is "refuse", else checked (finite, then `check`, which raises `Bad`)."""
    from estim.errors import EstimError

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            value = fn()
    except EstimError as exc:
        if not str(exc).strip():
            return bad("raw-exception", f"{type(exc).__name__} without a message [{_where(exc)}]")
        return well("refused", f"{type(exc).__name__}: {_short(str(exc), 200)}")
    except Bad as b:
        return bad(b.kind, b.detail)
    except RecursionError as exc:
        return raw(exc)
    except Exception as exc:  # noqa: BLE001 - the point: anything else is a defect
        return raw(exc)
    if expect == "refuse":
        return bad("silent-accept", f"returned {_short(value)}")
    flags = getattr(value, "flags", ())
    flagged = isinstance(flags, (tuple, list, set, frozenset)) and bool(set(flags) & FLAGS_OF_DOUBT)
    why = None if allow_nan or flagged else finite_tree(value)
    if why:
        return bad("silent-nan", f"returned {why}")
    if check is not None:
        try:
            check(value)
        except Bad as b:
            return bad(b.kind, b.detail)
        except Exception as exc:  # noqa: BLE001 - the library's result broke the check
            return raw(exc)
    return well("correct", _short(value, 120))


# ====================================================================== attacks
@dataclasses.dataclass
class Ctx:
    """What an attack gets: its scratch folder, its seed and random numbers, the fixtures."""

    dir: Path
    seed: int
    rng: np.random.Generator


@dataclasses.dataclass
class Attack:
    id: str
    fn: Callable[[Ctx], Verdict]
    timeout_s: float = TIMEOUT_S
    heavy: bool = False        # starts interpreters or runs a long command: left out of the quick subset

    @property
    def group(self) -> str:
        return self.id.split("/", 1)[0]


ATTACKS: list[Attack] = []


def add(attack_id: str, fn: Callable[[Ctx], Verdict], *, timeout_s: float = TIMEOUT_S, heavy: bool = False) -> None:
    if any(a.id == attack_id for a in ATTACKS[-400:]):
        raise ValueError(f"attack id {attack_id} twice")
    ATTACKS.append(Attack(attack_id, fn, timeout_s, heavy))


def seed_of(attack_id: str) -> int:
    return zlib.crc32(attack_id.encode())


# ====================================================================== runner
def _child(attack: Attack, scratch: Path, out: Path) -> None:
    """In the forked process: run one attack, write its verdict, exit without cleanup."""
    code = 0
    try:
        os.setpgid(0, 0)
        os.chdir(scratch)
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        seed = seed_of(attack.id)
        v = attack.fn(Ctx(scratch, seed, np.random.default_rng(seed)))
        if not isinstance(v, Verdict):
            v = bad("harness", f"the attack returned {v!r}")
    except Bad as b:
        v = bad(b.kind, b.detail)
    except BaseException as exc:  # noqa: BLE001 - the harness itself must report, never die silently
        v = Verdict("bad", "harness", f"{type(exc).__name__}: {exc} [{_where(exc)}]")
        code = 1
    try:
        out.write_text(json.dumps(dataclasses.asdict(v)), encoding="utf-8")
    finally:
        os._exit(code)


def run_attacks(attacks: list[Attack], jobs: int = 2, progress: bool = True,
                timeout_scale: float = 1.0) -> list[dict[str, Any]]:
    """Run `attacks`, `jobs` at a time, each in its own forked process; their results in order."""
    base = Path(tempfile.mkdtemp(prefix="estim-campaign-"))
    os.chmod(base, 0o777)      # an attack may drop root (`as_nobody`) and must still write its verdict
    results: dict[int, dict[str, Any]] = {}
    running: dict[int, tuple[int, Attack, float, Path]] = {}
    queue = list(enumerate(attacks))
    queue.reverse()
    sys.stdout.flush()
    sys.stderr.flush()
    t_start = time.monotonic()
    try:
        while queue or running:
            while queue and len(running) < jobs:
                i, a = queue.pop()
                scratch = base / f"a{i:05d}"
                scratch.mkdir()
                os.chmod(scratch, 0o777)
                pid = os.fork()
                if pid == 0:
                    _child(a, scratch, base / f"v{i:05d}.json")
                running[pid] = (i, a, time.monotonic(), scratch)
            pid, status = os.waitpid(-1, os.WNOHANG)
            if pid == 0:
                time.sleep(0.005)
                now = time.monotonic()
                for p, (i, a, t0, scratch) in list(running.items()):
                    if now - t0 > a.timeout_s * timeout_scale:
                        with contextlib.suppress(ProcessLookupError, PermissionError):
                            os.killpg(p, signal.SIGKILL)
                        with contextlib.suppress(ProcessLookupError, PermissionError):
                            os.kill(p, signal.SIGKILL)
                        os.waitpid(p, 0)
                        del running[p]
                        results[i] = _result(a, bad("hang", f"still running after {a.timeout_s * timeout_scale:g} s"),
                                             now - t0)
                        _done(results[i], len(results), len(attacks), progress)
                        _cleanup(scratch)
                continue
            if pid not in running:
                continue
            i, a, t0, scratch = running.pop(pid)
            vfile = base / f"v{i:05d}.json"
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(pid, signal.SIGKILL)   # anything the attack left running
            if vfile.exists():
                v = Verdict(**json.loads(vfile.read_text(encoding="utf-8")))
            elif os.WIFSIGNALED(status):
                v = bad("crash", f"the process died of signal {os.WTERMSIG(status)}")
            else:
                v = bad("crash", f"the process exited {os.WEXITSTATUS(status)} without a verdict")
            results[i] = _result(a, v, time.monotonic() - t0)
            _done(results[i], len(results), len(attacks), progress)
            _cleanup(scratch)
    finally:
        for p in running:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(p, signal.SIGKILL)
        shutil.rmtree(base, ignore_errors=True)
    if progress:
        print(f"\n{len(attacks)} attacks in {time.monotonic() - t_start:.0f} s", file=sys.stderr)
    return [results[i] for i in range(len(attacks))]


def _cleanup(folder: Path) -> None:
    undo_unwritable(folder)
    for p in [folder, *folder.rglob("*")]:
        with contextlib.suppress(OSError):
            if p.is_dir() and not p.is_symlink():
                os.chmod(p, 0o777)
    shutil.rmtree(folder, ignore_errors=True)


def _result(a: Attack, v: Verdict, seconds: float) -> dict[str, Any]:
    return {"id": a.id, "group": a.group, "class": v.cls, "kind": v.kind, "detail": v.detail,
            "seconds": round(seconds, 3)}


def _done(r: dict[str, Any], n: int, total: int, progress: bool) -> None:
    if not progress:
        return
    if r["class"] == "bad":
        print(f"\rBAD {r['id']}: {r['kind']}: {r['detail']}", file=sys.stderr)
    print(f"\r{n}/{total}", end="", file=sys.stderr, flush=True)


# Defects the campaign finds in code this campaign's fixes may not touch (other owners): (attack id
# prefix, where the defect lives). They count as bad in every total; the pytest subset
# (tests/fuzz/test_campaign.py) leaves them out of its assertions so that it guards the rest.
KNOWN_OPEN: list[tuple[str, str]] = []


def known_open(attack_id: str) -> str | None:
    """Where the known defect an attack finds lives (`KNOWN_OPEN`), or None."""
    return next((where for prefix, where in KNOWN_OPEN if attack_id.startswith(prefix)), None)


def summarise(results: list[dict[str, Any]]) -> dict[str, Any]:
    n = len(results)
    n_well = sum(r["class"] == "well" for r in results)
    by_group: dict[str, Counter] = {}
    for r in results:
        by_group.setdefault(r["group"], Counter())[r["class"]] += 1
    return {
        "attacks": n,
        "well": n_well,
        "bad": n - n_well,
        "well_fraction": round(n_well / n, 4) if n else None,
        "by_class_kind": dict(sorted(Counter(f"{r['class']}:{r['kind']}" for r in results).items())),
        "by_group": {g: dict(c) for g, c in sorted(by_group.items())},
        "bad_cases": [{**r, "known_open": known_open(r["id"])} for r in results if r["class"] == "bad"],
        "bad_not_known": sum(r["class"] == "bad" and known_open(r["id"]) is None for r in results),
        "slowest": sorted(results, key=lambda r: -r["seconds"])[:10],
    }


# ====================================================================== fixtures
# Built in the parent (numpy and estim only, nothing that starts a thread), inherited by every attack.
FIX: dict[str, Any] = {}


def fixtures() -> dict[str, Any]:
    """The rigs, tracks, truth and files the attacks use (built once)."""
    if FIX:
        return FIX
    import estim
    from estim.ballistic.models import BallisticModel

    K = np.array([[800.0, 0.0, 640.0], [0.0, 800.0, 360.0], [0.0, 0.0, 1.0]])
    cams = (estim.Camera.look_at(K, (0.0, -4.0, 1.5), (0.0, 1.0, 1.2), (1280, 720), name="a"),
            estim.Camera.look_at(K, (3.5, -1.0, 1.8), (0.0, 1.0, 1.2), (1280, 720), name="b"))
    x0 = np.array([-0.5, 0.0, 1.0, 3.0, 2.0, 3.0])
    t = np.arange(0.0, 0.6, 1.0 / 50.0)
    model = BallisticModel()
    p = np.array([model.propagate(x0, ti)[:3] for ti in t])
    rng = np.random.default_rng(20240601)
    uv = np.stack([c.project(p) for c in cams], axis=1) + 0.5 * rng.standard_normal((t.size, 2, 2))
    pts = p + 0.003 * rng.standard_normal(p.shape)
    FIX.update(K=K, cams=cams, rig=estim.Rig(list(cams)), stereo=estim.StereoRig(*cams), x0=x0, t=t, p=p,
               uv=uv, pts=pts, model=model, track=estim.PixelTrack(t, uv), points=estim.PointTrack(t, pts),
               plane=estim.Plane.x_equals(1.0))
    return FIX


def remove_fixtures() -> None:
    """Remove the fixture files' folder (`fixture_files`), made once per run."""
    folder = FIX.pop("files", None)
    if folder is not None:
        shutil.rmtree(folder, ignore_errors=True)


def truth_at(t_s: float) -> np.ndarray:
    f = fixtures()
    return f["model"].propagate(f["x0"], t_s)


def near_truth(tol_m: float, t_s: float = 0.3, t_est_s: float | None = None) -> Callable[[Any], None]:
    """A check: the estimate's position at `t_est_s` (its clock; default `t_s`) within `tol_m` of
    the true flight's at `t_s`."""
    def check(est: Any) -> None:
        if est is None:
            raise Bad("wrong-answer", "no estimate (None) from a usable track")
        mean, cov = est.state_at(t_s if t_est_s is None else t_est_s)
        err = float(np.linalg.norm(np.asarray(mean)[:3] - truth_at(t_s)[:3]))
        sd = float(np.sqrt(max(np.trace(np.asarray(cov)[:3, :3]), 0.0)))
        if not math.isfinite(err) or (err > tol_m and err > 5.0 * sd):
            raise Bad("wrong-answer", f"position at t = {t_s} s is {err:.3g} m from the truth (tolerance {tol_m} m; "
                                      f"the estimate's own sd {sd:.2g} m)")
        if not np.isfinite(np.asarray(cov)).all():
            raise Bad("silent-nan", "the covariance is not finite")
    return check


# ====================================================================== main
def _import_everything() -> None:
    """Import the heavy modules once, in the parent, so that each forked attack starts fast."""
    import importlib.readers
    import importlib.resources  # noqa: F401

    import estim
    import estim.ballistic
    import estim.evaluation
    import estim.flights
    import estim.io
    import estim.jacnet
    import estim.recording  # noqa: F401
    import estim_cli.app  # noqa: F401
    with contextlib.suppress(ImportError):
        import gtsam  # noqa: F401
    with contextlib.suppress(ImportError):
        import sim.analytic
        import sim.scenario  # noqa: F401


def build() -> list[Attack]:
    """Every attack, in a stable order."""
    if ATTACKS:
        return ATTACKS
    fixtures()
    jacnet_fixture()
    flights_priors()
    fixture_files()
    for section in SECTIONS:
        section()
    return ATTACKS


SECTIONS: list[Callable[[], None]] = []


def section(fn: Callable[[], None]) -> Callable[[], None]:
    SECTIONS.append(fn)
    return fn


def select(attacks: list[Attack], only: Iterable[str] = (), quick: int = 0) -> list[Attack]:
    """The attacks whose id holds one of `only` (all if empty); with `quick` = k, every k-th light one."""
    chosen = [a for a in attacks if not only or any(s in a.id for s in only)]
    if quick:
        chosen = [a for a in chosen if not a.heavy and seed_of(a.id) % quick == 0]
    return chosen


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.fuzz.campaign", description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, help="write the report here")
    ap.add_argument("--only", action="append", default=[], help="run the attacks whose id holds this (repeatable)")
    ap.add_argument("--quick", type=int, default=0, metavar="K", help="every K-th light attack only")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--list", action="store_true", help="print the attack ids and stop")
    ap.add_argument("--timeout-scale", type=float, default=1.0, help="multiply every deadline (a slow machine)")
    args = ap.parse_args(argv)
    xdg = None
    if "XDG_CONFIG_HOME" not in os.environ:     # the rerun CLI writes its config there, not in ~/.config
        xdg = tempfile.mkdtemp(prefix="estim-campaign-xdg-")
        os.environ["XDG_CONFIG_HOME"] = xdg
    try:
        _import_everything()
        attacks = select(build(), args.only, args.quick)
        if args.list:
            print("\n".join(a.id for a in attacks))
            print(f"{len(attacks)} attacks", file=sys.stderr)
            return 0
        results = run_attacks(attacks, jobs=args.jobs, timeout_scale=args.timeout_scale)
    finally:
        remove_fixtures()
        if xdg is not None:
            shutil.rmtree(xdg, ignore_errors=True)
    report = summarise(results)
    print(f"{report['attacks']} attacks: {report['well']} handled well, {report['bad']} bad "
          f"({100 * (report['well_fraction'] or 0):.2f} % well)")
    for k, n in report["by_class_kind"].items():
        print(f"  {n:5d}  {k}")
    for r in report["bad_cases"]:
        owner = f"  [known, {r['known_open']}]" if r["known_open"] else ""
        print(f"BAD {r['id']}: {r['kind']}: {r['detail']}{owner}")
    print(f"{report['bad_not_known']} bad case(s) not in KNOWN_OPEN")
    if args.json:
        args.json.write_text(json.dumps({**report, "results": results}, indent=1), encoding="utf-8")
    return 0


# ====================================================================== sections
# SECTIONS-BEGIN
# ---------------------------------------------------------------------- hostile scalars
class _Opaque:
    def __repr__(self) -> str:
        return "<object>"


OPAQUE = _Opaque()
# (label, value): what a user or a messy file passes where one number belongs
HOSTILE_NUMBERS: list[tuple[str, Any]] = [
    ("None", None), ("str", "1.5"), ("empty-str", ""), ("bool", True), ("complex", 1 + 2j),
    ("nested-list", [[1.0]]), ("list2", [1.0, 2.0]), ("array2", np.array([1.0, 2.0])), ("object", OPAQUE),
    ("nan", math.nan), ("inf", math.inf), ("-inf", -math.inf), ("neg", -1.0), ("zero", 0.0),
    ("huge", 1e308), ("tiny", 1e-300), ("np.float32", np.float32(0.5)),
]
HOSTILE_COUNTS: list[tuple[str, Any]] = [
    ("None", None), ("str", "3"), ("bool", True), ("complex", 3 + 0j), ("nested-list", [[3]]),
    ("nan", math.nan), ("inf", math.inf), ("neg", -1), ("zero", 0), ("fraction", 2.5),
    ("float-int", 3.0), ("np.int64", np.int64(3)), ("big-int", 10**30),
]
_TYPE_LABELS = {"str", "empty-str", "bool", "complex", "nested-list", "list2", "array2", "object"}


def expectation(kind: str, optional: bool, label: str) -> str:
    """"refuse" when `label`'s value must be refused by an argument of `kind`, else "either".

    Kinds: pos (finite > 0), nonneg (finite >= 0), finite, prob (in (0, 1)), unit (in [0, 1]),
    count (integer >= 1), index (integer >= 0)."""
    if label == "None":
        return "either" if optional else "refuse"
    if label == "inf" and kind.endswith("+inf"):
        return "either"   # no limit
    kind = kind.removesuffix("+inf")
    if label in _TYPE_LABELS or label in ("nan", "inf", "-inf"):
        return "refuse"
    if kind in ("count", "index"):
        if label == "fraction":
            return "refuse"
        if label == "neg" or (label == "zero" and kind == "count"):
            return "refuse"
        return "either"
    if label == "neg":
        return "either" if kind == "finite" else "refuse"
    if label == "zero":
        return "refuse" if kind in ("pos", "prob") else "either"
    if label == "huge" and kind in ("prob", "unit"):
        return "refuse"
    return "either"


def scalar_targets() -> list[tuple[str, str, str, bool, Callable[[Any], Any]]]:
    """(function, parameter, kind, optional, call(value)) for every public scalar argument."""
    import estim
    from estim import evaluation as ev
    from estim.ballistic import OutlierPolicy, ParamPrior, PhysicalBounce, Table
    from estim.ballistic.models import BallisticModel

    f = fixtures()
    rig, track, points, plane = f["rig"], f["track"], f["points"], f["plane"]

    def est(**kw: Any) -> Any:
        method = kw.pop("method", "gtsam")
        return estim.estimate_ballistic(rig, track, method, **kw)

    def online(method: str = "isam2", **kw: Any) -> Any:
        tk = estim.OnlineTracker(rig, method, **kw)
        e = None
        for t, z in zip(track.t_s, track.uv_px):
            e = tk.update(t, z) or e
        return e

    def update_t(v: Any) -> Any:
        tk = estim.OnlineTracker(rig, "ekf", sigma_px=0.5)
        for t, z in zip(track.t_s[:5], track.uv_px[:5]):
            tk.update(t, z)
        return tk.update(v, track.uv_px[5])

    def policy(**kw: Any) -> Any:
        return est(policy=OutlierPolicy(**kw))

    cam = f["cams"][0]
    e0: dict[str, Any] = {}

    def base_est() -> Any:
        if "e" not in e0:
            e0["e"] = estim.estimate_ballistic(rig, track, "ekf", sigma_px=0.5)
        return e0["e"]

    def crlb(name: str, **kw: Any) -> Any:
        fn = getattr(estim, name)
        args = [rig, f["t"], f["x0"], kw.pop("sigma_px", 0.5)]
        if name == "crlb_crossing":
            args.append(plane)
        return fn(*args, **kw)

    def net_pos(**kw: Any) -> Any:
        from estim.jacnet import position
        net, plant = jacnet_fixture()
        target = plant.visual(np.asarray(net.node_q)[len(net.node_q) // 2] + 0.01)
        return position(net, target, plant, **kw)

    def learning(**kw: Any) -> Any:
        from estim.jacnet import LearningNetwork, LearningOptions
        net, plant = jacnet_fixture()
        ln = LearningNetwork(net, LearningOptions(**kw))
        target = plant.visual(np.asarray(net.node_q)[len(net.node_q) // 2] + 0.01)
        return ln.position(target, plant)

    def predict(**kw: Any) -> Any:
        from estim.flights import predict_crossing
        return predict_crossing(flights_track(), flights_priors(), backend="lm", **kw)

    ppos, pnn, pfin, pprob, pcount, pidx = "pos", "nonneg", "finite", "prob", "count", "index"
    return [
        ("estimate_ballistic", "sigma_px", ppos, True, lambda v: est(sigma_px=v)),
        ("estimate_ballistic", "g", pfin, False, lambda v: est(g=v)),
        ("estimate_ballistic", "drag", pnn, True, lambda v: est(method="ekf", sigma_px=0.5, drag=v)),
        ("estimate_ballistic", "magnus_k", pnn, False, lambda v: est(method="ukf", sigma_px=0.5, magnus_k=v)),
        ("estimate_ballistic", "process_noise_q", pnn, False,
         lambda v: est(method="kf", sigma_px=0.5, process_noise_q=v)),
        ("estimate_ballistic", "time_offset_sd_s", ppos, False,
         lambda v: est(sigma_px=0.5, time_offsets="estimate", time_offset_sd_s=v)),
        ("estimate_ballistic/ukf", "sigma_px", ppos, True, lambda v: est(method="ukf", sigma_px=v)),
        ("estimate_ballistic/lsq", "sigma_px", ppos, True, lambda v: est(method="lsq", sigma_px=v)),
        ("estimate_ballistic/thesis", "g", pfin, False, lambda v: est(method="thesis", g=v)),
        ("OnlineTracker", "sigma_px", ppos, True, lambda v: online(sigma_px=v)),
        ("OnlineTracker", "lag_s", ppos, False, lambda v: online("fixed_lag", sigma_px=0.5, lag_s=v)),
        ("OnlineTracker", "process_noise_q", pnn, False, lambda v: online("ekf", sigma_px=0.5, process_noise_q=v)),
        ("OnlineTracker", "time_offset_sd_s", ppos, False,
         lambda v: online(sigma_px=0.5, time_offsets="estimate", time_offset_sd_s=v)),
        ("OnlineTracker.update", "t_s", pfin, False, update_t),
        ("OnlineTracker.refine", "iterations", pidx, False,
         lambda v: _refined(estim.OnlineTracker(rig, "isam2", sigma_px=0.5), track, v)),
        ("PointModel", "sigma_m", ppos, False,
         lambda v: estim.estimate_ballistic(estim.PointModel(sigma_m=v), points, "kf")),
        ("PixelModel", "sigma_px", ppos, False,
         lambda v: estim.estimate_ballistic(estim.PixelModel(rig, sigma_px=v), track, "ekf")),
        ("BallisticModel", "g", pfin, False, lambda v: BallisticModel(g=v).propagate(f["x0"], 0.1)),
        ("BallisticModel", "drag_k_per_m", pnn, False,
         lambda v: BallisticModel(drag_k_per_m=v).propagate(f["x0"], 0.1)),
        ("BallisticModel", "max_step_s", ppos, False,
         lambda v: BallisticModel(drag_k_per_m=0.1, max_step_s=v).propagate(f["x0"], 0.1)),
        ("BallisticModel", "magnus_k", pnn, False, lambda v: BallisticModel(magnus_k=v).propagate(f["x0"], 0.1)),
        ("BallisticModel.propagate", "dt_s", pfin, False, lambda v: BallisticModel().propagate(f["x0"], v)),
        ("OutlierPolicy", "gate_probability", pprob, False, lambda v: policy(gate_probability=v)),
        ("OutlierPolicy", "max_refused_in_a_row", pcount, False, lambda v: policy(max_refused_in_a_row=v)),
        ("OutlierPolicy", "max_gap_s", "pos+inf", False, lambda v: policy(max_gap_s=v)),
        ("OutlierPolicy", "n_init_frames", pcount, False, lambda v: policy(n_init_frames=v)),
        ("OutlierPolicy", "init_window", pcount, False, lambda v: policy(init_window=v)),
        ("ParamPrior", "drag_std_per_m", ppos, False,
         lambda v: est(method="ukf_drag", sigma_px=0.5, prior=ParamPrior(drag_std_per_m=v))),
        ("ParamPrior", "drag_mean_per_m", pfin, False,
         lambda v: est(method="ukf_drag", sigma_px=0.5, prior=ParamPrior(drag_mean_per_m=v))),
        ("ParamPrior", "spin_std_radps", ppos, False,
         lambda v: est(method="ukf_spin", sigma_px=0.5, magnus_k=1e-3, prior=ParamPrior(spin_std_radps=v))),
        ("PhysicalBounce", "restitution", "unit", False,
         lambda v: BallisticModel(table=Table.level(0.0, bounce=PhysicalBounce(restitution=v))).propagate(
             np.r_[0.0, 0.0, 0.3, 1.0, 0.0, -2.0], 0.4)),
        ("PhysicalBounce", "friction", pnn, False,
         lambda v: BallisticModel(table=Table.level(0.0, bounce=PhysicalBounce(friction=v))).propagate(
             np.r_[0.0, 0.0, 0.3, 1.0, 0.0, -2.0], 0.4)),
        ("PhysicalBounce", "restitution_std", ppos, False, lambda v: PhysicalBounce(restitution_std=v)),
        ("Table.level", "z_m", pfin, False, lambda v: Table.level(v).gap(np.r_[0.0, 0.0, 1.0])),
        ("Table.level", "ball_radius_m", ppos, False, lambda v: Table.level(0.0, ball_radius_m=v).contact_offset_m),
        ("Table.on_table", "margin_m", pnn, False, lambda v: Table.level(0.0).on_table(np.r_[0.1, 0.1, 0.0], v)),
        ("Plane.x_equals", "x_m", pfin, False, lambda v: estim.Plane.x_equals(v).signed_distance(np.zeros(3))),
        ("Camera.in_image", "margin_px", pfin, False, lambda v: cam.in_image(np.array([[10.0, 10.0]]), v)),
        ("Camera.back_project", "depth_m", ppos, False, lambda v: cam.back_project(np.array([640.0, 360.0]), v)),
        ("triangulate", "min_angle_rad", pnn, False,
         lambda v: estim.triangulate(rig, f["uv"][:3], min_angle_rad=v)),
        ("triangulation_covariance", "sigma_px", ppos, False,
         lambda v: estim.triangulation_covariance(rig, f["p"][:3], v)),
        ("crlb_track", "sigma_px", ppos, True, lambda v: crlb("crlb_track", sigma_px=v)),
        ("crlb_track", "g", pfin, False, lambda v: crlb("crlb_track", g=v)),
        ("crlb_crossing", "sigma_px", ppos, True, lambda v: crlb("crlb_crossing", sigma_px=v)),
        ("crlb_crossing", "drag_k_per_m", pnn, False, lambda v: crlb("crlb_crossing", drag_k_per_m=v)),
        ("crlb_time_offsets", "sigma_px", ppos, True, lambda v: crlb("crlb_time_offsets", sigma_px=v)),
        ("crlb_time_offsets", "time_offset_sd_s", ppos, True,
         lambda v: crlb("crlb_time_offsets", time_offset_sd_s=v)),
        ("crlb_time_offsets", "t_state_s", pfin, True, lambda v: crlb("crlb_time_offsets", t_state_s=v)),
        ("BallisticEstimate.state_at", "t_s", pfin, False, lambda v: base_est().state_at(v)),
        ("BallisticEstimate.crossing", "after_t_s", pfin, True, lambda v: base_est().crossing(plane, after_t_s=v)),
        ("evaluation.wilson_interval", "k", pidx, False, lambda v: ev.wilson_interval(v, 10)),
        ("evaluation.wilson_interval", "n", pcount, False, lambda v: ev.wilson_interval(1, v)),
        ("evaluation.wilson_interval", "z", ppos, False, lambda v: ev.wilson_interval(3, 10, v)),
        ("evaluation.chi2_mean_interval", "dof", pcount, False, lambda v: ev.chi2_mean_interval(v, 20)),
        ("evaluation.chi2_mean_interval", "n", pcount, False, lambda v: ev.chi2_mean_interval(2, v)),
        ("evaluation.chi2_mean_interval", "probability", pprob, False,
         lambda v: ev.chi2_mean_interval(2, 20, v)),
        ("evaluation.region_radius2", "dof", pcount, False, lambda v: ev.region_radius2(v)),
        ("evaluation.region_radius2", "probability", pprob, False, lambda v: ev.region_radius2(2, v)),
        ("evaluation.coverage", "probability", pprob, False, lambda v: ev.coverage([0.5, 1.0, 9.0], 2, v)),
        ("evaluation.consistency", "probability", pprob, False, lambda v: ev.consistency([0.5, 1.0, 3.0], 2, v)),
        ("evaluation.consistency", "dof", pcount, False, lambda v: ev.consistency([0.5, 1.0, 3.0], v)),
        ("evaluation.bootstrap_interval", "n_boot", pcount, False,
         lambda v: ev.bootstrap_interval([1.0, 2.0, 3.0, 4.0], np.mean, np.random.default_rng(0), v)),
        ("evaluation.bootstrap_interval", "level", pprob, False,
         lambda v: ev.bootstrap_interval([1.0, 2.0, 3.0, 4.0], np.mean, np.random.default_rng(0), 200, v)),
        ("evaluation.bootstrap_rmse_interval", "n_boot", pcount, False,
         lambda v: ev.bootstrap_rmse_interval(np.ones(5), np.random.default_rng(0), v)),
        ("evaluation.paired_bootstrap", "n_boot", pcount, False,
         lambda v: ev.paired_bootstrap([1.0, 2.0, 3.0], [1.5, 2.0, 2.5], np.random.default_rng(0), v)),
        ("evaluation.efficiency", "rmse_value", pnn, False, lambda v: ev.efficiency(v, 1.0)),
        ("evaluation.efficiency", "bound_rms", ppos, False, lambda v: ev.efficiency(1.0, v)),
        ("recording.covariance_ellipsoid", "n_sigma", ppos, False,
         lambda v: _rec().covariance_ellipsoid(np.eye(3) * 1e-4, v)),
        ("recording.ellipse_points", "n", pcount, False,
         lambda v: _rec().ellipse_points(np.zeros(2), np.eye(2), 3.0, v)),
        ("recording.circle_in_plane", "radius_m", ppos, False,
         lambda v: _rec().circle_in_plane(plane, np.r_[1.0, 0.0, 1.0], v)),
        ("recording.circle_in_plane", "n", pcount, False,
         lambda v: _rec().circle_in_plane(plane, np.r_[1.0, 0.0, 1.0], 0.1, v)),
        ("recording.workspace_bounds", "margin_m", pnn, False, lambda v: _rec().workspace_bounds(f["p"], margin_m=v)),
        ("jacnet.position", "tol_px", ppos, False, lambda v: net_pos(tol_px=v)),
        ("jacnet.position", "max_cycles", pidx, False, lambda v: net_pos(max_cycles=v)),
        ("jacnet.position", "max_extrapolation_px", ppos, True, lambda v: net_pos(max_extrapolation_px=v)),
        ("jacnet.LearningOptions", "min_secant_px", ppos, False, lambda v: learning(min_secant_px=v)),
        ("jacnet.LearningOptions", "insert_after_cycles", pidx, False, lambda v: learning(insert_after_cycles=v)),
        ("jacnet.LearningOptions", "bump_factor", ppos, False, lambda v: learning(bump_factor=v)),
        ("jacnet.LearningOptions", "bump_window", pcount, False, lambda v: learning(bump_window=v)),
        ("jacnet.JacobianNetwork.fit", "k_neighbours", pcount, True,
         lambda v: _jn().JacobianNetwork.fit(jacnet_fixture(samples=True), k_neighbours=v)),
        ("flights.given_table", "z_m", pfin, False, lambda v: _fl().given_table(v)),
        ("flights.assign_folds", "n_shots", pcount, False, lambda v: _fl().assign_folds(v, 5)),
        ("flights.assign_folds", "n_folds", pcount, False, lambda v: _fl().assign_folds(10, v)),
        ("flights.assign_folds", "seed", pidx, False, lambda v: _fl().assign_folds(10, 5, v)),
        ("flights.ModelConfig", "g", pnn, False, lambda v: _fl().ModelConfig(g=v)),
        ("flights.measured_events", "z_cross_m", pfin, False,
         lambda v: _fl().measured_events(flights_track(), z_cross_m=v)),
        ("flights.predict_crossing", "z_cross_m", pfin, False, lambda v: predict(z_cross_m=v)),
        ("flights.predict_crossing", "n_frames", pcount, True, lambda v: predict(n_frames=v)),
        ("flights.predict_crossing", "window_s", ppos, True, lambda v: predict(window_s=v)),
    ]


def _refined(tk: Any, track: Any, iterations: Any) -> Any:
    for t, z in zip(track.t_s, track.uv_px):
        tk.update(t, z)
    return tk.refine(iterations)


def _rec() -> Any:
    import estim.recording
    return estim.recording


def _jn() -> Any:
    import estim.jacnet
    return estim.jacnet


def _fl() -> Any:
    import estim.flights
    return estim.flights


def jacnet_fixture(samples: bool = False) -> Any:
    if "jacnet" not in FIX:
        from estim.jacnet import JacobianNetwork
        from estim.jacnet.analytic import ScaraPlant, measure_grid
        plant = ScaraPlant.default()
        s = measure_grid(plant, shape=(3, 4, 3), spacing_m=0.06)
        FIX["jacnet"] = (JacobianNetwork.fit(s), plant, s)
    net, plant, s = FIX["jacnet"]
    return s if samples else (net, plant)


def flights_track(dt: float = 0.008, n: int = 25) -> Any:
    import estim
    t = 1377.0 + np.arange(n) * dt
    tr = np.arange(n) * 0.008
    return estim.PointTrack(t, np.column_stack([0.1 * tr, -1.4 + 5.0 * tr, 0.4 + 1.0 * tr - 4.9 * tr ** 2]))


def flights_priors() -> Any:
    if "priors" not in FIX:
        from tests.fuzz.test_fuzz_hardening import _priors
        FIX["priors"] = _priors()
    return FIX["priors"]


@section
def scalar_attacks() -> None:
    for fname, param, kind, optional, call in scalar_targets():
        values = HOSTILE_COUNTS if kind in ("count", "index") else HOSTILE_NUMBERS
        for label, value in values:
            expect = expectation(kind, optional, label)
            add(f"api/{fname}/{param}={label}",
                lambda ctx, call=call, value=value, expect=expect: judge(lambda: call(value), expect))

# ---------------------------------------------------------------------- hostile arrays
def _poisoned(a: np.ndarray, bad_value: float) -> np.ndarray:
    b = np.array(a, dtype=float)
    b.flat[b.size // 2] = bad_value
    return b


def _noncontiguous(a: np.ndarray) -> np.ndarray:
    big = np.repeat(np.asarray(a, float)[..., None], 2, axis=-1)
    return big[..., 0]


def _readonly(a: np.ndarray) -> np.ndarray:
    b = np.array(a, dtype=float)
    b.setflags(write=False)
    return b


def _ragged(a: np.ndarray) -> Any:
    rows = np.asarray(a).tolist()
    if isinstance(rows, list) and rows and isinstance(rows[0], list):
        return [rows[0][:-1], *rows[1:]]
    return [rows, [1.0]]


# (label, make(right array), expectation): "refuse", "either" or "same" (a result equal to the right one's)
HOSTILE_ARRAYS: list[tuple[str, Callable[[np.ndarray], Any], str]] = [
    ("None", lambda a: None, "refuse"),
    ("empty", lambda a: np.empty((0, *np.shape(a)[1:])), "either"),
    ("scalar", lambda a: 1.0, "refuse"),
    ("extra-axis", lambda a: np.asarray(a)[..., None], "refuse"),
    ("short-last-axis", lambda a: np.asarray(a)[..., :-1] if np.ndim(a) > 1 else np.asarray(a)[None, :], "refuse"),
    ("nan-one", lambda a: _poisoned(a, math.nan), "nan"),
    ("nan-all", lambda a: np.full(np.shape(a), math.nan), "nan"),
    ("inf-one", lambda a: _poisoned(a, math.inf), "refuse"),
    ("huge", lambda a: np.asarray(a, float) * 1e300 + 1e300, "either"),
    ("text", lambda a: np.asarray(a).astype(str), "refuse"),
    ("complex", lambda a: np.asarray(a, float) + 1j, "refuse"),
    ("booleans", lambda a: np.asarray(a, float) > np.median(a), "refuse"),
    ("ragged-lists", _ragged, "refuse"),
    ("object-with-str", lambda a: np.array([*np.ravel(a)[:-1].tolist(), "x"], dtype=object).reshape(np.shape(a)),
     "refuse"),
    ("nested-lists", lambda a: np.asarray(a).tolist(), "same"),
    ("float32", lambda a: np.asarray(a, np.float32), "close"),
    ("non-contiguous", _noncontiguous, "same"),
    ("read-only", _readonly, "same"),
]


def _same(x: Any, y: Any, rtol: float) -> str | None:
    """None if `x` and `y` are equal (numbers within `rtol`), else where they differ."""
    if isinstance(x, (tuple, list)) and isinstance(y, (tuple, list)):
        if len(x) != len(y):
            return f"lengths {len(x)} and {len(y)}"
        for i, (a, b) in enumerate(zip(x, y)):
            why = _same(a, b, rtol)
            if why:
                return f"[{i}] {why}"
        return None
    if isinstance(x, dict) and isinstance(y, dict):
        if list(x) != list(y):
            return f"keys {list(x)[:5]} and {list(y)[:5]}"
        for k in x:
            why = _same(x[k], y[k], rtol)
            if why:
                return f"[{k!r}] {why}"
        return None
    if dataclasses.is_dataclass(x) and dataclasses.is_dataclass(y):
        for f in dataclasses.fields(x):
            if f.name in ("info", "model", "anchors", "path"):
                continue
            why = _same(getattr(x, f.name), getattr(y, f.name), rtol)
            if why:
                return f".{f.name} {why}"
        return None
    try:
        ax, ay = np.asarray(x), np.asarray(y)
    except Exception:  # noqa: BLE001
        return None if x == y else f"{_short(x)} != {_short(y)}"
    if ax.dtype.kind in "biuf" and ay.dtype.kind in "biuf":
        if ax.shape != ay.shape:
            return f"shapes {ax.shape} and {ay.shape}"
        if not np.allclose(ax, ay, rtol=rtol, atol=rtol * 1e-3, equal_nan=True):
            return f"values differ by up to {float(np.nanmax(np.abs(ax - ay))):.3g}"
        return None
    return None if bool(np.all(ax == ay)) else f"{_short(x, 60)} != {_short(y, 60)}"


def array_targets() -> list[tuple[str, str, np.ndarray, str, Callable[[Any], Any]]]:
    """(function, parameter, the right array, flags, call(value)). Flags: none (None is a valid value),
    nan (NaN is "missing" and propagates), nanout (NaN pixels are the documented "not visible"),
    inf (inf is a valid value), infout (a result beyond float range is inf), shape (other shapes are valid)."""
    import estim
    from estim import evaluation as ev
    from estim.ballistic import Table

    f = fixtures()
    rig, cam, t, uv, p, pts = f["rig"], f["cams"][0], f["t"], f["uv"], f["p"], f["pts"]
    K, T = f["K"], np.asarray(cam.T_world_cam)
    cov = np.array([[2e-6, 1e-7, 0.0], [1e-7, 3e-6, 0.0], [0.0, 0.0, 1e-6]])
    rec = _rec()

    def track(tt: Any = OPAQUE, zz: Any = OPAQUE) -> Any:
        tr = estim.PixelTrack(t if tt is OPAQUE else tt, uv if zz is OPAQUE else zz)
        return estim.estimate_ballistic(rig, tr, "ekf", sigma_px=0.5).mean

    def ptrack(tt: Any = OPAQUE, pp: Any = OPAQUE) -> Any:
        tr = estim.PointTrack(t if tt is OPAQUE else tt, pts if pp is OPAQUE else pp)
        return estim.estimate_ballistic(estim.PointModel(0.003), tr, "kf").mean

    def online_z(z: Any) -> Any:
        tk = estim.OnlineTracker(rig, "ekf", sigma_px=0.5)
        for ti, zi in zip(t[:6], uv[:6]):
            tk.update(ti, zi)
        return tk.update(t[6], z).mean

    return [
        ("PixelTrack", "t_s", t, '', lambda v: track(tt=v)),
        ("PixelTrack", "uv_px", uv, 'nan', lambda v: track(zz=v)),
        ("PointTrack", "t_s", t, '', lambda v: ptrack(tt=v)),
        ("PointTrack", "p_world", pts, 'nan', lambda v: ptrack(pp=v)),
        ("OnlineTracker.update", "z", uv[6], 'nan', online_z),
        ("Camera", "K", K, 'nanout', lambda v: estim.Camera(v, T, (1280, 720)).project(p[:3])),
        ("Camera", "T_world_cam", T, 'nanout', lambda v: estim.Camera(K, v, (1280, 720)).project(p[:3])),
        ("Camera", "dist", np.array([-0.2, 0.05, 0.001, 0.0, 0.0]), 'none nanout',
         lambda v: estim.Camera(K, T, (1280, 720), dist=v).project(p[:3])),
        ("Camera.look_at", "position", np.array([0.0, -4.0, 1.5]), 'nanout',
         lambda v: estim.Camera.look_at(K, v, (0.0, 1.0, 1.2), (1280, 720)).project(p[:3])),
        ("Camera.look_at", "up", np.array([0.0, 0.0, 1.0]), 'nanout',
         lambda v: estim.Camera.look_at(K, (0.0, -4.0, 1.5), (0.0, 1.0, 1.2), (1280, 720), up=v).project(p[:3])),
        ("Camera.project", "p_world", p[:5], 'nan nanout', lambda v: cam.project(v)),
        ("Camera.ray_world", "uv_px", uv[:5, 0], 'nan', lambda v: cam.ray_world(v)),
        ("Camera.undistort_px", "uv_px", uv[:5, 0], 'nan', lambda v: cam.with_dist((-0.2, 0.05, 0, 0, 0)).undistort_px(v)),
        ("Camera.in_image", "uv_px", uv[:5, 0], 'nan', lambda v: cam.in_image(v)),
        ("Rig.project", "p_world", p[:5], 'nan nanout', lambda v: rig.project(v)),
        ("Plane", "normal", np.array([1.0, 0.0, 0.0]), '',
         lambda v: estim.Plane(np.zeros(3), v).signed_distance(p[:4])),
        ("Plane", "point", np.array([1.0, 0.0, 0.0]), '',
         lambda v: estim.Plane(v, np.array([1.0, 0, 0])).signed_distance(p[:4])),
        ("Plane.signed_distance", "p_world", p[:4], 'nan inf', lambda v: f["plane"].signed_distance(v)),
        ("Table", "normal", np.array([0.0, 0.0, 1.0]), '', lambda v: Table(np.zeros(3), v).gap(p[:3])),
        ("Table.fit", "points_m", np.array([[-1.37, -0.76, 0.76], [1.37, -0.76, 0.76], [1.37, 0.76, 0.76],
                                            [-1.37, 0.76, 0.76]]), "", lambda v: Table.fit(v).point_m),
        ("triangulate", "uv_px", uv[:4], '', lambda v: estim.triangulate(rig, v)),
        ("triangulation_covariance", "p_world", p[:4], 'nan', lambda v: estim.triangulation_covariance(rig, v, 0.5)),
        ("crlb_track", "t_s", t, '', lambda v: estim.crlb_track(rig, v, f["x0"], 0.5).rmse_m),
        ("crlb_track", "state_true", f["x0"], '', lambda v: estim.crlb_track(rig, t, v, 0.5).rmse_m),
        ("crlb_time_offsets", "t_s", t, '', lambda v: estim.crlb_time_offsets(rig, v, f["x0"], 0.5)),
        ("estimate_ballistic", "spin", np.array([0.0, 50.0, 10.0]), 'none',
         lambda v: estim.estimate_ballistic(rig, f["track"], "ukf", sigma_px=0.5, spin=v, magnus_k=1e-3).mean),
        ("evaluation.rmse", "errors", p[:6] - p[:6].mean(0), 'shape', lambda v: ev.rmse(v)),
        ("evaluation.nees", "errors", p[:3, :2] * 1e-3, 'nan infout', lambda v: ev.nees(v, np.array([np.eye(2) * 1e-6] * 3))),
        ("evaluation.mahalanobis2", "covariance", cov, '', lambda v: ev.mahalanobis2(np.r_[1e-3, 0, 1e-3], v)),
        ("evaluation.summary_stats", "values", np.array([1.0, 2.0, 4.0, 8.0]), 'nan inf shape', lambda v: ev.summary_stats(v)),
        ("evaluation.in_plane", "vectors_world", p[:3], 'nan', lambda v: ev.in_plane(f["plane"], v)),
        ("evaluation.in_plane_covariance", "cov_world", cov, '', lambda v: ev.in_plane_covariance(f["plane"], v)),
        ("evaluation.consistency", "values", np.array([0.5, 1.2, 2.5, 1.9]), 'shape',
         lambda v: ev.consistency(v, 2).mean),
        ("evaluation.coverage", "d2", np.array([0.5, 1.2, 9.5, 1.9]), 'nan inf shape', lambda v: ev.coverage(v, 2)),
        ("recording.covariance_ellipsoid", "cov", cov, '', lambda v: rec.covariance_ellipsoid(v)),
        ("recording.ellipse_points", "cov", cov[:2, :2], '', lambda v: rec.ellipse_points(np.zeros(2), v)),
        ("recording.plane_view_mm", "p_world", p[:3], 'nan', lambda v: rec.plane_view_mm(f["plane"], v)),
        ("jacnet.position", "target_c_px", None, '', _jacnet_target),
        ("flights.find_table", "tracks", None, '', _find_table),
    ]


def _jacnet_target(v: Any) -> Any:
    from estim.jacnet import position
    net, plant = jacnet_fixture()
    return position(net, v, plant).q


def _find_table(v: Any) -> Any:
    import estim
    n = len(v) if isinstance(v, list) or (isinstance(v, np.ndarray) and v.ndim) else 1
    return _fl().find_table([estim.PointTrack(np.arange(n) * 0.008, v)]).point_m


def _array_right(fname: str, right: Any) -> Any:
    if right is not None:
        return right
    if fname == "jacnet.position":
        net, plant = jacnet_fixture()
        return plant.visual(np.asarray(net.node_q)[len(net.node_q) // 2] + 0.01)
    t = np.arange(60) * 0.008          # a table-tennis bounce on a table at z = 0.76
    z = np.where(t < 0.24, 1.2 - 1.83 * t, 0.76 + 1.5 * (t - 0.24) - 4.9 * (t - 0.24) ** 2) - 4.9 * np.minimum(t, 0.24) ** 2
    return np.column_stack([0.1 * t, -1.2 + 5 * t, np.maximum(z, 0.78)])


def _judge_array(call: Callable[[Any], Any], right: Any, value: Any, label: str, expect: str,
                 flags: str) -> Verdict:
    nan_in = expect == "nan"
    if expect == "nan":
        expect = "either" if "nan" in flags else "refuse"
    if (label == "None" and "none" in flags) or (label == "inf-one" and "inf" in flags) or \
            (label in ("extra-axis", "short-last-axis", "scalar") and "shape" in flags):
        expect = "either"
    if expect in ("same", "close"):
        from estim.errors import EstimError
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                want = call(right)
        except EstimError:
            return well("correct", "reference refused")
        except Exception as exc:  # noqa: BLE001 - the right array itself breaks the function
            return raw(exc)
        rtol = 1e-9 if expect == "same" else 1e-4

        def check(got: Any) -> None:
            why = _same(got, want, rtol)
            if why:
                raise Bad("wrong-answer", f"differs from the float64 array's result: {why}")
        return judge(lambda: call(value), "either", check)
    allow = (nan_in and "nan" in flags) or "nanout" in flags or (label == "inf-one" and "inf" in flags) or \
        (label == "huge" and "infout" in flags)
    return judge(lambda: call(value), expect, allow_nan=allow)


@section
def array_attacks() -> None:
    for fname, param, right, flags, call in array_targets():
        for label, make, expect in HOSTILE_ARRAYS:
            def run(ctx: Ctx, fname: str = fname, right: Any = right, make: Any = make, expect: str = expect,
                    flags: str = flags, call: Any = call, label: str = label) -> Verdict:
                r = _array_right(fname, right)
                return _judge_array(call, r, make(r), label, expect, flags)
            add(f"api/{fname}/{param}={label}", run)

# ---------------------------------------------------------------------- messy tracks
def _defects() -> list[tuple[str, Callable[[np.ndarray, np.ndarray, np.random.Generator], tuple], str, float]]:
    """(name, make(t, z, rng) -> (t, z, t on the track's clock[, the same time on the truth's]),
    expectation, tolerance [m]).

    Expectations: "correct" (a usable track: the estimate must be within the tolerance of the
    truth), "either" (refused, or within the tolerance), "refuse" (no right answer exists)."""
    def drop(frac: float, cams: str = "any") -> Callable:
        def make(t: np.ndarray, z: np.ndarray, rng: np.random.Generator) -> tuple:
            z = np.array(z, float)
            idx = rng.choice(len(t), int(frac * len(t)), replace=False)
            if z.ndim == 3:
                for i in idx:
                    z[i, rng.integers(0, z.shape[1]) if cams == "one" else slice(None)] = np.nan
            else:
                z[idx] = np.nan
            return t, z, 0.3
        return make

    def outliers(frac: float, size: float) -> Callable:
        def make(t: np.ndarray, z: np.ndarray, rng: np.random.Generator) -> tuple:
            z = np.array(z, float)
            idx = rng.choice(np.arange(5, len(t)), max(1, int(frac * len(t))), replace=False)
            scale = size if z.ndim == 3 else size * 0.002           # px, or m for points
            z[idx] += rng.choice([-1.0, 1.0], z[idx].shape) * scale
            return t, z, 0.3
        return make

    def swap(t: np.ndarray, z: np.ndarray, rng: np.random.Generator) -> tuple:
        t = np.array(t)
        t[[7, 8]] = t[[8, 7]]
        return t, z, 0.3

    def dup(t: np.ndarray, z: np.ndarray, rng: np.random.Generator) -> tuple:
        t = np.array(t)
        t[8] = t[7]
        return t, z, 0.3

    def dup_row(t: np.ndarray, z: np.ndarray, rng: np.random.Generator) -> tuple:
        return np.insert(t, 8, t[8]), np.insert(np.asarray(z), 8, np.asarray(z)[8], axis=0), 0.3

    def nan_t(t: np.ndarray, z: np.ndarray, rng: np.random.Generator) -> tuple:
        t = np.array(t)
        t[9] = np.nan
        return t, z, 0.3

    def keep(n: int) -> Callable:
        return lambda t, z, rng: (t[:n], np.asarray(z)[:n], float(t[min(n, len(t)) - 1]), float(t[min(n, len(t)) - 1]))

    def second_throw(empty_frames: bool) -> Callable:
        """The throw, then the same throw 75 s later (with frames that see nothing between them):
        a batch that fits one flight refuses it; a filter or tracker starts afresh and gets the second."""
        def make(t: np.ndarray, z: np.ndarray, rng: np.random.Generator) -> tuple:
            z = np.asarray(z, float)
            gap_t = np.arange(t[-1] + 0.5, 75.0, 0.5) if empty_frames else np.zeros(0)
            gap_z = np.full((gap_t.size,) + z.shape[1:], np.nan)
            return np.r_[t, gap_t, t + 75.0], np.concatenate([z, gap_z, z]), 75.3, 0.3
        return make

    def half_one_camera(t: np.ndarray, z: np.ndarray, rng: np.random.Generator) -> tuple:
        z = np.array(z, float)
        if z.ndim == 3:
            z[: len(t) // 2, 1] = np.nan
            z[len(t) // 2:, 0] = np.nan
        return t, z, 0.3

    return [
        ("clean", lambda t, z, rng: (t, z, 0.3), "correct", 0.01),
        ("dropouts-30%", drop(0.3), "correct", 0.02),
        ("one-camera-dropouts-50%", drop(0.5, "one"), "correct", 0.02),
        ("cameras-never-together", half_one_camera, "either", 0.05),
        ("outliers-5%-200px", outliers(0.05, 200.0), "either", 0.03),
        ("outliers-20%-50px", outliers(0.2, 50.0), "either", 0.05),
        ("swapped-frames", swap, "either", 0.02),
        ("duplicated-stamp", dup, "either", 0.02),
        ("duplicated-row", dup_row, "either", 0.02),
        ("nan-stamp", nan_t, "either", 0.02),
        ("milliseconds", lambda t, z, rng: (t * 1000.0, z, 300.0, 0.3), "refuse", 0.05),
        ("milliseconds-at-250hz", lambda t, z, rng: (t * 200.0, z, 60.0, 0.3), "refuse", 0.05),  # frames 4 "s" apart
        ("second-throw-75s-later", second_throw(False), "either", 0.02),
        ("empty-minute-between-throws", second_throw(True), "either", 0.02),
        ("unix-epoch-stamps", lambda t, z, rng: (t + 1.7e9, z, 1.7e9 + 0.3, 0.3), "correct", 0.02),
        ("negative-stamps", lambda t, z, rng: (t - 100.0, z, -99.7, 0.3), "correct", 0.01),
        ("stamp-jitter-1ms", lambda t, z, rng: (t + rng.normal(0, 1e-3, t.shape) * (np.arange(t.size) > 0), z, 0.3),
         "either", 0.05),
        ("reversed", lambda t, z, rng: (t[::-1], np.asarray(z)[::-1], 0.3), "either", 0.02),
        ("constant-stamps", lambda t, z, rng: (np.full_like(t, 1.0), z, 1.0, 1.0), "refuse", 0.0),
        ("all-missing", lambda t, z, rng: (t, np.full(np.shape(z), np.nan), 0.3), "refuse", 0.0),
        ("one-frame", keep(1), "refuse", 0.0),
        ("two-frames", keep(2), "either", 0.05),
        ("four-frames", keep(4), "either", 0.05),
        ("rounded-pixels", lambda t, z, rng: (t, np.round(np.asarray(z)), 0.3), "correct", 0.02),
        ("float32", lambda t, z, rng: (t.astype(np.float32), np.asarray(z, np.float32), 0.3), "correct", 0.02),
        ("off-image", lambda t, z, rng: (t, np.asarray(z) + (5000.0 if np.ndim(z) == 3 else 0.0), 0.3),
         "either", 1e9),
        ("gross-noise", lambda t, z, rng: (t, np.asarray(z) + rng.normal(0, 30.0 if np.ndim(z) == 3 else 0.2,
                                                                          np.shape(z)), 0.3), "either", 1e9),
    ]


# Flags an estimate carries when it knows it is doubtful: a result that has one is not a silent one.
FLAGS_OF_DOUBT = {"outliers", "many_outliers", "not_converged", "inconsistent", "few_frames",
                  "thesis_sign_assumption_violated", "not_visible", "diverging", "max_cycles", "outside_region"}


def _run_method(method: str, sensor: Any, track: Any, online: bool) -> Any:
    import estim
    kw: dict[str, Any] = {"sigma_px": 0.5} if isinstance(sensor, estim.Rig) else {}
    if not online:
        return estim.estimate_ballistic(sensor, track, method, **kw)
    tk = estim.OnlineTracker(sensor, method, **kw)
    last = None
    z_all = track.uv_px if hasattr(track, "uv_px") else track.p_world
    for t, z in zip(track.t_s, z_all):
        last = tk.update(t, z) or last
    return tk.estimate or last


def _track_attack(method: str, online: bool, points: bool, defect: tuple) -> Callable[[Ctx], Verdict]:
    name, make, expect, tol = defect

    def run(ctx: Ctx) -> Verdict:
        import estim
        f = fixtures()
        t, z, t_eval, *t_truth = make(f["t"], f["pts"] if points else f["uv"], ctx.rng)
        t_truth = t_truth[0] if t_truth else t_eval

        def call() -> Any:
            tr = estim.PointTrack(t, z) if points else estim.PixelTrack(t, z)
            sensor = estim.PointModel(0.003) if points else f["rig"]
            return _run_method(method, sensor, tr, online)

        def check(est: Any) -> None:
            if est is None and online and expect != "correct":
                return                      # an online tracker that never initialised: its "no estimate"
            if est is not None and name == "milliseconds":
                raise Bad("wrong-answer", "stamps in milliseconds were taken as seconds: "
                                          f"estimate at t = {est.t_s:g} s, p = {np.round(est.mean[:3], 1)} m")
            if est is not None and set(est.flags) & FLAGS_OF_DOUBT:
                return                      # the estimate says it is not to be trusted
            near_truth(tol, t_truth, t_eval)(est)
        return judge(call, "either", check)
    return run


@section
def track_attacks() -> None:
    pixel_methods = [("gtsam", False), ("kf", False), ("ekf", False), ("ukf", False), ("thesis", False),
                     ("lsq", False), ("gtsam_drag", False), ("isam2", True), ("fixed_lag", True), ("ekf", True),
                     ("ukf", True), ("kf", True)]
    point_methods = [("kf", False), ("gtsam", False), ("ukf", False), ("lsq", False), ("isam2", True), ("ekf", True)]
    for points, methods in ((False, pixel_methods), (True, point_methods)):
        for method, online in methods:
            for defect in _defects():
                if points and defect[0] in ("one-camera-dropouts-50%", "cameras-never-together", "rounded-pixels",
                                            "off-image"):
                    continue
                kind = ("points" if points else "pixels") + ("-online" if online else "")
                add(f"data/{kind}/{method}/{defect[0]}", _track_attack(method, online, points, defect))

# ---------------------------------------------------------------------- new features: clocks, tables, bounces
def unsynced(delta_b_s: float, rng: np.random.Generator, lag_s: float = 0.007) -> tuple[Any, np.ndarray, np.ndarray]:
    """(track on the cameras' own clocks, true exposure times, detected): camera b exposes `lag_s`
    after a and its stamps + `delta_b_s` are a's clock (as tests/estim/ballistic/test_clock.py)."""
    from estim.io.detections import CameraDetections, PixelDetections
    f = fixtures()
    cams, model, x0, t = f["cams"], f["model"], f["x0"], f["t"]
    t_b = t + lag_s
    uv_a = cams[0].project(np.array([model.propagate(x0, ti)[:3] for ti in t]))
    uv_b = cams[1].project(np.array([model.propagate(x0, ti)[:3] for ti in t_b]))
    n = t.size
    files = PixelDetections((CameraDetections("a", t, uv_a + 0.5 * rng.standard_normal((n, 2))),
                             CameraDetections("b", t_b - delta_b_s, uv_b + 0.5 * rng.standard_normal((n, 2)))))
    t_true = np.concatenate([t, t_b])
    detected = np.zeros((2 * n, 2), bool)
    detected[:n, 0] = detected[n:, 1] = True
    o = np.argsort(t_true)
    return files.pixel_track(f["rig"]), t_true[o], detected[o]


DELTA_S = 0.012


def _offset_check(delta: float | None, tol_s: float = 0.003) -> Callable[[Any], None]:
    def check(est: Any) -> None:
        if est is None:
            raise Bad("wrong-answer", "no estimate from a usable unsynchronised track")
        near_truth(0.02)(est)
        if delta is not None:
            off = est.time_offsets
            if off is None:
                raise Bad("wrong-answer", "time_offsets given, but the estimate has none")
            if abs(float(off.offsets_s[1]) - delta) > tol_s:
                raise Bad("wrong-answer", f"camera b's offset {float(off.offsets_s[1]) * 1e3:.2f} ms, true "
                                          f"{delta * 1e3:.2f} ms")
    return check


def _clock_cases() -> list[tuple[str, Any, str, str, float | None]]:
    """(label, time_offsets, method, expectation, the offset the estimate must report)."""
    d = DELTA_S
    return [
        ("estimate", "estimate", "gtsam", "correct", d),
        ("known", [0.0, d], "gtsam", "correct", d),
        ("known-ekf", [0.0, d], "ekf", "correct", d),
        ("known-ukf", [0.0, d], "ukf", "correct", d),
        ("known-array", np.array([0.0, d]), "gtsam", "correct", d),
        ("known-tuple", (0.0, d), "lsq", "correct", d),
        ("known-relative", [0.5, 0.5 + d], "gtsam", "either", d),
        ("zero", "zero", "gtsam", "either", None),
        ("None", None, "gtsam", "either", None),
        ("estimate-kf", "estimate", "kf", "refuse", None),
        ("estimate-ukf", "estimate", "ukf", "refuse", None),
        ("estimate-thesis", "estimate", "thesis", "refuse", None),
        ("bogus-word", "estimated", "gtsam", "refuse", None),
        ("empty-word", "", "gtsam", "refuse", None),
        ("one-number", 0.01, "gtsam", "refuse", None),
        ("too-few", [0.0], "gtsam", "refuse", None),
        ("too-many", [0.0, d, 0.0], "gtsam", "refuse", None),
        ("nan", [0.0, math.nan], "gtsam", "refuse", None),
        ("inf", [0.0, math.inf], "gtsam", "refuse", None),
        ("milliseconds", [0.0, 12.0], "gtsam", "refuse", None),
        ("text-numbers", ["0", "0.012"], "gtsam", "refuse", None),
        ("booleans", [False, True], "gtsam", "refuse", None),
        ("complex", [0.0, 0.012 + 1j], "gtsam", "refuse", None),
        ("dict", {"a": 0.0, "b": d}, "gtsam", "either", d),
        ("nested", [[0.0, d]], "gtsam", "refuse", None),
        ("object", OPAQUE, "gtsam", "refuse", None),
        ("set", {0.0, d}, "gtsam", "refuse", None),
    ]


def _clock_attack(label: str, offsets: Any, method: str, expect: str, delta: float | None,
                  online: bool) -> Callable[[Ctx], Verdict]:
    def run(ctx: Ctx) -> Verdict:
        import estim
        track, _, _ = unsynced(DELTA_S, ctx.rng)
        rig = fixtures()["rig"]
        if online:
            m = {"gtsam": "isam2", "lsq": "kf", "thesis": "fixed_lag"}.get(method, method)

            def call() -> Any:
                tk = estim.OnlineTracker(rig, m, sigma_px=0.5, time_offsets=offsets)
                for t, z in zip(track.t_s, track.uv_px):
                    tk.update(t, z)
                return tk.refine(2) if m == "isam2" else tk.flush()
        else:
            def call() -> Any:
                return estim.estimate_ballistic(rig, track, method, sigma_px=0.5, time_offsets=offsets)
        if expect == "refuse":
            return judge(call, "refuse")
        check = _offset_check(delta, 0.003 if label == "estimate" else 1e-9)
        if expect == "either" and delta is None:
            rough = near_truth(0.2)     # one clock assumed: off by the 12 ms, so only roughly right

            def check(est: Any) -> None:
                if est is None and online:
                    return              # no frame seen by two cameras at once: the tracker never starts
                rough(est)
        return judge(call, "either", check)
    return run


def _bounce_flight(rng: np.random.Generator, table_z: float = 0.76) -> tuple[Any, Any, np.ndarray, Any]:
    """(rig, track, true states, table) of a flight that bounces on a level table (tests/test_cli_track.py)."""
    import estim
    from estim.ballistic.models import BallisticModel
    K = np.array([[900.0, 0.0, 640.0], [0.0, 900.0, 360.0], [0.0, 0.0, 1.0]])
    cams = (estim.Camera.look_at(K, (2.0, 0.0, 2.0), (0.0, 0.0, 0.8), (1280, 720), name="a"),
            estim.Camera.look_at(K, (-2.0, 0.5, 2.2), (0.0, 0.3, 0.8), (1280, 720), name="b"))
    x0 = np.array([0.05, -1.2, 1.0, 0.2, 4.0, 1.0])
    t = np.arange(0.0, 0.5, 1.0 / 100.0)
    table = estim.Table.level(table_z)
    model = BallisticModel(table=table)
    states = np.array([model.propagate_state(x0, ti) for ti in t])
    rig = estim.Rig(list(cams))
    uv = np.stack([c.project(states[:, :3]) for c in cams], axis=1) + 0.5 * rng.standard_normal((t.size, 2, 2))
    return rig, estim.PixelTrack(t, uv), states, table


def _bounce_attack(method: str, bounce: Callable[[Any], Any], expect: str, online: bool = False,
                   tol: float = 0.02) -> Callable[[Ctx], Verdict]:
    def run(ctx: Ctx) -> Verdict:
        import estim
        rig, track, states, table = _bounce_flight(ctx.rng)

        def call() -> Any:
            b = bounce(table)
            if online:
                tk = estim.OnlineTracker(rig, method, sigma_px=0.5, bounce=b)
                for t, z in zip(track.t_s, track.uv_px):
                    tk.update(t, z)
                return tk.estimate
            return estim.estimate_ballistic(rig, track, method, sigma_px=0.5, bounce=b)

        def check(est: Any) -> None:
            if est is None:
                raise Bad("wrong-answer", "no estimate through the bounce")
            t_end = float(track.t_s[-1])
            mean, cov = est.state_at(t_end)
            err = float(np.linalg.norm(np.asarray(mean)[:3] - states[-1, :3]))
            sd = float(np.sqrt(np.trace(np.asarray(cov)[:3, :3])))
            if err > tol and err > 5 * sd and not set(est.flags) & FLAGS_OF_DOUBT:
                raise Bad("wrong-answer", f"after the bounce the estimate is {err:.3g} m off (sd {sd:.2g} m)")
        return judge(call, "refuse" if expect == "refuse" else "either", None if expect == "refuse" else check)
    return run


@section
def feature_attacks() -> None:
    for online in (False, True):
        for label, offsets, method, expect, delta in _clock_cases():
            where = "OnlineTracker" if online else "estimate_ballistic"
            add(f"feature/{where}/time_offsets={label}",
                _clock_attack(label, offsets, method, expect, delta, online))

    def level(z: float, **kw: Any) -> Callable[[Any], Any]:
        import estim
        return lambda table: estim.Table.level(z, **kw)

    def physical(**kw: Any) -> Callable[[Any], Any]:
        from estim.ballistic import PhysicalBounce
        return lambda table: table.with_bounce(PhysicalBounce(**kw))

    bounce_cases: list[tuple[str, str, Callable[[Any], Any], str, bool]] = [
        ("gtsam-table", "gtsam", lambda tb: tb, "correct", False),
        ("ekf-table", "ekf", lambda tb: tb, "correct", False),
        ("ukf-table", "ukf", lambda tb: tb, "correct", False),
        ("gtsam_bounce-table", "gtsam_bounce", lambda tb: tb, "correct", False),
        ("isam2-table", "isam2", lambda tb: tb, "correct", True),
        ("ekf-online-table", "ekf", lambda tb: tb, "correct", True),
        ("gtsam-restitution-estimate", "gtsam", physical(restitution="estimate"), "correct", False),
        ("ukf-restitution-estimate", "ukf", physical(restitution="estimate"), "refuse", False),
        ("isam2-restitution-estimate", "isam2", physical(restitution="estimate"), "refuse", True),
        ("kf-table", "kf", lambda tb: tb, "refuse", False),
        ("lsq-table", "lsq", lambda tb: tb, "refuse", False),
        ("thesis-table", "thesis", lambda tb: tb, "refuse", False),
        ("gtsam_bounce-no-table", "gtsam_bounce", lambda tb: None, "refuse", False),
        ("table-as-text", "gtsam", lambda tb: "z=0.76", "refuse", False),
        ("table-as-number", "gtsam", lambda tb: 0.76, "refuse", False),
        ("table-as-plane", "gtsam", lambda tb: fixtures()["plane"], "refuse", False),
        ("wrong-height", "gtsam", level(0.0), "either", False),
        ("tiny-table", "gtsam", level(0.76, size_m=(0.01, 0.01)), "either", False),
        ("restitution-word", "gtsam", physical(restitution="estimated"), "refuse", False),
        ("restitution-above-1", "gtsam", physical(restitution=1.5), "refuse", False),
        ("friction-negative", "gtsam", physical(friction=-0.1), "refuse", False),
        ("restitution-nan", "ekf", physical(restitution=math.nan), "refuse", False),
    ]
    for label, method, make, expect, online in bounce_cases:
        add(f"feature/bounce/{label}", _bounce_attack(method, make, expect, online, tol=0.03))

    import estim
    table_args: list[tuple[str, Callable[[], Any], str]] = [
        ("zero-normal", lambda: estim.Table(np.zeros(3), np.zeros(3)), "refuse"),
        ("nan-normal", lambda: estim.Table(np.zeros(3), [0.0, math.nan, 1.0]), "refuse"),
        ("text-normal", lambda: estim.Table(np.zeros(3), ["0", "0", "1"]), "refuse"),
        ("complex-normal", lambda: estim.Table(np.zeros(3), [0, 0, 1 + 1j]), "refuse"),
        ("2d-normal", lambda: estim.Table(np.zeros(3), [0.0, 1.0]), "refuse"),
        ("text-point", lambda: estim.Table(["0", "0", "0.76"], [0, 0, 1]), "refuse"),
        ("bool-point", lambda: estim.Table([True, False, True], [0, 0, 1]), "refuse"),
        ("negative-size", lambda: estim.Table(np.zeros(3), [0, 0, 1], size_m=(-2.74, 1.525)), "refuse"),
        ("zero-size", lambda: estim.Table(np.zeros(3), [0, 0, 1], size_m=(0.0, 0.0)), "refuse"),
        ("nan-size", lambda: estim.Table(np.zeros(3), [0, 0, 1], size_m=(math.nan, 1.0)), "refuse"),
        ("one-size", lambda: estim.Table(np.zeros(3), [0, 0, 1], size_m=2.74), "refuse"),
        ("text-size", lambda: estim.Table(np.zeros(3), [0, 0, 1], size_m=("2.74", "1.525")), "refuse"),
        ("zero-radius", lambda: estim.Table(np.zeros(3), [0, 0, 1], ball_radius_m=0.0), "refuse"),
        ("radius-text", lambda: estim.Table(np.zeros(3), [0, 0, 1], ball_radius_m="0.02"), "refuse"),
        ("length-axis-parallel", lambda: estim.Table(np.zeros(3), [0, 0, 1], length_axis=[0, 0, 2]), "refuse"),
        ("bounce-not-a-model", lambda: estim.Table(np.zeros(3), [0, 0, 1], bounce="physical"), "refuse"),
        ("downward-normal", lambda: estim.Table(np.zeros(3), [0, 0, -1]).gap(np.r_[0, 0, 1.0]), "either"),
        ("tilted", lambda: estim.Table(np.zeros(3), [0.1, 0, 1]).gap(np.r_[0, 0, 1.0]), "either"),
        ("level-text", lambda: estim.Table.level("0.76"), "refuse"),
        ("level-bool", lambda: estim.Table.level(True), "refuse"),
        ("level-center-nan", lambda: estim.Table.level(0.76, center_xy=(math.nan, 0.0)), "refuse"),
        ("level-center-short", lambda: estim.Table.level(0.76, center_xy=(0.0,)), "refuse"),
        ("fit-two-points", lambda: estim.Table.fit([[0, 0, 0.76], [1, 0, 0.76]]), "refuse"),
        ("fit-collinear", lambda: estim.Table.fit([[0, 0, 0.76], [1, 0, 0.76], [2, 0, 0.76], [3, 0, 0.76]]),
         "refuse"),
        ("fit-nan", lambda: estim.Table.fit([[0, 0, 0.76], [1, 0, math.nan], [0, 1, 0.76], [1, 1, 0.76]]),
         "refuse"),
        ("with-bounce-text", lambda: estim.Table.level(0.76).with_bounce("physical"), "refuse"),
        ("on_table-nan", lambda: estim.Table.level(0.76).on_table([math.nan, 0.0, 0.76]), "either"),
        ("to_table-text", lambda: estim.Table.level(0.76).to_table(["1", "2", "3"]), "refuse"),
        ("gap-short", lambda: estim.Table.level(0.76).gap([1.0, 2.0]), "refuse"),
    ]
    for label, call, expect in table_args:
        add(f"feature/Table/{label}", lambda ctx, call=call, expect=expect: judge(call, expect))

    def crlb_off(**kw: Any) -> Callable[[Ctx], Verdict]:
        def run(ctx: Ctx) -> Verdict:
            f = fixtures()
            _, t_true, detected = unsynced(DELTA_S, ctx.rng)
            args = {"sensor": f["rig"], "t_s": t_true, "state_true": f["x0"], "sigma_px": 0.5,
                    "detected": detected, "t_state_s": 0.0, "time_offset_sd_s": 0.02}
            expect = kw.pop("_expect", "refuse")
            args.update(kw)

            def check(bound: Any) -> None:
                b = np.asarray(bound)
                if b.shape != (2, 2) or b[0, 0] != 0.0 or not b[1, 1] > 0 or np.sqrt(b[1, 1]) > 0.02 * (1 + 1e-9):
                    raise Bad("wrong-answer", f"the offsets' bound is {b.tolist()} (above its prior, 0.02 s)")
            return judge(lambda: _crlb_time_offsets(**args), expect, check)
        return run

    crlb_cases: dict[str, dict[str, Any]] = {
        "valid": {"_expect": "correct"},
        "points-sensor": {"sensor": estim.PointModel(0.003)},
        "one-camera": {"sensor": estim.Rig([fixtures()["cams"][0]]), "detected": None},
        "detected-wrong-shape": {"detected": np.ones((3, 2), bool)},
        "detected-none-seen": {"detected": np.zeros((60, 2), bool)},
        "detected-one-camera": {"detected": np.column_stack([np.ones(60, bool), np.zeros(60, bool)]),
                                "_expect": "either"},    # camera b unseen: its offset keeps its prior
        "detected-text": {"detected": np.full((60, 2), "yes")},
        "t-unsorted": {"t_s": np.r_[0.1, 0.0, np.arange(2, 60) * 0.01]},
        "t-milliseconds": {"t_s": np.arange(60) * 10.0},
        "t-empty": {"t_s": np.empty(0), "detected": None},
        "state-short": {"state_true": np.zeros(5)},
        "state-nan": {"state_true": np.r_[np.nan, 0, 1, 3, 2, 3]},
        "sigma-none-rig": {"sigma_px": None, "_expect": "either"},
        "sd-negative": {"time_offset_sd_s": -0.01},
        "sd-seconds-huge": {"time_offset_sd_s": 1e6},
    }
    for label, kw in crlb_cases.items():
        add(f"feature/crlb_time_offsets/{label}", crlb_off(**kw))


def _crlb_time_offsets(sensor: Any, t_s: Any, state_true: Any, sigma_px: Any, **kw: Any) -> Any:
    import estim
    return estim.crlb_time_offsets(sensor, t_s, state_true, sigma_px, **kw)

# ---------------------------------------------------------------------- damaged files
def fixture_files() -> Path:
    """A folder of valid files of every kind a loader reads (built once, in the parent)."""
    if "files" in FIX:
        return FIX["files"]
    import estim
    from estim.flights import SavedPriors, save_priors
    from estim.io import save_detections, save_rig
    from estim.io.detections import PixelDetections, PointDetections
    from estim.jacnet import save_samples

    f = fixtures()
    d = Path(tempfile.mkdtemp(prefix="estim-campaign-files-"))
    save_detections(PixelDetections.from_track(f["rig"], f["track"]), d / "pixels.csv")
    t = f["t"]
    save_detections(PointDetections({"s1": estim.PointTrack(t, f["pts"]),
                                     "s2": estim.PointTrack(t + 5.0, f["pts"] + [0.0, 0.1, 0.0])}), d / "points.csv")
    save_rig(f["rig"], d / "rig.toml")
    left = estim.Camera(f["K"], np.eye(4), (1280, 720), name="left")
    T = np.eye(4)
    T[0, 3] = 0.3
    stereo = estim.Rig([left, estim.Camera(f["K"], T, (1280, 720), name="right")])
    save_rig(stereo, d / "camchain.yaml", "kalibr")
    save_rig(stereo, d / "stereo.yml", "opencv-stereo")
    one = estim.Rig([f["cams"][0]])
    save_rig(one, d / "cam.yml", "opencv")
    save_rig(one, d / "cam.xml", "opencv")
    save_rig(one, d / "ros.yaml", "ros")
    save_priors(SavedPriors(flights_priors(), 20, None, 0.25), d / "priors.json")
    net, _, samples = FIX["jacnet"]
    save_samples(samples, d / "samples.npz")
    net.save(d / "network.npz")
    shutil.copy(LUND, d / "dataset.npz")
    shutil.copy(ROOT / "sim" / "scenarios" / "tennis.toml", d / "scenario.toml")
    FIX["files"] = d
    return d


def _loaders() -> dict[str, tuple[str, Callable[[Path], Any]]]:
    """Loader name -> (fixture file, load(path))."""
    def det(p: Path) -> Any:
        from estim.io import load_detections
        return load_detections(p)

    def rig(p: Path) -> Any:
        from estim.io import load_rig
        return load_rig(p)

    def priors(p: Path) -> Any:
        from estim.flights import load_priors
        return load_priors(p)

    def scenario(p: Path) -> Any:
        from sim.scenario import load_scenario
        return load_scenario(p)

    def dataset(p: Path) -> Any:
        from estim.io import load_dataset
        return load_dataset(p)

    def samples(p: Path) -> Any:
        from estim.jacnet import load_samples
        return load_samples(p)[0]

    def network(p: Path) -> Any:
        from estim.jacnet import JacobianNetwork
        return JacobianNetwork.load(p)

    return {"detections-pixels": ("pixels.csv", det), "detections-points": ("points.csv", det),
            "rig-toml": ("rig.toml", rig), "rig-kalibr": ("camchain.yaml", rig),
            "rig-opencv-stereo": ("stereo.yml", rig), "rig-opencv-yaml": ("cam.yml", rig),
            "rig-opencv-xml": ("cam.xml", rig), "rig-ros": ("ros.yaml", rig), "priors": ("priors.json", priors),
            "scenario": ("scenario.toml", scenario), "dataset": ("dataset.npz", dataset),
            "jacnet-samples": ("samples.npz", samples), "jacnet-network": ("network.npz", network)}


def _swap_number(text: str, new: str) -> str:
    """`text` with its first decimal number after the first line replaced by `new`."""
    start = text.find("\n") + 1
    m = re.search(r"(?<![\w.])-?\d+\.\d+(?:e-?\d+)?", text[start:])
    return text if m is None else text[: start + m.start()] + new + text[start + m.end():]


# (label, make(text) -> bytes, expectation): "same" (read equal to the original or refused),
# "either" (refused, or a result that is finite)
TEXT_DAMAGE: list[tuple[str, Callable[[str], bytes], str]] = [
    ("bom", lambda s: b"\xef\xbb\xbf" + s.encode(), "same"),
    ("crlf", lambda s: s.replace("\n", "\r\n").encode(), "same"),
    ("bom-crlf", lambda s: b"\xef\xbb\xbf" + s.replace("\n", "\r\n").encode(), "same"),
    ("cr-only", lambda s: s.replace("\n", "\r").encode(), "either"),
    ("trailing-blank-lines", lambda s: (s + "\n\n\n").encode(), "same"),
    ("trailing-spaces", lambda s: s.replace("\n", "   \n").encode(), "either"),
    ("utf16", lambda s: s.encode("utf-16"), "either"),
    ("latin1-byte", lambda s: s.replace("\n", "\n# caf\xe9\n", 1).encode("latin-1", "replace") if "#" in s
     else (s[:-1] + "\xe9\n").encode("latin-1", "replace"), "either"),
    ("invalid-utf8", lambda s: s.encode()[: len(s) // 2] + b"\xff\xfe\xc3" + s.encode()[len(s) // 2:], "either"),
    ("nul-byte", lambda s: s.encode()[: len(s) // 2] + b"\x00" + s.encode()[len(s) // 2:], "either"),
    ("truncated-10%", lambda s: s.encode()[: len(s) // 10], "either"),
    ("truncated-50%", lambda s: s.encode()[: len(s) // 2], "either"),
    ("truncated-90%", lambda s: s.encode()[: 9 * len(s) // 10], "either"),
    ("truncated-last-byte", lambda s: s.encode()[:-2], "either"),
    ("empty", lambda s: b"", "either"),
    ("whitespace-only", lambda s: b" \n\t\n  \n", "either"),
    ("first-line-only", lambda s: s.splitlines()[0].encode() + b"\n", "either"),
    ("doubled", lambda s: (s + s).encode(), "either"),
    ("garbage", lambda s: bytes(np.random.default_rng(len(s)).integers(0, 256, 4096, dtype=np.uint8)), "either"),
    ("gzip", lambda s: __import__("gzip").compress(s.encode()), "either"),
    ("huge-line", lambda s: (s + "x" * 3_000_000 + "\n").encode(), "either"),
    ("deep-nesting", lambda s: (s + "\nz = " + "[" * 50_000 + "]" * 50_000 + "\n").encode(), "either"),
    ("number-nan", lambda s: _swap_number(s, "nan").encode(), "either"),
    ("number-inf", lambda s: _swap_number(s, "inf").encode(), "either"),
    ("number-1e999", lambda s: _swap_number(s, "1e999").encode(), "either"),
    ("number-text", lambda s: _swap_number(s, '"12"').encode(), "either"),
    ("number-decimal-comma", lambda s: _swap_number(s, "1,5").encode(), "either"),
    ("number-huge", lambda s: _swap_number(s, "1e300").encode(), "either"),
]


def _csv_rows(text: str) -> tuple[list[str], list[list[str]]]:
    lines = [ln for ln in text.splitlines() if ln.strip()]
    return lines[0].split(","), [ln.split(",") for ln in lines[1:]]


def _csv(header: list[str], rows: list[list[str]], sep: str = ",") -> bytes:
    return ("\n".join(sep.join(r) for r in [header, *rows]) + "\n").encode()


def _drop_column(name: str) -> Callable[[str], bytes]:
    def make(s: str) -> bytes:
        h, rows = _csv_rows(s)
        if name not in h:
            return s.encode()
        i = h.index(name)
        return _csv(h[:i] + h[i + 1:], [r[:i] + r[i + 1:] for r in rows])
    return make


def _reorder(s: str) -> bytes:
    h, rows = _csv_rows(s)
    order = list(range(len(h)))[::-1]
    return _csv([h[i] for i in order], [[r[i] for i in order] for r in rows])


def _edit_rows(fn: Callable[[list[str], list[list[str]]], list[list[str]]]) -> Callable[[str], bytes]:
    def make(s: str) -> bytes:
        h, rows = _csv_rows(s)
        return _csv(h, fn(h, [list(r) for r in rows]))
    return make


def _times(scale: float) -> Callable[[list[str], list[list[str]]], list[list[str]]]:
    def fn(h: list[str], rows: list[list[str]]) -> list[list[str]]:
        i = h.index("t_s")
        for r in rows:
            r[i] = repr(float(r[i]) * scale)
        return rows
    return fn


def _blank_field(h: list[str], rows: list[list[str]]) -> list[list[str]]:
    rows[3][-1] = ""
    return rows


CSV_DAMAGE: list[tuple[str, Callable[[str], bytes], str]] = [
    *[(f"missing-{c}", _drop_column(c), "either") for c in ("t_s", "camera", "u_px", "v_px", "x_m", "z_m")],
    ("extra-column", lambda s: s.replace("\n", ",7\n").replace(",7\n", ",extra\n", 1).encode(), "same"),
    ("reordered-columns", _reorder, "same"),
    ("semicolons", lambda s: s.replace(",", ";").encode(), "either"),
    ("tabs", lambda s: s.replace(",", "\t").encode(), "either"),
    ("quoted-fields", lambda s: "\n".join(",".join(f'"{c}"' for c in ln.split(",")) for ln in s.splitlines())
     .encode() + b"\n", "same"),
    ("duplicated-row", _edit_rows(lambda h, r: r[:5] + [r[4]] + r[5:]), "either"),
    ("unsorted-rows", _edit_rows(lambda h, r: r[:4] + [r[5], r[4]] + r[6:]), "either"),
    ("milliseconds", _edit_rows(_times(1000.0)), "either"),
    ("blank-field", _edit_rows(_blank_field), "either"),
    ("short-row", _edit_rows(lambda h, r: r[:3] + [r[3][:-1]] + r[4:]), "either"),
    ("long-row", _edit_rows(lambda h, r: r[:3] + [r[3] + ["9"]] + r[4:]), "either"),
    ("header-repeated", lambda s: (s + s.splitlines()[0] + "\n").encode(), "either"),
    ("comment-line", lambda s: s.replace("\n", "\n# a comment\n", 1).encode(), "either"),
    ("header-case", lambda s: s.replace("t_s", "T_S", 1).encode(), "either"),
    ("header-spaces", lambda s: (s.splitlines()[0].replace(",", " , ") + "\n" + s.split("\n", 1)[1]).encode(),
     "either"),
    ("formula-injection", lambda s: s.replace("\na,", "\n=cmd|' /C calc'!A0,", 1).encode(), "either"),
]


def _npz_damage() -> list[tuple[str, Callable[[bytes, Path], bytes], str]]:
    import zipfile

    def rezip(fn: Callable[[zipfile.ZipFile, zipfile.ZipFile], None]) -> Callable[[bytes, Path], bytes]:
        def make(data: bytes, tmp: Path) -> bytes:
            src = zipfile.ZipFile(io.BytesIO(data))
            buf = io.BytesIO()
            with zipfile.ZipFile(buf, "w") as dst:
                fn(src, dst)
            return buf.getvalue()
        return make

    def drop_first(src: Any, dst: Any) -> None:
        for n in src.namelist()[1:]:
            dst.writestr(n, src.read(n))

    def pickled(src: Any, dst: Any) -> None:
        names = src.namelist()
        for n in names[1:]:
            dst.writestr(n, src.read(n))
        b = io.BytesIO()
        np.save(b, np.array([{"evil": 1}], dtype=object), allow_pickle=True)
        dst.writestr(names[0], b.getvalue())

    def as_text(src: Any, dst: Any) -> None:
        names = src.namelist()
        for n in names[1:]:
            dst.writestr(n, src.read(n))
        b = io.BytesIO()
        np.save(b, np.array(["x", "y"]))
        dst.writestr(names[0], b.getvalue())

    def flip(data: bytes, tmp: Path) -> bytes:
        b = bytearray(data)
        for i in range(len(b) // 3, len(b) // 3 + 64):
            b[i] ^= 0xFF
        return bytes(b)

    return [
        ("truncated-10%", lambda d, t: d[: len(d) // 10], "either"),
        ("truncated-50%", lambda d, t: d[: len(d) // 2], "either"),
        ("truncated-99%", lambda d, t: d[: 99 * len(d) // 100], "either"),
        ("empty", lambda d, t: b"", "either"),
        ("garbage", lambda d, t: bytes(np.random.default_rng(7).integers(0, 256, 4096, dtype=np.uint8)), "either"),
        ("text", lambda d, t: b"this is not a zip file\n", "either"),
        ("flipped-bytes", flip, "either"),
        ("member-missing", rezip(drop_first), "either"),
        ("member-pickled", rezip(pickled), "either"),
        ("member-text", rezip(as_text), "either"),
        ("plain-npy", lambda d, t: _npy(np.zeros(3)), "either"),
        ("gzip", lambda d, t: __import__("gzip").compress(d), "either"),
        ("doubled", lambda d, t: d + d, "either"),
    ]


def _npy(a: np.ndarray) -> bytes:
    b = io.BytesIO()
    np.save(b, a)
    return b.getvalue()


def _file_attack(loader: str, label: str, make: Callable[..., bytes], expect: str,
                 binary: bool) -> Callable[[Ctx], Verdict]:
    def run(ctx: Ctx) -> Verdict:
        name, load = _loaders()[loader]
        src = fixture_files() / name
        orig = ctx.dir / "orig"
        orig.mkdir()
        shutil.copy(src, orig / name)
        data = src.read_bytes()
        target = ctx.dir / name
        target.write_bytes(make(data, ctx.dir) if binary else make(data.decode("utf-8")))
        if expect == "same":
            try:
                want = load(orig / name)
            except Exception as exc:  # noqa: BLE001
                return raw(exc)

            def check(got: Any) -> None:
                why = _same(got, want, 1e-12)
                if why:
                    raise Bad("wrong-answer", f"read differently from the original: {why}")
            return judge(lambda: load(target), "either", check)
        return judge(lambda: load(target), "either")
    return run


def _path_attacks() -> list[tuple[str, Callable[[Ctx, str, Callable[[Path], Any]], Any], str]]:
    """(label, make(ctx, fixture name, load) -> the call's result, expectation)."""
    def missing(ctx: Ctx, name: str, load: Callable) -> Any:
        return load(ctx.dir / ("nope_" + name))

    def folder(ctx: Ctx, name: str, load: Callable) -> Any:
        (ctx.dir / name).mkdir()
        return load(ctx.dir / name)

    def fifo(ctx: Ctx, name: str, load: Callable) -> Any:
        os.mkfifo(ctx.dir / name)
        return load(ctx.dir / name)

    def dev_zero(ctx: Ctx, name: str, load: Callable) -> Any:
        os.symlink("/dev/zero", ctx.dir / name)
        return load(ctx.dir / name)

    def loop(ctx: Ctx, name: str, load: Callable) -> Any:
        os.symlink(ctx.dir / name, ctx.dir / name)
        return load(ctx.dir / name)

    def link(ctx: Ctx, name: str, load: Callable) -> Any:
        os.symlink(fixture_files() / name, ctx.dir / name)
        return load(ctx.dir / name)

    def unreadable(ctx: Ctx, name: str, load: Callable) -> Any:
        p = ctx.dir / name
        shutil.copy(fixture_files() / name, p)
        os.chmod(p, 0)
        as_nobody()
        return load(p)

    def renamed(ctx: Ctx, name: str, load: Callable) -> Any:
        p = ctx.dir / (Path(name).stem + ".txt")
        shutil.copy(fixture_files() / name, p)
        return load(p)

    def upper(ctx: Ctx, name: str, load: Callable) -> Any:
        p = ctx.dir / (Path(name).stem + Path(name).suffix.upper())
        shutil.copy(fixture_files() / name, p)
        return load(p)

    return [
        ("missing", missing, "refuse"), ("folder", folder, "refuse"), ("fifo", fifo, "refuse"),
        ("dev-zero", dev_zero, "refuse"), ("symlink-loop", loop, "refuse"), ("symlink", link, "either"),
        ("unreadable", unreadable, "refuse"), ("other-suffix", renamed, "either"),
        ("upper-case-suffix", upper, "either"),
        ("path-none", lambda ctx, name, load: load(None), "refuse"),
        ("path-int", lambda ctx, name, load: load(3), "refuse"),
        ("path-bytes", lambda ctx, name, load: load(str(fixture_files() / name).encode()), "either"),
        ("path-empty", lambda ctx, name, load: load(""), "refuse"),
        ("path-nul", lambda ctx, name, load: load(str(ctx.dir / "a\x00b")), "refuse"),
    ]


NOBODY = 65534
IMMUTABLE_MARK = ".campaign-immutable"


def make_unwritable(folder: Path) -> bool:
    """Make `folder` unwritable even for root: ``chattr +i`` where the file system allows it (True),
    else mode 0555 (False: the attack must then drop root with `as_nobody`)."""
    import subprocess
    os.chmod(folder, 0o555)
    try:
        done = subprocess.run(["chattr", "+i", str(folder)], check=False, capture_output=True,
                              timeout=5).returncode == 0
    except (OSError, subprocess.SubprocessError):
        done = False
    if done:
        with open(folder.parent / IMMUTABLE_MARK, "a", encoding="utf-8") as fh:
            fh.write(str(folder) + "\n")
    return done


def undo_unwritable(scratch: Path) -> None:
    import subprocess
    mark = scratch / IMMUTABLE_MARK
    if mark.is_file():
        for line in mark.read_text(encoding="utf-8").splitlines():
            with contextlib.suppress(OSError, subprocess.SubprocessError):
                subprocess.run(["chattr", "-i", line], check=False, capture_output=True, timeout=5)


def as_nobody() -> None:
    """Drop root in this (forked) process: permission bits then apply, as for a user."""
    if os.geteuid() == 0:
        # what the standard library imports lazily: the interpreter's own files may be root's only
        import encodings.cp437
        import encodings.idna  # noqa: F401
        import importlib.readers  # noqa: F401
        os.setgid(NOBODY)
        os.setuid(NOBODY)


@section
def file_attacks() -> None:
    for loader, (name, _) in _loaders().items():
        binary = name.endswith(".npz")
        damages = _npz_damage() if binary else TEXT_DAMAGE + (CSV_DAMAGE if name.endswith(".csv") else [])
        for label, make, expect in damages:
            if label.startswith("missing-") and ((label[8:] in ("camera", "u_px", "v_px")) != ("pixels" in loader)
                                                 and label != "missing-t_s"):
                continue
            add(f"files/{loader}/{label}", _file_attack(loader, label, make, expect, binary))
        for label, make_path, expect in _path_attacks():
            def run(ctx: Ctx, name: str = name, loader: str = loader, make_path: Any = make_path,
                    expect: str = expect) -> Verdict:
                load = _loaders()[loader][1]
                return judge(lambda: make_path(ctx, name, load), expect)
            add(f"files/{loader}/{label}", run)

# ---------------------------------------------------------------------- writes: existing files, folders, limits
def _writers() -> dict[str, tuple[str, Callable[[Path, bool], Any], Callable[[Path], Any] | None]]:
    """Writer name -> (file name, write(path, overwrite), read(path) for the round trip)."""
    import estim
    from estim.io.detections import PixelDetections, PointDetections

    f = fixtures()

    def dataset(p: Path, ow: bool) -> Any:
        from estim.io import load_dataset, save_dataset
        return save_dataset(load_dataset(LUND), p, overwrite=ow)

    def pixels(p: Path, ow: bool) -> Any:
        from estim.io import save_detections
        return save_detections(PixelDetections.from_track(f["rig"], f["track"]), p, overwrite=ow)

    def points(p: Path, ow: bool) -> Any:
        from estim.io import save_detections
        return save_detections(PointDetections({"s": estim.PointTrack(f["t"], f["pts"])}), p, overwrite=ow)

    def rig(p: Path, ow: bool) -> Any:
        from estim.io import save_rig
        return save_rig(f["rig"], p, overwrite=ow)

    def comparison(p: Path, ow: bool) -> Any:
        from estim.evaluation import Setup, TrueThrow, compare_estimators, write_json
        c = compare_estimators([TrueThrow(f["track"], f["x0"])], Setup(f["rig"], f["plane"], 0.5, 9.82),
                               ["ekf"], scenario="campaign")
        return write_json(c, p, overwrite=ow)

    def priors(p: Path, ow: bool) -> Any:
        from estim.flights import SavedPriors, save_priors
        return save_priors(SavedPriors(flights_priors(), 20, None, 0.25), p, overwrite=ow)

    def samples(p: Path, ow: bool) -> Any:
        from estim.jacnet import save_samples
        return save_samples(jacnet_fixture(samples=True), p, overwrite=ow)

    def network(p: Path, ow: bool) -> Any:
        return jacnet_fixture()[0].save(p, overwrite=ow)

    def recording(p: Path, ow: bool) -> Any:
        from estim.io import load_dataset
        from estim.recording import write_dataset_recording
        return write_dataset_recording(load_dataset(LUND), p, overwrite=ow)

    def json_atomic(p: Path, ow: bool) -> Any:
        from estim.io.atomic import write_json_atomic
        return write_json_atomic(p, {"a": list(range(2000))}, overwrite=ow)

    def read(kind: str) -> Callable[[Path], Any]:
        def r(p: Path) -> Any:
            if kind == "dataset":
                from estim.io import load_dataset
                return load_dataset(p)
            if kind in ("pixels", "points"):
                from estim.io import load_detections
                return load_detections(p)
            if kind == "rig":
                from estim.io import load_rig
                return load_rig(p)
            if kind == "priors":
                from estim.flights import load_priors
                return load_priors(p)
            if kind == "samples":
                from estim.jacnet import load_samples
                return load_samples(p)[0]
            if kind == "network":
                from estim.jacnet import JacobianNetwork
                return JacobianNetwork.load(p)
            if kind == "recording":
                from estim.recording import entity_data_rows
                rows = entity_data_rows(p)
                if not rows:
                    raise Bad("wrong-answer", "the recording holds no rows")
                return rows
            return json.loads(p.read_text(encoding="utf-8"))
        return r

    table = {"dataset": ("out.npz", dataset), "detections-pixels": ("out.csv", pixels),
             "detections-points": ("pts.csv", points), "rig": ("rig.toml", rig), "comparison": ("c.json", comparison),
             "priors": ("p.json", priors), "jacnet-samples": ("s.npz", samples), "jacnet-network": ("n.npz", network),
             "recording": ("v.rrd", recording), "json-atomic": ("a.json", json_atomic)}
    kinds = {"dataset": "dataset", "detections-pixels": "pixels", "detections-points": "points", "rig": "rig",
             "comparison": "json", "priors": "priors", "jacnet-samples": "samples", "jacnet-network": "network",
             "recording": "recording", "json-atomic": "json"}
    return {k: (name, w, read(kinds[k])) for k, (name, w) in table.items()}


PRECIOUS = b"the user's precious file\n"
FSIZE_LIMIT = 200      # bytes: ulimit -f for the writes (every output here is larger)


def snapshot(folder: Path) -> dict[str, Any]:
    """Every path under `folder` and what it is: bytes of a file, a link's target, "<dir>"."""
    out: dict[str, Any] = {}
    for p in sorted(folder.rglob("*")):
        key = str(p.relative_to(folder))
        if p.is_symlink():
            out[key] = ("link", os.readlink(p))
        elif p.is_dir():
            out[key] = "<dir>"
        elif not p.is_file():
            out[key] = "<special>"      # a named pipe: reading it would wait for a writer
        else:
            with contextlib.suppress(OSError):
                out[key] = p.read_bytes()
    return out


def _changes(before: dict[str, Any], after: dict[str, Any], allowed: set[str] = frozenset()) -> list[str]:
    """What changed from `before` to `after` beyond the `allowed` paths (temporaries are never allowed)."""
    changes = []
    for k in sorted(set(before) | set(after)):
        if k in allowed and ".tmp" not in k:
            continue
        if before.get(k, "<none>") != after.get(k, "<none>"):
            what = "removed" if k not in after else "created" if k not in before else "changed"
            changes.append(f"{k} {what}")
    return changes


def _write_attack(writer: str, case: str) -> Callable[[Ctx], Verdict]:
    def run(ctx: Ctx) -> Verdict:
        import resource
        name, write, read = _writers()[writer]
        d = ctx.dir
        target = d / name
        ow = False
        immutable = False
        expect = "refuse"
        allowed: set[str] = set()
        if case == "new":
            expect, allowed = "correct", {name}
        elif case == "exists":
            target.write_bytes(PRECIOUS)
        elif case == "exists-overwrite":
            target.write_bytes(PRECIOUS)
            ow, expect, allowed = True, "correct", {name}
        elif case == "missing-folder":
            target = d / "no" / "such" / name
        elif case == "parent-is-file":
            (d / "afile").write_bytes(PRECIOUS)
            target = d / "afile" / name
        elif case == "target-is-folder":
            target.mkdir()
            (target / "inside").write_bytes(PRECIOUS)
            ow = True
        elif case == "unwritable-folder":
            sub = d / "ro"
            sub.mkdir()
            immutable = make_unwritable(sub)
            target = sub / name
        elif case in ("file-size-limit", "file-size-limit-overwrite"):
            if case.endswith("overwrite"):
                target.write_bytes(PRECIOUS)
                ow = True
        elif case == "symlink-to-precious":
            (d / "precious").write_bytes(PRECIOUS)
            os.symlink(d / "precious", target)
        elif case == "symlink-to-precious-overwrite":
            (d / "precious").write_bytes(PRECIOUS)
            os.symlink(d / "precious", target)
            ow, expect, allowed = True, "correct", {name}
        elif case == "dangling-symlink":
            os.symlink(d / "nowhere", target)
        elif case == "path-none":
            target = None
        elif case == "path-nul":
            target = d / "a\x00b"
        elif case == "name-is-dot":
            target = d / "."
        before = snapshot(d)
        if case == "unwritable-folder" and not immutable:
            as_nobody()
        limited = case.startswith("file-size-limit")
        if limited:
            soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
            resource.setrlimit(resource.RLIMIT_FSIZE, (FSIZE_LIMIT, hard))
        try:
            v = judge(lambda: write(target, ow), "refuse" if expect == "refuse" else "either")
        finally:
            if limited:
                resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
        changes = _changes(before, snapshot(d), allowed if v.kind != "refused" else set())
        if changes:
            return bad("data-loss", f"{v.kind} ({v.detail[:120]}), and then: {', '.join(changes)[:300]}")
        if v.cls == "well" and expect == "correct" and read is not None:
            back = judge(lambda: read(target))
            if back.kind != "correct":
                return bad("wrong-answer", f"written, but not read back: {back.detail}")
            if case == "symlink-to-precious-overwrite" and (d / "precious").read_bytes() != PRECIOUS:
                return bad("data-loss", "overwriting a symlink wrote through it into the file it points to")
        return v
    return run


WRITE_CASES = ["new", "exists", "exists-overwrite", "missing-folder", "parent-is-file", "target-is-folder",
               "unwritable-folder", "file-size-limit", "file-size-limit-overwrite", "symlink-to-precious",
               "symlink-to-precious-overwrite", "dangling-symlink", "path-none", "path-nul", "name-is-dot"]


@section
def write_attacks() -> None:
    for writer in _writers():
        for case in WRITE_CASES:
            add(f"writes/{writer}/{case}", _write_attack(writer, case))

# ---------------------------------------------------------------------- the command line
OUTPUT_FLAGS = ("--out", "--json", "--rrd", "--csv", "--png", "--out-dir")
# Commands whose valid run takes seconds even in their quick form get a deadline of a few times that
# (a run that takes longer is a hang); of the slowest only the attacks that must be refused (and one
# valid run) are made.
COMMAND_DEADLINES = {"jacnet tower": 90.0, "jacnet learn": 30.0, "bench bounce": 30.0, "flights evaluate": 20.0,
                     "flights table-tennis": 30.0, "flights predict": 20.0, "flights learn": 20.0, "compare": 20.0,
                     "design rig": 20.0}
SLOW_COMMANDS = {"jacnet tower"}
LONG_FLAGS = {"--ablations"}    # a valid run with it is the five benchmarks, a minute


def _tt_points(path: Path, n_shots: int) -> None:
    """The first `n_shots` of the bundled table-tennis flights as a points file in metres."""
    import csv
    src = ROOT / "datasets" / "table_tennis_125hz" / "trajectories.csv"
    out, shots = ["shot_id,t_s,x_m,y_m,z_m"], []
    with open(src, encoding="utf-8") as fh:
        rows = csv.reader(fh)
        next(rows)
        for r in rows:
            if r[0] not in shots:
                shots.append(r[0])
            if len(shots) > n_shots:
                break
            out.append(",".join([r[0], r[1], *(repr(float(v) / 1000.0) for v in r[2:5])]))
    path.write_text("\n".join(out) + "\n", encoding="utf-8")


def _tt_small(folder: Path, n_shots: int) -> None:
    """The bundled table-tennis data folder cut to its first `n_shots` shots (the benchmark in seconds)."""
    import csv
    src = ROOT / "datasets" / "table_tennis_125hz"
    folder.mkdir()
    with open(src / "shot_index.csv", encoding="utf-8") as fh:
        keep = {r[0] for r in list(csv.reader(fh))[1: n_shots + 1]}
    for name in ("shot_index.csv", "trajectories.csv", "crossing_errors.csv", "latency.csv"):
        with open(src / name, encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
        with open(folder / name, "w", encoding="utf-8", newline="") as fh:
            w = csv.writer(fh, lineterminator="\n")
            w.writerow(rows[0])
            w.writerows(r for r in rows[1:] if r[0] in keep)
    for name in ("paired_bootstrap_ci.csv", "table_corners.csv", "LICENSE", "README.md", "SOURCE_README.md"):
        shutil.copy(src / name, folder / name)


def cli_bases() -> dict[str, list[str]]:
    """A valid, fast command line of every command (outputs in the scratch folder)."""
    F = fixture_files()
    if not (F / "tt.csv").exists():
        _tt_points(F / "tt.csv", 24)
    if not (F / "tt-small").exists():
        _tt_small(F / "tt-small", 60)
    return {
        "scenarios": ["scenarios"],
        "estimators": ["estimators"],
        "dataset make": ["dataset", "make", "tennis", "--analytic", "--quiet", "--throws", "1", "--out", "d.npz"],
        "dataset info": ["dataset", "info", str(LUND)],
        "rig show": ["rig", "show", str(F / "rig.toml")],
        "rig view": ["rig", "view", str(F / "rig.toml"), "--rrd", "r.rrd"],
        "rig convert": ["rig", "convert", str(F / "rig.toml"), "--out", "conv.toml", "--format", "toml"],
        "view": ["view", str(LUND), "--rrd", "v.rrd"],
        "track": ["track", "--rig", str(F / "rig.toml"), "--detections", str(F / "pixels.csv"), "--json", "t.json",
                  "--quiet"],
        "bench sim": ["bench", "sim", "--quick", "--quiet", "--json", "b.json"],
        "bench estimators": ["bench", "estimators", "--quick", "--quiet", "--json", "b.json"],
        "bench jacnet": ["bench", "jacnet", "--quick", "--quiet", "--json", "b.json"],
        "bench geometry": ["bench", "geometry", "--quick", "--quiet", "--json", "b.json"],
        "bench bounce": ["bench", "bounce", "--quick", "--quiet", "--json", "b.json"],
        "compare": ["compare", "tennis", "--throws", "2", "--analytic", "--quiet", "--json", "c.json"],
        "catch": ["catch", "--analytic", "--throws", "1", "--quiet", "--json", "k.json"],
        "design rig": ["design", "rig", "--throws", "1", "--design-throws", "1", "--starts", "1", "--maxiter", "1",
                       "--quiet", "--json", "dr.json"],
        "jacnet tower": ["jacnet", "tower", "--blocks", "2", "--runs", "1", "--quiet", "--json", "jt.json"],
        "jacnet learn": ["jacnet", "learn", "--positionings", "5", "--quiet", "--json", "jl.json"],
        "sweep": ["sweep", "tennis", "--vary", "sigma_px=0.5,1", "--throws", "1", "--analytic", "--quiet", "--csv",
                  "s.csv"],
        "flights table-tennis": ["flights", "table-tennis", "--backend", "lm", "--data", str(F / "tt-small"),
                                 "--quiet", "--json", "f.json"],
        "flights evaluate": ["flights", "evaluate", str(F / "tt.csv"), "--folds", "2", "--backend", "lm", "--quiet",
                             "--json", "fe.json"],
        "flights learn": ["flights", "learn", str(F / "tt.csv"), "--out", "pl.json", "--quiet"],
        "flights predict": ["flights", "predict", str(F / "tt.csv"), "--priors", str(F / "priors.json"), "--json",
                            "fp.json", "--quiet"],
        "demo": ["demo", "--out-dir", "dd", "--quiet"],
    }


def cli_options() -> dict[str, list[tuple[str, Any]]]:
    """Every leaf command's options (walked from `estim_cli.app.build_parser`): (flag or positional, action)."""
    from estim_cli.app import build_parser

    out: dict[str, list[tuple[str, Any]]] = {}

    def walk(p: argparse.ArgumentParser, prefix: list[str]) -> None:
        subs = [a for a in p._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs:
            out[" ".join(prefix)] = [((a.option_strings or [a.dest])[0], a) for a in p._actions
                                     if a.dest != "help"]
        for s in subs:
            for name, sp in s.choices.items():
                walk(sp, [*prefix, name])
    walk(build_parser(), [])
    return out


def _scratch(d: Path) -> bool:
    """What a user's folder holds: files the commands must never change without --force."""
    (d / "afile").write_bytes(PRECIOUS)
    (d / "adir").mkdir()
    (d / "adir" / "keep").write_bytes(PRECIOUS)
    (d / "notes.txt").write_text("not a dataset\n", encoding="utf-8")
    (d / "latin1.toml").write_bytes('name = "caf\u00e9"\n'.encode("latin-1"))
    (d / "bad.toml").write_text("schema = [", encoding="utf-8")
    for ext in ("npz", "json", "rrd", "csv", "png", "toml", "yaml"):
        (d / f"old.{ext}").write_bytes(PRECIOUS)
    (d / "trunc.npz").write_bytes(LUND.read_bytes()[:5000])
    (d / "ro").mkdir()
    immutable = make_unwritable(d / "ro")
    os.mkfifo(d / "pipe.csv")
    return immutable


def _suffix(flag: str, base: list[str]) -> str:
    if flag in base:
        name = base[base.index(flag) + 1]
        return Path(name).suffix or ""
    return {"--json": ".json", "--rrd": ".rrd", "--csv": ".csv", "--png": ".png", "--out": ".npz"}.get(flag, "")


INT_VALUES = [("x", "x", "refuse"), ("empty", "", "refuse"), ("fraction", "1.5", "refuse"), ("neg", "-1", "refuse"),
              ("zero", "0", "count"), ("exp", "1e3", "refuse"), ("hex", "0x10", "refuse"),
              ("huge", "99999999999999999999", "either")]
FLOAT_VALUES = [("nan", "nan", "refuse"), ("inf", "inf", "refuse"), ("-inf", "-inf", "refuse"),
                ("text", "abc", "refuse"), ("empty", "", "refuse"), ("1e400", "1e400", "refuse"),
                ("neg", "-1", "either"), ("zero", "0", "either"), ("tiny", "1e-300", "either"),
                ("comma", "0,5", "refuse")]
STR_VALUES = [("empty", "", "either"), ("comma", ",", "either"), ("bogus", "bogus", "either"),
              ("space", "   ", "either"), ("nan", "nan", "either")]
# What a string option must refuse (every one of these values is wrong for it)
STR_REFUSE = {"--estimator", "--estimators", "--format", "--shot", "--table", "--plane", "--vary", "--region",
              "--scenario", "scenario", "--scheduler"}
INPUT_VALUES = [("missing", "missing.csv", "refuse"), ("folder", "adir", "refuse"), ("text", "notes.txt", "refuse"),
                ("fifo", "pipe.csv", "refuse"), ("empty", "", "refuse"), ("dev-zero", "/dev/zero", "refuse"),
                ("truncated", "trunc.npz", "refuse")]
COUNT_MAY_BE_ZERO = {"--seed"}
SPECIAL_VALUES: dict[str, list[tuple[str, str, str]]] = {
    "--table": [("z-text", "z=abc", "refuse"), ("z-nan", "z=nan", "refuse"), ("x-axis", "x=1", "refuse"),
                ("file", "table.toml", "refuse"), ("z-inf", "z=inf", "refuse"), ("z-ok", "z=0.76", "either"),
                ("auto", "auto", "either")],
    "--plane": [("y-inf", "y=inf", "refuse"), ("w-axis", "w=1", "refuse"), ("no-value", "y=", "refuse"),
                ("y-ok", "y=1.0", "either"), ("two", "y=1,x=2", "refuse")],
    "--vary": [("unknown", "nope=1", "refuse"), ("no-values", "sigma_px=", "refuse"), ("neg", "sigma_px=-1", "refuse"),
               ("nan", "sigma_px=nan", "refuse"), ("double-comma", "sigma_px=1,,2", "refuse"),
               ("no-equals", "sigma_px", "refuse"), ("huge-rate", "rate_hz=1e9", "refuse")],
    "--scheduler": [("unreachable", "tcp://127.0.0.1:9", "refuse"), ("garbage", "not an address", "refuse")],
    "--estimator": [("unknown", "bogus", "refuse"), ("empty", "", "refuse"), ("commas", "gtsam,,ukf", "refuse"),
                    ("bounce-without-table", "gtsam_bounce", "refuse"), ("case", "GTSAM", "either"),
                    ("spaces", " gtsam ", "either")],
    "--estimators": [("unknown", "bogus", "refuse"), ("empty", "", "refuse"), ("commas", "ekf,,ukf", "refuse"),
                     ("repeat", "ekf,ekf", "either")],
    "--time-offsets": [("estimate", "estimate", "either"), ("bogus", "bogus", "refuse"), ("empty", "", "refuse")],
    "--clock-offsets-ms": [("ok", "20", "either"), ("neg", "-20", "either"), ("seconds-huge", "1e9", "refuse"),
                           ("nan", "nan", "refuse"), ("text", "x", "refuse"), ("list", "20,30", "refuse")],
}


def _values_for(cmd: str, flag: str, action: Any, base: list[str]) -> list[tuple[str, list[str], str]]:
    """(label, the arguments to add, expectation) for one option of one command."""
    if isinstance(action, (argparse._StoreTrueAction, argparse._StoreConstAction)):
        return [("twice", [flag, flag], "either")]
    positional = not flag.startswith("-")
    values: list[tuple[str, str, str]]
    if flag in SPECIAL_VALUES and not (flag == "--estimator" and cmd == "sweep"):
        values = SPECIAL_VALUES[flag]
    elif action.choices:
        values = [("bogus", "bogus", "refuse"), ("empty", "", "refuse"), ("upper", str(action.choices[0]).upper(),
                                                                               "refuse")]
    elif action.type is int:
        values = [(lab, v, ("either" if flag in COUNT_MAY_BE_ZERO else "refuse") if e == "count" else e)
                  for lab, v, e in INT_VALUES]
    elif action.type is float:
        values = FLOAT_VALUES
    elif flag == "--out-dir":
        values = [("missing-folder", "nodir/x", "either"), ("folder", "adir", "either"), ("a-file", "afile", "refuse"),
                  ("empty", "", "refuse"), ("unwritable-folder", "ro/x", "refuse")]
    elif action.type is Path and flag in OUTPUT_FLAGS:
        ext = _suffix(flag, base)
        values = [("missing-folder", f"nodir/x{ext}", "refuse"), ("folder", "adir", "refuse"),
                  ("existing", f"old{ext}" if ext else "afile", "refuse"), ("wrong-suffix", "x.wrong", "either"),
                  ("parent-is-file", f"afile/x{ext}", "refuse"), ("empty", "", "refuse"),
                  ("unwritable-folder", f"ro/x{ext}", "refuse"), ("upper-suffix", f"x{ext.upper()}", "either")]
    elif action.type is Path:
        values = INPUT_VALUES
    elif positional and flag == "scenario":
        values = [("unknown", "nope", "refuse"), ("empty", "", "refuse"), ("text-file", "notes.txt", "refuse"),
                  ("dataset", str(LUND), "refuse"), ("latin1", "latin1.toml", "refuse"),
                  ("broken-toml", "bad.toml", "refuse"), ("folder", "adir", "refuse")]
    else:
        values = [(lab, v, "refuse" if flag in STR_REFUSE and e == "either" and lab != "space" else e)
                  for lab, v, e in STR_VALUES]
    out = []
    for label, value, expect in values:
        if action.nargs == 2:
            args = [flag, value, value] if not positional else [value, value]
        else:
            args = [flag, value] if not positional else [value]
        out.append((label, args, expect))
    return out


def _with(base: list[str], cmd: str, flag: str, args: list[str], action: Any) -> list[str]:
    """`base` with `flag` set to `args` (replacing its value there, or the positional)."""
    words = cmd.split()
    head, rest = base[: len(words)], list(base[len(words):])
    if not flag.startswith("-"):                         # a positional: replace the first one
        n_pos = 1
        if rest and not rest[0].startswith("-"):
            rest = rest[n_pos:]
        return [*head, *args, *rest]
    if flag in rest and not isinstance(action, (argparse._StoreTrueAction, argparse._StoreConstAction)):
        i = rest.index(flag)
        width = 3 if action.nargs == 2 else 2
        rest = rest[:i] + rest[i + width:]
    if isinstance(action, argparse._StoreTrueAction) and flag in rest:
        rest.remove(flag)
    return [*head, *rest, *args]


def run_cli(argv: list[str], drop_root: bool = False) -> tuple[int | None, str, str, BaseException | None]:
    """(status, stdout, stderr, the exception that escaped `main` or None), run in this process."""
    from estim_cli.app import main as estim_main
    out, err = io.StringIO(), io.StringIO()
    if drop_root:
        as_nobody()
    exc: BaseException | None = None
    rc: int | None = None
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), warnings.catch_warnings():
        warnings.simplefilter("default")
        try:
            rc = estim_main(argv)
        except SystemExit as e:
            rc = e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
        except BaseException as e:  # noqa: BLE001 - a traceback for the user
            exc = e
    return rc, out.getvalue(), err.getvalue(), exc


def outputs_of(argv: list[str]) -> list[str]:
    return [argv[i + 1] for i, a in enumerate(argv[:-1]) if a in OUTPUT_FLAGS]


def check_outputs(d: Path, argv: list[str]) -> None:
    """Raise `Bad` if an output a successful command names is missing or not whole."""
    for name in outputs_of(argv):
        p = d / name
        if name.endswith(("/", "dd")) or "--out-dir" in argv and name == argv[argv.index("--out-dir") + 1]:
            if not p.is_dir() or not any(p.iterdir()):
                raise Bad("wrong-answer", f"status 0 but the folder {name} is missing or empty")
            continue
        if p.is_dir():
            if not any(p.iterdir()):
                raise Bad("wrong-answer", f"status 0 but the folder {name} is empty")
            continue
        if not p.is_file() or p.stat().st_size == 0:
            raise Bad("wrong-answer", f"status 0 but {name} is missing or empty")
        data = p.read_bytes()
        suffix = p.suffix.lower()
        if suffix == ".json":
            try:
                json.loads(data)
            except ValueError as exc:
                raise Bad("wrong-answer", f"{name} is not JSON: {exc}") from None
        elif suffix == ".png" and not data.startswith(b"\x89PNG"):
            raise Bad("wrong-answer", f"{name} is not a PNG")
        elif suffix == ".npz":
            import zipfile
            try:
                zipfile.ZipFile(p).testzip()
            except (zipfile.BadZipFile, OSError) as exc:
                raise Bad("wrong-answer", f"{name} is not a whole npz: {exc}") from None


def cli_verdict(d: Path, argv: list[str], expect: str, before: dict[str, Any],
                rc: int | None, out: str, err: str, exc: BaseException | None,
                extra_check: Callable[[Path, str], None] | None = None) -> Verdict:
    after = snapshot(d)
    shown = " ".join(argv)
    if exc is not None:
        if isinstance(exc, KeyboardInterrupt):
            return bad("raw-exception", f"estim {shown}: KeyboardInterrupt escaped main")
        return bad("raw-exception", f"estim {shown}: {type(exc).__name__}: {_short(str(exc), 200)} [{_where(exc)}]")
    if "Traceback (most recent call last)" in err:
        return bad("cli-output", f"estim {shown}: a traceback on stderr: {err.strip().splitlines()[-1][:200]}")
    temps = [k for k in after if ".tmp" in Path(k).name and k not in before]
    if temps:
        return bad("data-loss", f"estim {shown}: status {rc}, temporaries left: {temps[:3]}")
    if rc == 2:
        lines = [ln for ln in err.strip().splitlines() if ln.strip()]
        if len(lines) != 1 or not lines[0].startswith("estim: error: "):
            return bad("cli-output", f"estim {shown}: status 2 with stderr {err.strip()[-300:]!r}")
        changes = _changes(before, after)
        if changes:
            return bad("data-loss", f"estim {shown}: status 2 ({lines[0][:120]}), but {', '.join(changes)[:200]}")
        return well("refused", lines[0][:200])
    if rc != 0:
        return bad("cli-output", f"estim {shown}: status {rc}; stderr {err.strip()[-300:]!r}")
    allowed = {str(Path(n)) for n in outputs_of(argv)}
    allowed |= {k for k in after for n in allowed if k.startswith(n + "/")}
    allowed |= {str(p) for n in list(allowed) for p in Path(n).parents if str(p) != "." and str(p) not in before}
    if "--force" not in argv:      # then a file the user had may not change, in an output folder neither
        allowed = {k for k in allowed if k not in before or before[k] == "<dir>"}
    changes = _changes(before, after, allowed)
    if changes:
        return bad("data-loss", f"estim {shown}: status 0, but {', '.join(changes)[:300]}")
    if expect == "refuse":
        return bad("silent-accept", f"estim {shown}: status 0; stdout {out.strip()[-160:]!r}")
    try:
        check_outputs(d, argv)
        if extra_check is not None:
            extra_check(d, out)
    except Bad as b:
        return bad(b.kind, f"estim {shown}: {b.detail}")
    return well("correct", f"status 0: {out.strip()[-120:]!r}")


def _cli_attack(argv: list[str], expect: str, drop_root: bool = False,
                extra_check: Callable[[Path, str], None] | None = None) -> Callable[[Ctx], Verdict]:
    def run(ctx: Ctx) -> Verdict:
        immutable = _scratch(ctx.dir)
        before = snapshot(ctx.dir)
        rc, out, err, exc = run_cli(argv, drop_root=drop_root and not immutable)
        return cli_verdict(ctx.dir, argv, expect, before, rc, out, err, exc, extra_check)
    return run


def _track_json_check(want_offsets: bool) -> Callable[[Path, str], None]:
    def check(d: Path, out: str) -> None:
        data = json.loads((d / "t.json").read_text(encoding="utf-8"))
        states = data.get("states") or []
        if not states:
            raise Bad("wrong-answer", "the track JSON holds no states")
        t0 = states[len(states) // 2]
        p = np.asarray(t0["p_world"], float)
        err = float(np.linalg.norm(p - truth_at(float(t0["t_s"]))[:3]))
        if not err < 0.02:
            raise Bad("wrong-answer", f"the tracked position at t = {t0['t_s']:.3f} s is {err:.3g} m off")
        if want_offsets and set(data.get("time_offsets_s", {})) != {"a", "b"}:
            raise Bad("wrong-answer", f"--time-offsets estimate, but time_offsets_s = {data.get('time_offsets_s')}")
    return check


@section
def cli_attacks() -> None:
    bases = cli_bases()
    options = cli_options()
    for cmd, base in bases.items():
        timeout = COMMAND_DEADLINES.get(cmd, TIMEOUT_S)
        heavy = cmd in SLOW_COMMANDS
        add(f"cli/{cmd}/valid", _cli_attack(base, "either",
                                            extra_check=_track_json_check(False) if cmd == "track" else None),
            timeout_s=timeout, heavy=heavy)
        add(f"cli/{cmd}/help", _cli_attack([*cmd.split(), "--help"], "either"))
        add(f"cli/{cmd}/unknown-option", _cli_attack([*base, "--bogus-option"], "refuse"))
        for flag, action in options[cmd]:
            if flag in ("--force", "--quiet", "--spawn", "--render", "--images", "--render-once"):
                continue                 # --render renders with pybullet (minutes); --spawn opens a viewer
            for label, args, expect in _values_for(cmd, flag, action, base):
                if heavy and expect != "refuse":
                    continue
                argv = _with(base, cmd, flag, args, action)
                drop = label == "unwritable-folder"
                long_run = flag in LONG_FLAGS and expect != "refuse"
                add(f"cli/{cmd}/{flag.lstrip('-')}={label}", _cli_attack(argv, expect, drop_root=drop),
                    timeout_s=max(timeout, 90.0) if long_run else timeout, heavy=heavy or long_run)
        if any(f in base for f in OUTPUT_FLAGS) and not heavy:
            flag = next(f for f in base if f in OUTPUT_FLAGS)
            ext = _suffix(flag, base)
            argv = _with(base, cmd, flag, [flag, f"old{ext}"], dict(options[cmd])[flag])
            add(f"cli/{cmd}/{flag.lstrip('-')}=existing+force", _cli_attack([*argv, "--force"], "either"),
                timeout_s=timeout, heavy=heavy)
    # the command line as a whole
    for label, argv, expect in [("no-arguments", [], "refuse"), ("unknown-command", ["bogus"], "refuse"),
                                ("only-an-option", ["--throws", "3"], "refuse"), ("empty-word", [""], "refuse"),
                                ("help", ["--help"], "either"), ("dataset-alone", ["dataset"], "refuse"),
                                ("track-nothing", ["track"], "refuse")]:
        add(f"cli/estim/{label}", _cli_attack(argv, expect))
    # an output folder that already holds the outputs: nothing the user had may change without --force
    def demo_into_full_folder(ctx: Ctx) -> Verdict:
        _scratch(ctx.dir)
        (ctx.dir / "adir" / "catch.json").write_bytes(PRECIOUS)
        (ctx.dir / "adir" / "catch.rrd").write_bytes(PRECIOUS)
        before = snapshot(ctx.dir)
        argv = ["demo", "--out-dir", "adir", "--quiet"]
        rc, out, err, exc = run_cli(argv)
        return cli_verdict(ctx.dir, argv, "either", before, rc, out, err, exc)
    add("cli/demo/out-dir=holds-the-outputs", demo_into_full_folder)
    # the new features end to end
    F = fixture_files()
    add("cli/track/time-offsets=estimate+isam2",
        _cli_attack(["track", "--rig", str(F / "rig.toml"), "--detections", str(F / "pixels.csv"), "--time-offsets",
                     "estimate", "--estimator", "isam2", "--json", "t.json", "--quiet"], "either",
                    extra_check=_track_json_check(True)))
    add("cli/track/time-offsets=estimate",
        _cli_attack(["track", "--rig", str(F / "rig.toml"), "--detections", str(F / "pixels.csv"), "--time-offsets",
                     "estimate", "--json", "t.json", "--quiet"], "either", extra_check=_track_json_check(True)))
    add("cli/track/time-offsets=estimate+ekf",
        _cli_attack(["track", "--rig", str(F / "rig.toml"), "--detections", str(F / "pixels.csv"), "--time-offsets",
                     "estimate", "--estimator", "ekf", "--json", "t.json", "--quiet"], "refuse"))
    add("cli/track/time-offsets=estimate+points",
        _cli_attack(["track", "--detections", str(F / "points.csv"), "--shot", "s1", "--time-offsets", "estimate",
                     "--json", "t.json", "--quiet"], "either"))
    add("cli/track/points-shot=s1",
        _cli_attack(["track", "--detections", str(F / "points.csv"), "--shot", "s1", "--json", "t.json",
                     "--quiet"], "either", extra_check=_track_json_check(False)))
    add("cli/track/points-several-shots-no-shot",
        _cli_attack(["track", "--detections", str(F / "points.csv"), "--json", "t.json", "--quiet"], "refuse"))
    add("cli/track/pixels-without-rig",
        _cli_attack(["track", "--detections", str(F / "pixels.csv"), "--json", "t.json", "--quiet"], "refuse"))
    add("cli/track/rig-twice",
        _cli_attack(["track", "--rig", str(F / "rig.toml"), "--rig", str(F / "rig.toml"), "--detections",
                     str(F / "pixels.csv"), "--quiet"], "refuse"))
    add("cli/compare/clock-offsets-ms=20+throws=2",
        _cli_attack(["compare", "tennis", "--clock-offsets-ms", "20", "--throws", "2", "--quiet", "--json", "c.json"],
                    "either"), timeout_s=30.0)
    add("cli/compare/clock-offsets-ms=20+lund2002",
        _cli_attack(["compare", "lund2002", "--clock-offsets-ms", "20", "--throws", "2", "--quiet"], "either"),
        timeout_s=30.0)

# ---------------------------------------------------------------------- processes: Ctrl-C, two writers, ulimit -f
def _estim_proc(argv: list[str], cwd: Path) -> Any:
    import subprocess
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONUNBUFFERED="1", PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, "-m", "estim_cli", *argv], cwd=cwd, env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _temporaries(folder: Path) -> list[str]:
    return [str(p.relative_to(folder)) for p in folder.rglob("*") if ".tmp" in p.name]


def _signal_attack(argv: list[str], sig: int, when: str, old: str | None) -> Callable[[Ctx], Verdict]:
    """Send `sig` to a real `estim` process: once a temporary output appears ("mid-write"), or
    0.3 s after the start ("early", still importing). With `old`, that output existed and --force
    is given: it must stay whole (the old bytes, or the whole new file)."""
    status = {signal.SIGINT: 130, signal.SIGTERM: 143}[sig]
    # Exiting by the signal itself is the same status to a shell (128 + n): CPython does so after a
    # Ctrl-C that landed in code it ran through PyRun_String (pybind11 modules), even once caught.
    died_of = -int(sig)

    def run(ctx: Ctx) -> Verdict:
        d = ctx.dir
        if old is not None:
            (d / old).write_bytes(PRECIOUS)
        before = snapshot(d)
        proc = _estim_proc(argv, d)
        sent, t_end = False, time.monotonic() + 30.0
        if when == "early":
            time.sleep(0.3)
            proc.send_signal(sig)
            sent = True
        while not sent and time.monotonic() < t_end and proc.poll() is None:
            if _temporaries(d):
                proc.send_signal(sig)
                sent = True
                break
            time.sleep(0.002)
        try:
            _, err = proc.communicate(timeout=30)
        except Exception:  # noqa: BLE001
            proc.kill()
            return bad("hang", f"estim {' '.join(argv)} did not end 30 s after the signal")
        shown = f"estim {' '.join(argv)} ({signal.Signals(sig).name} {when})"
        if "Traceback" in err:
            return bad("cli-output", f"{shown}: a traceback: {err.strip().splitlines()[-1][:200]}")
        if _temporaries(d):
            return bad("data-loss", f"{shown}: temporaries left: {_temporaries(d)}")
        if proc.returncode == died_of:
            proc.returncode = status
        if proc.returncode not in (status, 0):
            return bad("cli-output", f"{shown}: status {proc.returncode}; {err.strip()[-200:]!r}")
        if old is not None:
            data = (d / old).read_bytes() if (d / old).is_file() else None
            if data is None:
                return bad("data-loss", f"{shown}: the old {old} is gone")
            if data != PRECIOUS and proc.returncode == status and len(data) < 64:
                return bad("data-loss", f"{shown}: {old} holds {len(data)} bytes, neither the old nor a whole new file")
        if proc.returncode == status:
            changes = _changes(before, snapshot(d))
            if changes and old is None:
                return bad("data-loss", f"{shown}: interrupted, yet {', '.join(changes)[:200]}")
            if not sent:
                return well("correct", "finished before the signal")
            return well("refused", f"status {status}: {err.strip()[-120:]!r}")
        return well("correct", "finished before the signal arrived (status 0, outputs whole)")
    return run


def _race_attack(argv: list[str], output: str, force: bool) -> Callable[[Ctx], Verdict]:
    """Two `estim` processes write the same output at once: without --force exactly one succeeds and
    the other is refused; with --force both succeed; the file is whole either way."""
    def run(ctx: Ctx) -> Verdict:
        d = ctx.dir
        args = [*argv, "--force"] if force else argv
        procs = [_estim_proc(args, d) for _ in range(2)]
        outs = []
        for p in procs:
            try:
                outs.append(p.communicate(timeout=PROCESS_TIMEOUT_S - 5))
            except Exception:  # noqa: BLE001
                for q in procs:
                    q.kill()
                return bad("hang", f"estim {' '.join(args)} (two at once) did not end")
        codes = sorted(p.returncode for p in procs)
        shown = f"two of estim {' '.join(args)}"
        errs = " | ".join(e.strip()[-160:] for _, e in outs)
        if any("Traceback" in e for _, e in outs):
            return bad("cli-output", f"{shown}: a traceback: {errs}")
        if _temporaries(d):
            return bad("data-loss", f"{shown}: temporaries left: {_temporaries(d)}")
        want = [0, 0] if force else [0, 2]
        if codes != want and not (not force and codes == [0, 0]):
            return bad("cli-output", f"{shown}: statuses {codes}, expected {want}: {errs}")
        if not force and codes == [0, 0]:
            return bad("data-loss", f"{shown}: both succeeded without --force (one replaced the other's file)")
        try:
            check_outputs(d, args)
        except Bad as b:
            return bad(b.kind, f"{shown}: {b.detail}")
        return well("correct", f"statuses {codes}; {output} whole")
    return run


def _fsize_attack(argv: list[str], old: str | None) -> Callable[[Ctx], Verdict]:
    """`estim` under ``ulimit -f`` (RLIMIT_FSIZE, a few hundred bytes): one line, status 2, nothing
    half-written, and (with --force) the old file untouched."""
    def run(ctx: Ctx) -> Verdict:
        import resource
        d = ctx.dir
        args = list(argv)
        if old is not None:
            (d / old).write_bytes(PRECIOUS)
            args.append("--force")
        before = snapshot(d)
        soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
        resource.setrlimit(resource.RLIMIT_FSIZE, (FSIZE_LIMIT, hard))
        try:
            rc, out, err, exc = run_cli(args)
        finally:
            resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
        v = cli_verdict(d, args, "refuse", before, rc, out, err, exc)
        if v.kind == "silent-accept":
            written = [n for n in outputs_of(args) if (d / n).is_file()]
            sizes = {n: (d / n).stat().st_size for n in written}
            if any(s > FSIZE_LIMIT for s in sizes.values()):
                return bad("wrong-answer", f"status 0 under ulimit -f {FSIZE_LIMIT} B with outputs {sizes}?")
            return bad("data-loss", f"estim {' '.join(args)}: status 0 under ulimit -f {FSIZE_LIMIT} B: outputs "
                                    f"{sizes} cannot be whole")
        return v
    return run


@section
def process_attacks() -> None:
    F = fixture_files()
    writes: list[tuple[str, list[str], str]] = [
        ("view-rrd", ["view", str(LUND), "--rrd", "v.rrd"], "v.rrd"),
        ("dataset-make-npz", ["dataset", "make", "tennis", "--analytic", "--quiet", "--throws", "3", "--out", "d.npz"],
         "d.npz"),
        ("sweep-csv", ["sweep", "tennis", "--vary", "sigma_px=0.5,1", "--throws", "1", "--analytic", "--quiet",
                       "--csv", "s.csv"], "s.csv"),
        ("sweep-png", ["sweep", "tennis", "--vary", "sigma_px=0.5,1", "--throws", "1", "--analytic", "--quiet",
                       "--png", "s.png"], "s.png"),
        ("compare-json", ["compare", "tennis", "--throws", "2", "--analytic", "--quiet", "--json", "c.json"],
         "c.json"),
        ("rig-convert", ["rig", "convert", str(F / "rig.toml"), "--out", "conv.toml", "--format", "toml"],
         "conv.toml"),
        ("track-rrd", ["track", "--rig", str(F / "rig.toml"), "--detections", str(F / "pixels.csv"), "--rrd", "t.rrd",
                       "--quiet"], "t.rrd"),
        ("track-json", ["track", "--rig", str(F / "rig.toml"), "--detections", str(F / "pixels.csv"), "--json",
                        "t.json", "--quiet"], "t.json"),
        ("flights-learn", ["flights", "learn", str(F / "tt.csv"), "--out", "pl.json", "--quiet"], "pl.json"),
        ("catch-rrd", ["catch", "--analytic", "--throws", "1", "--quiet", "--rrd", "k.rrd"], "k.rrd"),
        ("bench-geometry-json", ["bench", "geometry", "--quick", "--quiet", "--json", "b.json"], "b.json"),
        ("jacnet-learn-json", ["jacnet", "learn", "--positionings", "5", "--quiet", "--json", "jl.json"], "jl.json"),
    ]
    for label, argv, output in writes:
        add(f"process/ulimit-f/{label}", _fsize_attack(argv, None), timeout_s=20.0)
        add(f"process/ulimit-f/{label}+force", _fsize_attack(argv, output), timeout_s=20.0)
    for label, argv, output in writes[:8]:
        add(f"process/sigint-mid-write/{label}", _signal_attack(argv, signal.SIGINT, "mid-write", None),
            timeout_s=PROCESS_TIMEOUT_S, heavy=True)
        add(f"process/sigint-mid-write/{label}+force",
            _signal_attack([*argv, "--force"], signal.SIGINT, "mid-write", output), timeout_s=PROCESS_TIMEOUT_S,
            heavy=True)
    for label, argv, output in [*writes[:3], writes[4], writes[6]]:
        add(f"process/sigterm-mid-write/{label}+force",
            _signal_attack([*argv, "--force"], signal.SIGTERM, "mid-write", output), timeout_s=PROCESS_TIMEOUT_S,
            heavy=True)
        add(f"process/sigint-early/{label}", _signal_attack(argv, signal.SIGINT, "early", None),
            timeout_s=PROCESS_TIMEOUT_S, heavy=True)
    for label, argv, output in [writes[0], writes[1], writes[2], writes[4], writes[7]]:
        add(f"process/two-writers/{label}", _race_attack(argv, output, False), timeout_s=PROCESS_TIMEOUT_S,
            heavy=True)
        add(f"process/two-writers/{label}+force", _race_attack(argv, output, True), timeout_s=PROCESS_TIMEOUT_S,
            heavy=True)

# ---------------------------------------------------------------------- objects: wrong types and odd combinations
def _object_cases() -> list[tuple[str, Callable[[], Any], str]]:
    """(id, call, expectation) of calls that mix the library's objects wrongly."""
    import estim
    from estim import evaluation as ev
    from estim.io import CameraDetections, PixelDetections, PointDetections, camera_from_dict, camera_to_dict

    f = fixtures()
    rig, cams, track, points, plane, K = f["rig"], f["cams"], f["track"], f["points"], f["plane"], f["K"]
    d = camera_to_dict(cams[0])

    def edited(**kw: Any) -> dict[str, Any]:
        return {**d, **kw}

    def without(key: str) -> dict[str, Any]:
        return {k: v for k, v in d.items() if k != key}

    det = PixelDetections.from_track(rig, track)
    other = estim.Rig([estim.Camera.look_at(K, (0.0, -4.0, 1.5), (0.0, 1.0, 1.2), (1280, 720), name="x"),
                       estim.Camera.look_at(K, (3.5, -1.0, 1.8), (0.0, 1.0, 1.2), (1280, 720), name="y")])

    def est() -> Any:
        return estim.estimate_ballistic(rig, track, "ekf", sigma_px=0.5)
    setup = ev.Setup(rig, plane, 0.5, 9.82)
    throw = ev.TrueThrow(track, f["x0"])
    return [
        ("estimate_ballistic/sensor=None", lambda: estim.estimate_ballistic(None, track), "refuse"),
        ("estimate_ballistic/sensor=camera", lambda: estim.estimate_ballistic(cams[0], track), "refuse"),
        ("estimate_ballistic/sensor=list-of-cameras", lambda: estim.estimate_ballistic(list(cams), track, "ekf",
                                                                                       sigma_px=0.5), "either"),
        ("estimate_ballistic/track=None", lambda: estim.estimate_ballistic(rig, None), "refuse"),
        ("estimate_ballistic/track=array", lambda: estim.estimate_ballistic(rig, f["uv"]), "refuse"),
        ("estimate_ballistic/points-to-rig", lambda: estim.estimate_ballistic(rig, points), "refuse"),
        ("estimate_ballistic/pixels-to-point-model", lambda: estim.estimate_ballistic(estim.PointModel(), track),
         "refuse"),
        ("estimate_ballistic/three-camera-track-two-camera-rig",
         lambda: estim.estimate_ballistic(rig, estim.PixelTrack(f["t"], np.concatenate([f["uv"], f["uv"][:, :1]], 1))),
         "refuse"),
        ("estimate_ballistic/method=None", lambda: estim.estimate_ballistic(rig, track, None), "refuse"),
        ("estimate_ballistic/method=online-isam2", lambda: estim.estimate_ballistic(rig, track, "isam2"), "refuse"),
        ("estimate_ballistic/method=kf_drag", lambda: estim.estimate_ballistic(rig, track, "kf_drag"), "refuse"),
        ("estimate_ballistic/method=GTSAM", lambda: estim.estimate_ballistic(rig, track, "GTSAM"), "refuse"),
        ("estimate_ballistic/method=gtsam_spin-no-magnus", lambda: estim.estimate_ballistic(rig, track, "gtsam_spin"),
         "refuse"),
        ("estimate_ballistic/drag=estimate+gtsam_drag",
         lambda: estim.estimate_ballistic(rig, track, "gtsam_drag", drag="estimate"), "either"),
        ("estimate_ballistic/drag=0.1+gtsam_drag", lambda: estim.estimate_ballistic(rig, track, "gtsam_drag", drag=0.1),
         "refuse"),
        ("estimate_ballistic/robust=huber+ukf", lambda: estim.estimate_ballistic(rig, track, "ukf", robust="huber"),
         "refuse"),
        ("estimate_ballistic/robust=bogus", lambda: estim.estimate_ballistic(rig, track, robust="bogus"), "refuse"),
        ("estimate_ballistic/prior=dict", lambda: estim.estimate_ballistic(rig, track, "ukf_drag", prior={}), "refuse"),
        ("estimate_ballistic/policy=dict", lambda: estim.estimate_ballistic(rig, track, policy={}), "refuse"),
        ("estimate_ballistic/sigma_px+point-model",
         lambda: estim.estimate_ballistic(estim.PointModel(), points, "kf", sigma_px=0.5), "either"),
        ("OnlineTracker/method=thesis", lambda: estim.OnlineTracker(rig, "thesis"), "refuse"),
        ("OnlineTracker/update-backwards", lambda: _online_backwards(rig, track), "either"),
        ("OnlineTracker/update-same-time", lambda: _online_same(rig, track), "either"),
        ("OnlineTracker/update-cov-with-pixels",
         lambda: estim.OnlineTracker(rig, "ekf", sigma_px=0.5).update(0.0, f["uv"][0], cov=np.eye(3)), "refuse"),
        ("OnlineTracker/update-points-bad-cov",
         lambda: estim.OnlineTracker(estim.PointModel(), "kf").update(0.0, f["pts"][0], cov=-np.eye(3)), "refuse"),
        ("OnlineTracker/update-after-reset", lambda: _online_reset(rig, track), "either"),
        ("Rig/empty", lambda: estim.Rig([]), "refuse"),
        ("Rig/not-cameras", lambda: estim.Rig(["a", "b"]), "refuse"),
        ("Rig/duplicate-names", lambda: estim.Rig([cams[0], cams[0]]), "refuse"),
        ("StereoRig/one-camera", lambda: estim.StereoRig(cams[0], None), "refuse"),
        ("StereoRig/same-centre", lambda: estim.triangulate(
            estim.StereoRig(cams[0], estim.Camera(K, cams[0].T_world_cam, (1280, 720), name="c")),
            np.stack([f["uv"][3, 0]] * 2)), "refuse"),
        ("Camera/size-zero", lambda: estim.Camera(K, np.eye(4), (0, 720)), "refuse"),
        ("Camera/size-float", lambda: estim.Camera(K, np.eye(4), (1280.5, 720)), "refuse"),
        ("Camera/size-huge", lambda: estim.Camera(K, np.eye(4), (10**9, 10**9)), "either"),
        ("Camera/K-singular", lambda: estim.Camera(np.zeros((3, 3)), np.eye(4), (1280, 720)), "refuse"),
        ("Camera/K-negative-focal", lambda: estim.Camera(np.diag([-800.0, 800.0, 1.0]), np.eye(4), (1280, 720)),
         "refuse"),
        ("Camera/T-not-rigid", lambda: estim.Camera(K, np.diag([2.0, 1.0, 1.0, 1.0]), (1280, 720)), "refuse"),
        ("Camera/T-reflection", lambda: estim.Camera(K, np.diag([-1.0, 1.0, 1.0, 1.0]), (1280, 720)), "refuse"),
        ("Camera/T-bottom-row", lambda: estim.Camera(K, np.r_[np.eye(4)[:3], [[0, 0, 1.0, 1.0]]], (1280, 720)),
         "refuse"),
        ("Camera/dist-4", lambda: estim.Camera(K, np.eye(4), (1280, 720), dist=[0.1, 0.0, 0.0, 0.0]), "either"),
        ("Camera/dist-3", lambda: estim.Camera(K, np.eye(4), (1280, 720), dist=[0.1, 0.0, 0.0]), "refuse"),
        ("Camera/name-None", lambda: estim.Camera(K, np.eye(4), (1280, 720), name=None), "refuse"),
        ("Camera.look_at/target=position", lambda: estim.Camera.look_at(K, (0, 0, 1), (0, 0, 1), (1280, 720)),
         "refuse"),
        ("Camera.look_at/up-parallel", lambda: estim.Camera.look_at(K, (0, 0, 5), (0, 0, 1), (1280, 720)), "refuse"),
        ("Camera.from_opencv/rvec-short", lambda: estim.Camera.from_opencv(K, [0.1, 0.2], [0, 0, 0], (1280, 720)),
         "refuse"),
        ("Camera.back_project/depth-shape", lambda: cams[0].back_project(f["uv"][:3, 0], [1.0, 2.0]), "refuse"),
        ("camera_from_dict/missing-K", lambda: camera_from_dict(without("K")), "refuse"),
        ("camera_from_dict/size-text", lambda: camera_from_dict(edited(size_px=["1280", "720"])), "refuse"),
        ("camera_from_dict/size-bool", lambda: camera_from_dict(edited(size_px=[True, 720])), "refuse"),
        ("camera_from_dict/K-nested-wrong", lambda: camera_from_dict(edited(K=[[1, 2], [3, 4]])), "refuse"),
        ("camera_from_dict/name-number", lambda: camera_from_dict(edited(name=7)), "refuse"),
        ("camera_from_dict/not-a-dict", lambda: camera_from_dict([1, 2]), "refuse"),
        ("camera_from_dict/round-trip", lambda: _round(camera_from_dict(camera_to_dict(cams[1])), cams[1]), "either"),
        ("PixelDetections.pixel_track/other-rig", lambda: det.pixel_track(other), "refuse"),
        ("PixelDetections.pixel_track/tol-negative", lambda: det.pixel_track(rig, -1.0), "refuse"),
        ("PixelDetections/duplicate-camera",
         lambda: PixelDetections((CameraDetections("a", [0.0], [[1.0, 2.0]]), CameraDetections("a", [0.1], [[1.0, 2.0]]))),
         "refuse"),
        ("CameraDetections/name-empty", lambda: CameraDetections("", [0.0], [[1.0, 2.0]]), "refuse"),
        ("CameraDetections/sigma-zero", lambda: CameraDetections("a", [0.0], [[1.0, 2.0]], [0.0]), "refuse"),
        ("CameraDetections/decreasing", lambda: CameraDetections("a", [0.1, 0.0], [[1.0, 2.0], [1.0, 2.0]]), "refuse"),
        ("PointDetections/not-tracks", lambda: PointDetections({"a": f["pts"]}), "refuse"),
        ("PointDetections/key-number", lambda: PointDetections({3: points}), "refuse"),
        ("save_detections/not-detections", lambda: _save_det(track), "refuse"),
        ("save_rig/not-a-rig", lambda: _save_rig("rig"), "refuse"),
        ("save_rig/format-bogus", lambda: _save_rig(rig, "bogus"), "refuse"),
        ("save_rig/kalibr-skew", lambda: _save_rig(estim.Rig([estim.Camera(np.array([[800.0, 5.0, 640.0],
                                                                                      [0, 800.0, 360.0],
                                                                                      [0, 0, 1.0]]), np.eye(4),
                                                                            (1280, 720), name="s")]), "kalibr"),
         "refuse"),
        ("save_dataset/not-a-dataset", lambda: _save_ds({}), "refuse"),
        ("evaluation.predict/None", lambda: ev.predict(None, plane), "either"),
        ("evaluation.predict/plane-text", lambda: ev.predict(est(), "x=1"), "refuse"),
        ("evaluation.crossing_error_m/None", lambda: ev.crossing_error_m(None, None), "nan-ok"),
        ("evaluation.crossing_error_m/text", lambda: ev.crossing_error_m("a", "b"), "refuse"),
        ("evaluation.evaluate_throw/contender-bogus", lambda: ev.evaluate_throw(throw, setup, ["bogus"]), "refuse"),
        ("evaluation.evaluate_throw/contenders-empty", lambda: ev.evaluate_throw(throw, setup, []), "either"),
        ("evaluation.evaluate_throw/ekf", lambda: ev.evaluate_throw(throw, setup, ["ekf"]), "nan-ok"),
        ("evaluation.compare_estimators/no-throws", lambda: ev.compare_estimators([], setup, ["ekf"]), "refuse"),
        ("evaluation.compare_estimators/throw-not-truethrow", lambda: ev.compare_estimators([track], setup, ["ekf"]),
         "refuse"),
        ("evaluation.Setup/sensor-text", lambda: ev.evaluate_throw(throw, ev.Setup("rig", plane, 0.5, 9.82), ["ekf"]),
         "refuse"),
        ("evaluation.Setup/plane-none", lambda: ev.evaluate_throw(throw, ev.Setup(rig, None, 0.5, 9.82), ["ekf"]),
         "refuse"),
        ("evaluation.TrueThrow/state-short", lambda: ev.evaluate_throw(ev.TrueThrow(track, np.zeros(5)), setup, ["ekf"]),
         "refuse"),
        ("evaluation.run_causally/tracker-text", lambda: ev.run_causally("ekf", f["t"], f["uv"], plane), "refuse"),
        ("evaluation.default_contenders/drag-negative", lambda: ev.default_contenders(-0.1), "refuse"),
        ("evaluation.write_json/not-comparison", lambda: ev.write_json({}, Path("x.json")), "refuse"),
        ("recording.check_recording_path/npz", lambda: _rec().check_recording_path("x.npz"), "refuse"),
        ("recording.check_recording_path/none", lambda: _rec().check_recording_path(None), "refuse"),
        ("recording.estimate_color/None", lambda: _rec().estimate_color(None), "refuse"),
        ("recording.estimate_color/negative", lambda: _rec().estimate_color(-1), "either"),
        ("recording.write_throw_recording/track-text",
         lambda: _rec().write_throw_recording("t.rrd", f["stereo"], "track"), "refuse"),
        ("recording.write_throw_recording/rig-text",
         lambda: _rec().write_throw_recording("t.rrd", "rig", track), "refuse"),
        ("recording.write_dataset_recording/not-a-dataset", lambda: _rec().write_dataset_recording({}, "d.rrd"),
         "refuse"),
        ("jacnet.JacobianNetwork.fit/method-bogus",
         lambda: _jn().JacobianNetwork.fit(jacnet_fixture(samples=True), "bogus"), "refuse"),
        ("jacnet.JacobianNetwork.fit/not-samples", lambda: _jn().JacobianNetwork.fit({}), "refuse"),
        ("jacnet.position/plant-text", lambda: _jn().position(jacnet_fixture()[0], np.zeros(3), "plant"), "refuse"),
        ("jacnet.position/plant-nan", lambda: _jn().position(jacnet_fixture()[0],
                                                             jacnet_fixture()[1].visual(np.zeros(3)),
                                                             lambda q: np.full(3, np.nan)), "either"),
        ("jacnet.LearningNetwork/not-a-network", lambda: _jn().LearningNetwork("net"), "refuse"),
        ("jacnet.GridSamples/mismatched", lambda: _jn().GridSamples(np.zeros((4, 3)), np.zeros((5, 3)),
                                                                   np.zeros((4, 3, 3)), np.zeros((4, 3, 3))), "refuse"),
        ("flights.learn_priors/not-prepared", lambda: _fl().learn_priors("data"), "refuse"),
        ("flights.predict_crossing/priors-text", lambda: _fl().predict_crossing(flights_track(), "priors"), "refuse"),
        ("flights.predict_crossing/backend-bogus",
         lambda: _fl().predict_crossing(flights_track(), flights_priors(), backend="bogus"), "refuse"),
        ("flights.predict_crossing/one-frame",
         lambda: _fl().predict_crossing(flights_track(n=1), flights_priors(), backend="lm"), "refuse"),
        ("flights.predict_crossing/epoch-stamps",
         lambda: _fl().predict_crossing(_epoch(flights_track()), flights_priors(), backend="lm"), "either"),
        ("flights.prepare/not-data", lambda: _fl().prepare("data"), "refuse"),
        ("flights.find_table/empty", lambda: _fl().find_table([]), "refuse"),
        ("flights.save_priors/not-saved", lambda: _fl().save_priors(flights_priors(), "p.json"), "refuse"),
        ("flights.with_folds/folds-zero", lambda: _fl().with_folds(_tt(), 0), "refuse"),
        ("flights.run_benchmark/not-prepared", lambda: _fl().run_benchmark("prep"), "refuse"),
        ("io.load_detections/rig-text", lambda: _io().load_detections(fixture_files() / "pixels.csv", rig="rig"),
         "refuse"),
        ("io.load_detections/rig-other-names", lambda: _io().load_detections(fixture_files() / "pixels.csv",
                                                                              rig=other), "refuse"),
        ("io.load_rig/empty-list", lambda: _io().load_rig([]), "refuse"),
        ("io.load_rig/mixed-formats", lambda: _io().load_rig([fixture_files() / "cam.yml", fixture_files() / "ros.yaml"]),
         "refuse"),
        ("io.load_rig/toml-twice", lambda: _io().load_rig([fixture_files() / "rig.toml"] * 2), "refuse"),
        ("io.load_rig/size-px-text", lambda: _io().load_rig(fixture_files() / "rig.toml", size_px=("640", "480")),
         "refuse"),
    ]


def _io() -> Any:
    import estim.io
    return estim.io


def _tt() -> Any:
    from estim.io.flights import load_table_tennis
    return load_table_tennis()


def _epoch(track: Any) -> Any:
    import estim
    return estim.PointTrack(np.asarray(track.t_s) + 1.7e9, track.p_world)


def _round(got: Any, want: Any) -> Any:
    why = _same(got, want, 1e-12)
    if why:
        raise Bad("wrong-answer", f"camera_to_dict -> camera_from_dict changed the camera: {why}")
    return got.project(fixtures()["p"][:3])


def _save_det(obj: Any) -> Any:
    from estim.io import save_detections
    return save_detections(obj, "x.csv")


def _save_rig(obj: Any, fmt: str | None = None) -> Any:
    from estim.io import save_rig
    return save_rig(obj, "x.yaml" if fmt == "kalibr" else "x.toml", fmt)


def _save_ds(obj: Any) -> Any:
    from estim.io import save_dataset
    return save_dataset(obj, "x.npz")


def _online_backwards(rig: Any, track: Any) -> Any:
    import estim
    tk = estim.OnlineTracker(rig, "ekf", sigma_px=0.5)
    for t, z in zip(track.t_s[:10], track.uv_px[:10]):
        tk.update(t, z)
    return tk.update(track.t_s[5], track.uv_px[5])


def _online_same(rig: Any, track: Any) -> Any:
    import estim
    tk = estim.OnlineTracker(rig, "isam2", sigma_px=0.5)
    for t, z in zip(track.t_s[:10], track.uv_px[:10]):
        tk.update(t, z)
    return tk.update(track.t_s[9], track.uv_px[9])


def _online_reset(rig: Any, track: Any) -> Any:
    import estim
    tk = estim.OnlineTracker(rig, "isam2", sigma_px=0.5)
    for t, z in zip(track.t_s, track.uv_px):
        tk.update(t, z)
    tk.reset()
    est = None
    for t, z in zip(track.t_s, track.uv_px):
        est = tk.update(t, z) or est
    near_truth(0.02)(est)
    return est


@section
def object_attacks() -> None:
    for name, call, expect in _object_cases():
        # "nan-ok": NaN is the documented "none" of the result (no prediction before the first frames)
        add(f"objects/{name}", lambda ctx, call=call, expect=expect: judge(call, "either" if expect == "nan-ok"
                                                                          else expect, allow_nan=expect == "nan-ok"))

# SECTIONS-END

if __name__ == "__main__":
    raise SystemExit(main())
