"""The flags every command shares mean the same everywhere: a walk over every subcommand of `estim`.

- ``--quiet``: every long command takes it (no progress bars or progress lines; the results
  are still printed);
- ``--json`` / ``--rrd``: every command that writes one takes ``--force`` (nothing is
  overwritten without it);
- ``--seed``: an integer >= 0 on every command that draws random numbers;
- ``--workers``: with ``--scheduler``, an integer >= 1.

The behaviour behind the flags (a bad --seed or --workers refused in one line, before any work;
--quiet silencing the progress) is checked on the commands that run in seconds.
"""

from __future__ import annotations

import argparse

import pytest

from estim_cli import main
from estim_cli.app import build_parser

LONG = {  # commands whose work takes seconds to minutes (a progress bar or progress lines)
    "dataset make", "bench sim", "bench estimators", "bench jacnet", "bench geometry", "bench bounce",
    "compare", "catch", "design rig", "jacnet tower", "jacnet learn", "sweep", "flights table-tennis",
    "flights evaluate", "flights learn", "flights predict", "demo", "track",
}
RANDOM = {  # commands that draw random numbers (seeded)
    "dataset make", "compare", "catch", "design rig", "jacnet tower", "jacnet learn", "sweep",
    "flights table-tennis", "flights evaluate",
}


def _leaves(parser: argparse.ArgumentParser, prefix: str = "") -> dict[str, argparse.ArgumentParser]:
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        return {prefix.strip(): parser}
    out = {}
    for name, sub in subs[0].choices.items():
        out.update(_leaves(sub, f"{prefix} {name}"))
    return out


LEAVES = _leaves(build_parser())


def _option(parser: argparse.ArgumentParser, flag: str) -> argparse.Action | None:
    return next((a for a in parser._actions if flag in a.option_strings), None)


def test_the_walk_sees_every_command():
    assert LONG <= set(LEAVES) and RANDOM <= set(LEAVES), sorted(set(LEAVES))
    assert len(LEAVES) >= 20


@pytest.mark.parametrize("name", sorted(LEAVES))
def test_shared_flags_mean_the_same_everywhere(name):
    parser = LEAVES[name]
    quiet = _option(parser, "--quiet")
    if name in LONG:
        assert quiet is not None, f"estim {name} is a long command without --quiet"
    if quiet is not None:
        assert isinstance(quiet, argparse._StoreTrueAction) and quiet.default is False
    writes = [f for f in ("--json", "--rrd", "--out", "--csv", "--png") if _option(parser, f) is not None]
    if writes:
        force = _option(parser, "--force")
        assert force is not None and isinstance(force, argparse._StoreTrueAction), \
            f"estim {name} writes {writes} but has no --force"
    seed = _option(parser, "--seed")
    if name in RANDOM:
        assert seed is not None, f"estim {name} draws random numbers without --seed"
    if seed is not None:
        assert seed.type is int and isinstance(seed.default, int) and seed.default >= 0
    workers = _option(parser, "--workers")
    if workers is not None:
        assert workers.type is int and _option(parser, "--scheduler") is not None


FAST = [  # (argv, what the command needs to run in seconds)
    ["compare", "lund2002", "--throws", "1", "--analytic"],
    ["catch", "--scenario", "lund2002", "--throws", "1", "--analytic", "--estimator", "kf"],
    ["sweep", "lund2002", "--vary", "sigma_px=0.5", "--throws", "1", "--estimator", "kf"],
]


@pytest.mark.parametrize("argv", FAST, ids=[a[0] for a in FAST])
@pytest.mark.parametrize("bad", [["--seed", "-1"], ["--seed", "x"], ["--workers", "0"], ["--workers", "1.5"]])
def test_a_bad_seed_or_worker_count_is_one_line_and_writes_nothing(tmp_path, capsys, argv, bad):
    out = tmp_path / "r.json"
    try:
        status = main([*argv, *bad, "--json", str(out)])
    except SystemExit as exc:           # argparse's own errors (a value of the wrong type)
        status = exc.code
    lines = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(lines) == 1 and lines[0].startswith("estim: error: "), lines
    assert bad[0] in lines[0] and not out.exists()


@pytest.mark.parametrize("argv", FAST, ids=[a[0] for a in FAST])
def test_quiet_prints_no_progress_and_the_same_json(tmp_path, capsys, argv):
    loud, quiet = tmp_path / "loud.json", tmp_path / "quiet.json"
    assert main([*argv, "--json", str(loud)]) == 0
    capsys.readouterr()
    assert main([*argv, "--json", str(quiet), "--quiet"]) == 0
    captured = capsys.readouterr()
    assert "%|" not in captured.err and "it/s" not in captured.err, captured.err     # no tqdm bar
    assert _results(loud) == _results(quiet)


def _results(path) -> object:
    """The JSON without the measured costs (wall times differ between any two runs)."""
    import json

    def strip(value: object) -> object:
        if isinstance(value, dict):
            return {k: strip(v) for k, v in value.items() if not any(w in k for w in ("_ms", "cost", "_s_per", "wall"))}
        if isinstance(value, list):
            return [strip(v) for v in value]
        return value

    return strip(json.loads(path.read_text()))
