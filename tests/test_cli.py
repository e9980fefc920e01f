"""The command line's user errors: exit status 2, one line ``estim: error: ...`` in CLI words, no
traceback, nothing written. In-process through `estim_cli.main` (fast); the signals and
the installed ``estim`` script are in tests/test_cli_signals.py."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from estim_cli import main

LUND = Path(__file__).resolve().parents[1] / "datasets" / "lund2002_seed0.npz"


@pytest.fixture
def work(tmp_path, monkeypatch):
    """A scratch folder as the current directory, with a file, a folder and a Latin-1 scenario in it."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("x")
    (tmp_path / "adir").mkdir()
    (tmp_path / "notes.txt").write_text("not a dataset")
    (tmp_path / "latin1.toml").write_bytes('name = "caf\u00e9"\n'.encode("latin-1"))
    (tmp_path / "old.npz").write_bytes(b"precious")
    return tmp_path


def _listing(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


CASES = [
    (["dataset", "make", "tennis", "--throws", "-1", "--out", "x.npz"], "--throws must be >= 1, got -1"),
    (["dataset", "make", "tennis", "--throws", "1000001", "--out", "x.npz"], "--throws must be <= 100000"),
    (["dataset", "make", "tennis", "--seed", "-1", "--out", "x.npz"], "--seed must be >= 0, got -1"),
    (["dataset", "make", "tennis", "--out", "adir", "--force"], "--out adir must end in .npz"),
    (["dataset", "make", "tennis", "--out", "adir.npz", "--force"], None),  # made below: a folder named .npz
    (["dataset", "make", "tennis", "--out", "afile/x.npz"], "afile (folder of the --out afile/x.npz) is not a folder"),
    (["dataset", "make", "tennis", "--out", "nodir/x.npz"], "folder nodir of the --out nodir/x.npz does not exist"),
    (["dataset", "make", "tennis", "--out", "x.txt"], "--out x.txt must end in .npz, got '.txt'"),
    (["dataset", "make", "tennis", "--out", "old.npz"], "old.npz already exists; add --force to overwrite it"),
    (["dataset", "make", "latin1.toml", "--out", "x.npz"], "latin1.toml: not UTF-8 text"),
    (["dataset", "make", str(LUND), "--out", "x.npz"], "is not a .toml file (a dataset?"),
    (["dataset", "make", "nope", "--out", "x.npz"], "unknown scenario 'nope'"),
    (["dataset", "info", "notes.txt"], "notes.txt: not a readable dataset file"),
    (["dataset", "info", "adir"], "adir is not a dataset file"),
    (["dataset", "info", "missing.npz"], "missing.npz: no such dataset file"),
    (["view", str(LUND), "--rrd", "x.txt"], "--rrd x.txt must end in .rrd"),
    (["view", str(LUND)], "give --rrd OUT.rrd"),
    (["view", "notes.txt", "--rrd", "x.rrd"], "notes.txt: not a readable dataset file"),
    (["compare", "lund2002", "--sigma-px", "-1"], "--sigma-px must be > 0, got -1"),
    (["compare", "lund2002", "--sigma-px", "nan"], "--sigma-px must be finite, got nan"),
    (["compare", "lund2002", "--json", "nodir/x.json"], "folder nodir of the --json nodir/x.json does not exist"),
    (["compare", "lund2002", "--throws", "0"], "--throws must be >= 1, got 0"),
    (["compare", "lund2002", "--outlier-probability", "1.5"], "--outlier-probability must be <= 1, got 1.5"),
    (["compare", "lund2002", "--outlier-probability", "nan"], "--outlier-probability must be finite, got nan"),
    (["compare", "lund2002", "--robust", "huber"], "--robust is for the table-tennis comparison"),
    (["compare", "table_tennis_1cam_25hz", "--robust", "cauchy", "--throws", "1"],
     "--robust: ukf_drag_spin_bounce, ekf_drag_spin_bounce, isam2_drag_spin_bounce, fixed_lag_drag_spin_bounce gate"),
    (["catch", "--estimator", ""], "--estimator must be one or more comma-separated names, got ''"),
    (["catch", "--estimator", "isam2,"], "--estimator must be one or more comma-separated names"),
    (["catch", "--json", "nodir/x.json"], "folder nodir of the --json nodir/x.json does not exist"),
    (["catch", "--json", "x.txt"], "--json x.txt must end in .json"),
    (["catch", "--scenario", "latin1.toml"], "latin1.toml: not UTF-8 text"),
    (["bench", "sim", "--json", "nodir/x.json"], "folder nodir of the --json nodir/x.json does not exist"),
    (["jacnet", "--samples-out", "s.txt"], "--samples-out s.txt must end in .npz"),
    (["jacnet", "--rrd", "afile/j.rrd"], "is not a folder"),
    (["demo", "--out-dir", "afile"], "--out-dir afile is a file, not a folder"),
]


@pytest.mark.parametrize(("argv", "message"), CASES, ids=[" ".join(a)[:60] for a, _ in CASES])
def test_user_errors_are_one_line_exit_2_and_write_nothing(work, capsys, argv, message):
    if message is None:
        (work / "adir.npz").mkdir()
        message = "--out adir.npz is a folder"
    before = _listing(work)
    assert main(argv) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("estim: error: "), err
    assert message in lines[0]
    assert "overwrite=True" not in err and "Traceback" not in err
    assert _listing(work) == before  # nothing written, nothing deleted, no temporary file
    assert (work / "old.npz").read_bytes() == b"precious"


@pytest.mark.parametrize("argv", [["dataset", "make", "tennis", "--throws", "x", "--out", "x.npz"],
                                  ["dataset", "make", "tennis"], ["compare"], ["nope"]])
def test_argparse_errors_are_one_line_too(work, capsys, argv):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("estim: error: "), lines


def test_demo_replaces_what_it_wrote_and_nothing_else(work, capsys):
    assert main(["demo", "--out-dir", "d", "--quiet"]) == 0
    assert main(["demo", "--out-dir", "d", "--quiet"]) == 0          # its own files: replaced
    (work / "d" / "catch.json").write_bytes(b"the user's notes")
    capsys.readouterr()
    assert main(["demo", "--out-dir", "d", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "d/catch.json is not what the last `estim demo` wrote there; pass --force" in err
    assert (work / "d" / "catch.json").read_bytes() == b"the user's notes"
    (work / "e").mkdir()
    (work / "e" / "catch.rrd").write_bytes(b"precious")               # a folder the demo never wrote
    assert main(["demo", "--out-dir", "e", "--quiet"]) == 2
    assert (work / "e" / "catch.rrd").read_bytes() == b"precious" and not (work / "e" / "catch.json").exists()
    assert main(["demo", "--out-dir", "d", "--quiet", "--force"]) == 0
    assert json.loads((work / "d" / "catch.json").read_text())["scenario"] == "lund2002"


def test_demo_refuses_an_empty_folder_name(work, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["demo", "--out-dir", ""])
    assert exc.value.code == 2 and "an empty folder name" in capsys.readouterr().err
    assert not (work / "catch.json").exists()


def test_dataset_make_info_view_and_force(work, capsys):
    assert main(["dataset", "make", "tennis", "--analytic", "--throws", "2", "--out", "t.npz", "--quiet"]) == 0
    first = (work / "t.npz").read_bytes()
    assert main(["dataset", "make", "tennis", "--analytic", "--seed", "1", "--out", "t.npz", "--quiet"]) == 2
    assert (work / "t.npz").read_bytes() == first
    assert main(["dataset", "make", "tennis", "--analytic", "--seed", "1", "--out", "t.npz", "--quiet",
                 "--force"]) == 0
    assert (work / "t.npz").read_bytes() != first
    capsys.readouterr()
    assert main(["dataset", "info", "t.npz"]) == 0
    out = capsys.readouterr().out
    assert "Dataset('tennis', seed=1, 1 throw(s) of" in out and "versions: estim" in out
    assert not [p for p in work.iterdir() if ".tmp" in p.name]


def test_dataset_info_with_null_versions_and_a_string_scenario_name(work, capsys):
    """Metadata of odd but valid types prints; of a wrong type is one line (not a traceback)."""
    import io
    import zipfile

    import numpy as np

    def rewrite(edit):
        with np.load(LUND) as npz:
            members = {k: npz[k] for k in npz.files}
        meta = json.loads(members.pop("metadata").tobytes())
        edit(meta)
        members["metadata"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
        with zipfile.ZipFile(work / "edited.npz", "w") as zf:
            for k, v in members.items():
                buf = io.BytesIO()
                np.lib.format.write_array(buf, v)
                zf.writestr(k + ".npy", buf.getvalue())

    rewrite(lambda m: m.update(versions=None))
    assert main(["dataset", "info", "edited.npz"]) == 0
    assert "versions: unknown" in capsys.readouterr().out
    rewrite(lambda m: m.update(scenario="lund2002"))
    assert main(["dataset", "info", "edited.npz"]) == 2
    assert "metadata 'scenario' must be an object" in capsys.readouterr().err
    rewrite(lambda m: m["cameras"][0].update(name=2))
    assert main(["view", "edited.npz", "--rrd", "v.rrd"]) == 2
    assert "camera name must be a non-empty string" in capsys.readouterr().err
    assert not (work / "v.rrd").exists()


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_folder_is_refused_before_the_run(work, capsys):
    ro = work / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        assert main(["dataset", "make", "tennis", "--out", "ro/x.npz"]) == 2
        assert "cannot write the --out ro/x.npz in ro" in capsys.readouterr().err
        assert main(["compare", "lund2002", "--json", "ro/x.json"]) == 2
    finally:
        ro.chmod(0o755)


def _sys_is_unwritable() -> bool:
    try:
        open("/sys/.estim-probe", "w").close()
    except OSError:
        return True
    os.unlink("/sys/.estim-probe")
    return False


@pytest.mark.skipif(not os.path.isdir("/sys") or not _sys_is_unwritable(), reason="needs an unwritable /sys")
def test_unwritable_folder_is_refused_before_the_run_also_as_root(work, capsys):
    """sysfs refuses new files even to root: the same check as a read-only folder, on any Linux."""
    for argv, flag in ((["dataset", "make", "tennis", "--out", "/sys/x.npz"], "--out"),
                       (["compare", "lund2002", "--json", "/sys/x.json"], "--json"),
                       (["view", str(LUND), "--rrd", "/sys/x.rrd"], "--rrd")):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith(f"estim: error: cannot write the {flag} /sys/x.") and "in /sys" in err, err
