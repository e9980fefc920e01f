"""Fuzz: the command line. Generated command lines end in status 0, or 2 with exactly one line
``estim: error: ...`` and no traceback; a failed command writes nothing and deletes nothing.
Mostly in-process (`estim_cli.main`, fast); a few through a real subprocess."""

from __future__ import annotations

import contextlib
import io
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from estim_cli import main
from tests.fuzz._common import fuzz_settings

ROOT = Path(__file__).resolve().parents[2]
LUND = str(ROOT / "datasets" / "lund2002_seed0.npz")

ints = st.one_of(st.integers(-3, 3), st.sampled_from(["x", "", "1.5", "-1", "10**7", "100001", "1e3", "0x10"]))
floats = st.one_of(st.sampled_from(["-1", "0", "nan", "inf", "1e-200", "abc", "", "0.5", "True"]))
paths = st.sampled_from(["out.npz", "out.txt", "out", "adir", "adir.npz", "afile/x.npz", "nodir/x.npz", "old.npz",
                         "", ".", "out.json", "out.rrd", "old.json", "x.JSON", "\u00e9t\u00e9.npz"])
scenarios = st.sampled_from(["tennis", "lund2002", "nope", "", "latin1.toml", "notes.txt", LUND, "adir",
                             "missing.toml", "bad.toml"])
datafiles = st.sampled_from([LUND, "notes.txt", "adir", "missing.npz", "old.npz", "trunc.npz", ""])


def _opt(flag: str, values: st.SearchStrategy) -> st.SearchStrategy:
    return st.one_of(st.just([]), values.map(lambda v: [flag, str(v)]))


@st.composite
def command_lines(draw) -> list[str]:
    cmd = draw(st.sampled_from(["make", "make", "info", "view", "compare", "catch", "bench", "jacnet", "bogus"]))
    force = ["--force"] if draw(st.booleans()) else []
    if cmd == "make":
        argv = ["dataset", "make", draw(scenarios), "--analytic", "--quiet", *draw(_opt("--out", paths)),
                *draw(_opt("--throws", st.one_of(st.sampled_from([1, 2]), ints))), *draw(_opt("--seed", ints))]
        if draw(st.booleans()):
            argv.append("--images")
    elif cmd == "info":
        argv = ["dataset", "info", draw(datafiles)]
    elif cmd == "view":
        argv = ["view", draw(datafiles), *draw(_opt("--rrd", paths))]
    elif cmd in ("compare", "catch", "jacnet", "bench"):
        # Always with one bad argument: these runs take seconds to minutes when valid; the point
        # here is that every argument is checked before the run starts.
        bad = draw(st.sampled_from([["--json", "nodir/x.json"], ["--json", "x.txt"], ["--json", "old.json"],
                                    ["--json", "adir"], ["--rrd", "x.npz"], ["--rrd", "afile/x.rrd"]]
                                   + ([["--throws", "0"], ["--seed", "-1"], ["--throws", "-1"]]
                                      if cmd in ("compare", "catch") else [])
                                   + ([["--sigma-px", v] for v in ("-1", "nan", "0")] if cmd == "compare" else [])
                                   + ([["--estimator", v] for v in ("", ",", "isam2,,ukf")] if cmd == "catch" else [])))
        if cmd == "bench" and bad[0] == "--rrd":
            bad = ["--json", "nodir/x.json"]
        head = {"compare": ["compare", draw(scenarios)], "catch": ["catch", "--quiet"],
                "jacnet": ["jacnet", "--quick", "--quiet"], "bench": ["bench", "sim", "--quick"]}[cmd]
        if cmd == "catch":
            head += ["--scenario", draw(scenarios)]
        argv = head + bad
        force = []  # "old.json" must stay a refusal
    else:
        argv = [draw(st.sampled_from(["bogus", "dataset", "--throws", ""]))]
    return argv + force


def _scratch(folder: Path) -> None:
    (folder / "afile").write_text("x")
    (folder / "adir").mkdir()
    (folder / "adir.npz").mkdir()
    (folder / "notes.txt").write_text("not a dataset")
    (folder / "latin1.toml").write_bytes('name = "caf\u00e9"\n'.encode("latin-1"))
    (folder / "bad.toml").write_text("schema = [")
    (folder / "old.npz").write_bytes(b"precious")
    (folder / "old.json").write_text("{}")
    (folder / "trunc.npz").write_bytes(Path(LUND).read_bytes()[:5000])


def _state(folder: Path) -> dict[str, bytes | None]:
    return {str(p.relative_to(folder)): (p.read_bytes() if p.is_file() else None) for p in folder.rglob("*")}


def _check(rc: int, err: str, argv: list[str], before: dict, after: dict) -> None:
    assert "Traceback" not in err, f"estim {' '.join(argv)}: traceback\n{err}"
    assert rc in (0, 2), f"estim {' '.join(argv)}: status {rc}\n{err}"
    assert not [k for k in after if ".tmp" in k], f"estim {' '.join(argv)} left temporaries: {sorted(after)}"
    for name, content in before.items():  # nothing the user had is lost or changed, but with --force
        if "--force" not in argv:
            assert after.get(name, b"<gone>") == content, f"estim {' '.join(argv)} changed {name}"
    if rc == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("estim: error: "), f"estim {' '.join(argv)}:\n{err}"
        assert "overwrite=True" not in err, err
        assert after == before, f"estim {' '.join(argv)} failed but changed files"


@fuzz_settings(120)
@given(argv=command_lines())
def test_cli_in_process(count_case, tmp_path_factory, argv):
    count_case()
    folder = tmp_path_factory.mktemp("cli")
    _scratch(folder)
    before = _state(folder)
    err = io.StringIO()
    cwd = os.getcwd()
    os.chdir(folder)
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            try:
                rc = main(argv)
            except SystemExit as exc:  # argparse
                rc = exc.code
    finally:
        os.chdir(cwd)
    _check(rc, err.getvalue(), argv, before, _state(folder))


@fuzz_settings(5)
@given(argv=command_lines())
def test_cli_subprocess(count_case, tmp_path_factory, argv):
    count_case()
    folder = tmp_path_factory.mktemp("clip")
    _scratch(folder)
    before = _state(folder)
    env = dict(os.environ, PYTHONPATH=str(ROOT), MPLBACKEND="Agg")
    proc = subprocess.run([sys.executable, "-m", "estim_cli", *argv], cwd=folder, env=env, capture_output=True,
                          text=True, timeout=300)
    _check(proc.returncode, proc.stderr, argv, before, _state(folder))


@pytest.mark.parametrize("argv", [["dataset", "make", "tennis", "--analytic", "--quiet", "--out", "new.npz",
                                   "--throws", "2"]])
def test_cli_success_then_refusal(count_case, tmp_path, argv, monkeypatch):
    count_case()
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 0
    first = (tmp_path / "new.npz").read_bytes()
    assert main(argv) == 2 and (tmp_path / "new.npz").read_bytes() == first
    assert main(argv + ["--force", "--seed", "3"]) == 0 and (tmp_path / "new.npz").read_bytes() != first
    assert sorted(p.name for p in tmp_path.iterdir()) == ["new.npz"]
