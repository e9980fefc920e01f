"""Exception types raised by estim and sim.

Every error a user can cause by bad input is one of these, with a message that
names the offending argument, field or row. They all derive from `EstimError`,
so ``except estim.EstimError`` catches anything the library raises on purpose.
"""

from __future__ import annotations


class EstimError(Exception):
    """Base class of every error raised on purpose by estim and sim."""


class InvalidInputError(EstimError, ValueError):
    """An argument has the wrong shape, type, or holds NaN/inf where it must not."""


class GeometryError(EstimError):
    """The geometry makes the request impossible: a point behind a camera,
    parallel viewing rays, a ray that never meets a plane, ..."""


class ConvergenceError(EstimError):
    """An iterative solve (undistortion, Gauss-Newton) did not converge."""


class ScenarioError(EstimError, ValueError):
    """A scenario TOML file is missing a field or holds a bad value.

    The message names the file and the dotted field path, e.g. ``ball.mass_kg``.
    """


class InsufficientDataError(EstimError):
    """Too few usable measurements to estimate anything yet (e.g. fewer frames than an
    initialiser needs, or every detection missing). Loops over throws catch this one
    and nothing broader: any other `EstimError` is a bug in the caller's arguments."""


class DatasetError(EstimError):
    """A dataset file is truncated, mis-shaped, of a wrong schema version, or
    would overwrite an existing file."""


class OutputExistsError(DatasetError):
    """An output file already exists and replacing it was not asked for
    (``overwrite=True``; on the command line ``--force``). `path` is the file."""

    def __init__(self, path: object, what: str = "output") -> None:
        self.path = path
        self.what = what
        super().__init__(f"{what} {path} already exists; pass overwrite=True to replace it")
