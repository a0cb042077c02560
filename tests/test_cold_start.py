"""The install-time compilation (pdem.engine.precompile, run by setup.py's wheel build) covers
what a run compiles: after it, runs of the embedded scenes load every kernel from the Numba
cache and compile none (a kernel or a signature it misses would make a new user's first run
compile again)."""
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# counts the pdem kernels a CLI command compiled (Numba cache misses) in this process
COUNT = """
import gc, sys
from numba.core.registry import CPUDispatcher
from pdem.app.cli import main
sys.argv = ["pdem"] + sys.argv[1:]
try:
    main()
except SystemExit:
    pass
missed = [f"{d.py_func.__module__}.{d.py_func.__qualname__}{sig}"
          for d in gc.get_objects() if isinstance(d, CPUDispatcher)
          and d.py_func.__module__.startswith("pdem") for sig in d.stats.cache_misses]
print("COMPILED", missed)
"""


def test_precompiled_kernels_cover_a_run(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.pop("NUMBA_CACHE_DIR", None)
    done = subprocess.run([sys.executable, "-m", "pdem.engine.precompile"], capture_output=True,
                          text=True, cwd=tmp_path, env=env, timeout=900)
    assert done.returncode == 0, done.stdout + done.stderr
    for args in (["pour", "--steps", "300"], ["sandpile", "--steps", "30"],
                 ["two-spheres", "--steps", "200"]):
        out = subprocess.run([sys.executable, "-c", COUNT, "run", *args, "--no-frames", "--out",
                              str(tmp_path / args[0])], capture_output=True, text=True,
                             cwd=tmp_path, env=env, timeout=600)
        assert out.returncode == 0, out.stdout + out.stderr
        line = [ln for ln in out.stdout.splitlines() if ln.startswith("COMPILED")][-1]
        assert line == "COMPILED []", (args, line)
