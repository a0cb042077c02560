"""Wheel build step: compile pdem's Numba kernels into the package's cache before it is packed.

Everything else about the package is in pyproject.toml. After the usual ``build_py`` (which
copies the package into the build folder), ``python -m pdem.engine.precompile`` runs on that copy
(numpy and numba come from [build-system] requires), so that the wheel carries the kernels'
Numba cache and ``pip install .`` compiles them on the installing machine instead of in the
first run. Why that cache is sound and when Numba ignores it: pdem/engine/precompile.py.

The same cache files are copied into the source tree's ``__pycache__`` folders, next to each
source file whose content is the built one: ``python -m pdem`` started in the checkout (as in
README.md's quickstart) imports the checkout's package, not the installed one, and Numba checks
the cache against the source's content, not its path.

An editable install skips the step (the tree compiles on first use); so does
``PDEM_PRECOMPILE=0``. A failure there does not fail the build: the first run then compiles.
"""
import filecmp
import os
import shutil
import subprocess
import sys
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = Path(__file__).resolve().parent


def _copy_cache_to_sources(build_lib: Path) -> int:
    """Copy build_lib's kernel cache files next to the identical sources of the tree."""
    copied = 0
    for cache in build_lib.rglob("__pycache__"):
        rel = cache.parent.relative_to(build_lib)
        for f in sorted(cache.iterdir()):
            if f.suffix not in (".nbi", ".nbc"):
                continue
            module = f.name.split(".")[0] + ".py"
            src = HERE / rel / module
            if not (src.is_file() and filecmp.cmp(src, build_lib / rel / module, shallow=False)):
                continue
            (HERE / rel / "__pycache__").mkdir(exist_ok=True)
            shutil.copy2(f, HERE / rel / "__pycache__" / f.name)
            copied += 1
    return copied


class BuildPyWithKernels(build_py):
    def run(self):
        super().run()
        if getattr(self, "editable_mode", False) or os.environ.get("PDEM_PRECOMPILE") == "0":
            return
        build_lib = Path(self.build_lib).resolve()
        # in front of, not instead of, the PYTHONPATH through which pip's isolated build
        # environment provides numpy and numba
        path = os.environ.get("PYTHONPATH")
        env = dict(os.environ, PYTHONPATH=str(build_lib) + (os.pathsep + path if path else ""))
        env.pop("NUMBA_CACHE_DIR", None)      # the cache must land in the package's __pycache__
        done = subprocess.run([sys.executable, "-m", "pdem.engine.precompile"], env=env,
                              cwd=build_lib)
        if done.returncode != 0:
            print("pdem: warning: the kernels were not compiled at install time "
                  f"(exit status {done.returncode}); the first run compiles them", file=sys.stderr)
            return
        if build_lib != HERE:
            _copy_cache_to_sources(build_lib)


setup(cmdclass={"build_py": BuildPyWithKernels})
