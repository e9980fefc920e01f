#!/usr/bin/env python3
"""Regenerate the pictures of docs/ and the README: run the commands, screenshot their recordings.

    make screenshots            # or: .venv/bin/python tools/screenshots.py [--out docs/images]

Needs Mesa's software Vulkan once per machine (``apt-get install -y mesa-vulkan-drivers``, see
tools/rrshot.py). Takes about 2 minutes: `estim catch` (rendered, three estimators),
`estim compare` (one rendered throw), `estim jacnet --quick`, `estim dataset make` + `estim view`,
then a headless viewer per recording. The recordings stay in ``out/shots/``.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent

# (recording, the command that writes it, timeline, times, the picture kept for the docs: time -> name)
SHOTS = [
    ("catch.rrd", ["catch", "--estimator", "isam2,ukf,thesis"], "time", ["0.12", "0.36"],
     {"0.36": "catch.png", "0.12": "catch_early.png"}),
    ("compare.rrd", ["compare", "lund2002", "--throws", "1", "--render", "--quiet"], "time", ["0.24"],
     {"0.24": "compare.png"}),
    ("jacnet.rrd", ["jacnet", "--quick", "--quiet"], "cycle", ["0", "2"], {"2": "jacnet.png"}),
    ("view.rrd", ["view", "out/shots/throws.npz"], "time", ["0.3"], {"0.3": "view.png"}),
]


def run(cmd: list[str]) -> None:
    print("+", " ".join(cmd), flush=True)
    subprocess.run(cmd, cwd=ROOT, check=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "images", help="where the PNGs go")
    a = ap.parse_args()
    work = ROOT / "out" / "shots"
    work.mkdir(parents=True, exist_ok=True)
    a.out.mkdir(parents=True, exist_ok=True)
    estim = str(BIN / "estim")
    run([estim, "dataset", "make", "lund2002", "--out", str(work / "throws.npz"), "--throws", "3", "--render",
         "--images", "--force", "--quiet"])
    for rrd, args, timeline, times, keep in SHOTS:
        run([estim, *args, "--rrd", str(work / rrd), "--force"])
        prefix = work / rrd.removesuffix(".rrd")
        run([sys.executable, str(ROOT / "tools" / "rrshot.py"), str(work / rrd), "--timeline", timeline,
             "--at", *times, "--out", str(prefix)])
        for t, name in keep.items():
            shutil.copyfile(f"{prefix}_{timeline}_{t}.png", a.out / name)
            print("kept", a.out / name)


if __name__ == "__main__":
    main()
