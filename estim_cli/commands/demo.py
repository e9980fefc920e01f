"""``estim demo``: the main job, `estim catch` of the lund2002 scenario with its recording, into a folder.

The folder belongs to the demo only as far as the demo wrote it: a manifest (`MANIFEST`) keeps the
SHA-256 of each file the last run wrote, and a rerun replaces only files that still match it. A
``catch.json`` or ``catch.rrd`` the user put there or changed is refused unless ``--force``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
from pathlib import Path

from estim.errors import EstimError, OutputExistsError
from estim.io.atomic import write_json_atomic
from estim_cli.args import Subcommands
from estim_cli.outputs import Outputs

MANIFEST = ".estim-demo.json"
OUTPUTS = ("catch.json", "catch.rrd")


def add_parser(sub: Subcommands) -> None:
    """Add ``estim demo``."""
    demo = sub.add_parser("demo", help="the main job: `estim catch` of lund2002 with its recording in out/")
    demo.add_argument("--out-dir", type=_folder, default=Path("out"),
                      help="where to write catch.json and catch.rrd (default ./out); a rerun replaces "
                           "what the demo wrote there, nothing else")
    demo.add_argument("--force", action="store_true", help="replace catch.json / catch.rrd even if the demo did not write them")
    demo.add_argument("--spawn", action="store_true", help="open the Rerun viewer")
    demo.add_argument("--quiet", action="store_true", help="no progress bar")
    demo.set_defaults(run=run)


def _folder(text: str) -> Path:
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty folder name (use . for the current folder)")
    return Path(text)


def catch_argv(out_dir: Path, spawn: bool, quiet: bool = False) -> list[str]:
    """The `estim catch` command line the demo runs: lund2002, catch.rrd and catch.json in `out_dir`."""
    argv = ["catch", "--scenario", "lund2002", "--rrd", str(out_dir / "catch.rrd"),
            "--json", str(out_dir / "catch.json"), "--force"]
    return argv + (["--spawn"] if spawn else []) + (["--quiet"] if quiet else [])


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _written_by_demo(out: Path) -> dict[str, str]:
    """The manifest's file → SHA-256 (empty when there is none or it cannot be read)."""
    try:
        files = json.loads((out / MANIFEST).read_text(encoding="utf-8")).get("files", {})
    except (OSError, ValueError, AttributeError):
        return {}
    return {k: v for k, v in files.items() if isinstance(k, str) and isinstance(v, str)} if isinstance(files, dict) else {}


def check_replaceable(out: Path, force: bool) -> None:
    """Refuse (`OutputExistsError`) a catch.json / catch.rrd in `out` that the last demo run did not
    write, or that was changed since, unless `force`."""
    if force:
        return
    ours = _written_by_demo(out)
    for name in OUTPUTS:
        path = out / name
        exists = path.is_symlink() or path.exists()
        if exists and (not path.is_file() or path.is_symlink() or ours.get(name) != _sha256(path)):
            raise OutputExistsError(path, "--out-dir holds") from None


def run(args: argparse.Namespace, outputs: Outputs) -> int:
    """Make --out-dir if need be, check what it holds (`check_replaceable`) and run ``estim catch``
    into it (`catch_argv`); the manifest is written once catch's files are published."""
    from estim_cli.app import build_parser

    out = args.out_dir
    if out.exists() and not out.is_dir():
        raise EstimError(f"--out-dir {out} is a file, not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise EstimError(f"--out-dir {out}: cannot make the folder: {exc.strerror or exc}") from None
    try:
        check_replaceable(out, args.force)
    except OutputExistsError as exc:
        raise EstimError(f"{exc.path} is not what the last `estim demo` wrote there; pass --force to replace "
                         f"it, or choose another --out-dir") from None

    def write_manifest(exc_type: object, *_: object) -> bool:
        # pushed before catch stages its files: the stack runs it after they are published
        if exc_type is None:
            files = {name: _sha256(out / name) for name in OUTPUTS if (out / name).is_file()}
            write_json_atomic(out / MANIFEST, {"schema": 1, "written_by": "estim demo", "files": files},
                              overwrite=True, what="demo manifest")
        return False

    outputs.stack.push(write_manifest)
    catch_args = build_parser().parse_args(catch_argv(out, args.spawn, args.quiet))
    return catch_args.run(catch_args, Outputs(outputs.stack, force=catch_args.force))
