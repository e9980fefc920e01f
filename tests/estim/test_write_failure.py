"""A writer that fails part-way (a file-size limit, as a full disk does) never replaces a good file.

Each case runs in a subprocess under RLIMIT_FSIZE (``ulimit -f``): the new file cannot be
written whole, the call must raise the library's error, and the old file must be intact.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
LIMIT_BYTES = 100 * 1024

WRITERS = {
    "rrd": """
        import numpy as np, rerun as rr
        from estim.recording.streams import recording_to
        with recording_to(OUT, overwrite=True) as rec:
            for i in range(3000):
                rec.set_time("frame", sequence=i)
                rec.log("world/pts", rr.Points3D(np.random.default_rng(i).random((100, 3))))
        """,
    "npz": """
        import numpy as np
        from estim.io.atomic import atomic_output
        with atomic_output(OUT, overwrite=True, create=False) as tmp:
            np.savez(tmp, a=np.random.default_rng(0).random(200_000))
        """,
    "json": """
        from estim.io.atomic import write_json_atomic
        write_json_atomic(OUT, {"x": list(range(200_000))}, overwrite=True)
        """,
    "csv": """
        from estim.io.atomic import write_text_atomic
        write_text_atomic(OUT, "\\n".join(f"{i},{i * 0.5}" for i in range(200_000)), overwrite=True)
        """,
    "png": """
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt, numpy as np
        from estim.io.atomic import atomic_output
        fig, ax = plt.subplots(figsize=(20, 20), dpi=200)
        ax.imshow(np.random.default_rng(0).random((800, 800)))
        with atomic_output(OUT, overwrite=True, create=False) as tmp:
            fig.savefig(tmp)
        """,
}


@pytest.mark.parametrize("suffix", sorted(WRITERS))
def test_a_writer_stopped_by_a_file_size_limit_leaves_the_old_file(tmp_path, suffix):
    out = tmp_path / f"old.{suffix}"
    good = b"the user's good file\n" * 10
    out.write_bytes(good)
    code = textwrap.dedent("""
        import resource, sys
        resource.setrlimit(resource.RLIMIT_FSIZE, (FSIZE_BYTES, FSIZE_BYTES))
        from estim.errors import EstimError
        OUT = sys.argv[1]
        try:
        """).replace("FSIZE_BYTES", str(LIMIT_BYTES))
    code += textwrap.indent(textwrap.dedent(WRITERS[suffix]), "    ")
    code += textwrap.dedent("""
        except EstimError as exc:
            print("refused:", exc)
            raise SystemExit(2)
        except OSError as exc:
            print("refused (OSError):", exc)
            raise SystemExit(3)
        print("claimed success")
        """)
    env = dict(os.environ, PYTHONPATH=str(ROOT), XDG_CONFIG_HOME=str(tmp_path / "xdg"))
    done = subprocess.run([sys.executable, "-c", code, str(out)], capture_output=True, text=True, timeout=300,
                          env=env, cwd=tmp_path)
    assert done.returncode in (2, 3), f"status {done.returncode}: {done.stdout}\n{done.stderr[-2000:]}"
    assert out.read_bytes() == good, "the old file was replaced"
    assert sorted(p.name for p in tmp_path.iterdir() if p.name != "xdg") == [out.name], "a temporary file was left"
    if suffix == "rrd":
        assert "could not be written completely" in done.stdout
