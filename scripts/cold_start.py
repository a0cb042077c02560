"""Cold-start benchmark: how long a new user's first command takes after installing pdem.

usage: python scripts/cold_start.py [--source DIR] [--venv DIR] [--repeats N]
                                    [--command "run two-spheres"] [--extras test] [--in-checkout]

Copies the source tree DIR (default: this checkout; build outputs and caches left out) to a
temporary folder, creates a fresh virtual environment there (or uses --venv, which must not
hold pdem yet), installs the copy the way README.md tells a new user (``pip install .``,
non-editable; ``--extras test`` for ``.[test]``), and times ``python -m pdem COMMAND --out D``
(wall clock and CPU time, median of --repeats runs each), started outside the source tree (the installed
package runs) or, with ``--in-checkout``, in the copied tree's root as README.md's quickstart
does (``python -m`` then imports the tree's own package), in three states of the Numba kernel
cache of the package that runs:

* ``first run after install``: the cache exactly as the install left it (the wheel build
  compiles the kernels into it, pdem/engine/precompile.py; restored before each repeat);
* ``no kernel cache``: every ``*.nbi``/``*.nbc`` of the installed package deleted first, which
  is what a first run costs where the install-time cache cannot be used (another CPU or Numba
  version than the build's, an editable install, ``PDEM_PRECOMPILE=0``, a read-only install);
* ``warm``: run again with the cache a previous run left.

Also times ``import pdem.engine.simulation`` (which imports numba) and counts the kernel cache
files each first run wrote (one per kernel it had to compile). Prints a table.
"""
from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

IGNORE = shutil.ignore_patterns(".git", "build", "dist", "*.egg-info", "__pycache__", ".venv",
                                "venv", "bench-cache", "pdem-out", ".pytest_cache",
                                ".hypothesis", ".numba_cache")


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _run(cmd, **kw) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, **kw)
    return time.perf_counter() - t0


def _run_cpu(cmd, **kw) -> tuple[float, float]:
    """(wall seconds, CPU seconds of the child: user + system)."""
    c0 = _cpu()
    t = _run(cmd, **kw)
    return t, _cpu() - c0


def _cache_files(pkg: Path) -> dict:
    return {p: p.stat().st_mtime_ns for p in pkg.rglob("__pycache__/*") if p.suffix in (".nbi", ".nbc")}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--source", type=Path, default=Path(__file__).resolve().parents[1])
    ap.add_argument("--venv", type=Path, default=None)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--command", default="run two-spheres")
    ap.add_argument("--extras", default="")
    ap.add_argument("--in-checkout", action="store_true")
    args = ap.parse_args(argv)

    work = Path(tempfile.mkdtemp(prefix="pdem-cold-"))
    src = work / "src"
    shutil.copytree(args.source, src, ignore=IGNORE)
    venv = args.venv or work / "venv"
    if args.venv is None:
        _run([sys.executable, "-m", "venv", str(venv)])
    py = str(venv / "bin" / "python")
    target = "." + (f"[{args.extras}]" if args.extras else "")
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "NUMBA_CACHE_DIR", "VIRTUAL_ENV")}
    print(f"installing {args.source} into {venv} (pip install {target}) ...", flush=True)
    t_install = _run([py, "-m", "pip", "install", "-q", target], cwd=src, env=env,
                     stdout=subprocess.DEVNULL)
    where = src if args.in_checkout else work
    pkg = Path(subprocess.run([py, "-c", "import pdem, os; print(os.path.dirname(pdem.__file__))"],
                              check=True, capture_output=True, text=True, env=env,
                              cwd=where).stdout.strip())
    installed = _cache_files(pkg)
    snapshot = work / "installed-cache"
    for p in installed:
        dest = snapshot / p.relative_to(pkg)
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(p, dest)

    def restore(keep: bool) -> None:
        for p in _cache_files(pkg):
            p.unlink()
        if keep:
            for p in installed:
                shutil.copy2(snapshot / p.relative_to(pkg), p)

    def first_command() -> tuple[float, float, int]:
        out = work / "out"
        shutil.rmtree(out, ignore_errors=True)
        before = _cache_files(pkg)
        t, c = _run_cpu([py, "-m", "pdem", *args.command.split(), "--out", str(out)], cwd=where,
                        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        after = _cache_files(pkg)
        written = sum(1 for p, m in after.items() if p.suffix == ".nbc" and before.get(p) != m)
        return t, c, written

    rows = {"first run after install": [], "no kernel cache": [], "warm": []}
    compiled = {k: [] for k in rows}
    cpu = {k: [] for k in rows}
    for _ in range(args.repeats):
        # interleaved, so that a change of machine load falls on every state alike
        for state, keep in (("first run after install", True), ("no kernel cache", False)):
            restore(keep)
            t, c, n = first_command()
            rows[state].append(t)
            cpu[state].append(c)
            compiled[state].append(n)
        t, c, n = first_command()
        rows["warm"].append(t)
        cpu["warm"].append(c)
        compiled["warm"].append(n)
    imports = [_run([py, "-c", "import pdem.engine.simulation"], cwd=where, env=env)
               for _ in range(args.repeats)]
    restore(True)

    print(f"\n`python -m pdem {args.command}` in {'the checkout' if args.in_checkout else 'a new folder'}"
          f" ({pkg}), fresh venv, {args.repeats} repeats (install: {t_install:.0f} s, "
          f"{len(installed)} kernel cache files there after it)")
    print("| state | wall, median [s] | wall, min-max [s] | CPU, median [s] | "
          "kernel cache files written |")
    print("|---|---|---|---|---|")
    for state, ts in rows.items():
        print(f"| {state} | {statistics.median(ts):.1f} | {min(ts):.1f}-{max(ts):.1f} | "
              f"{statistics.median(cpu[state]):.1f} | {statistics.median(compiled[state]):.0f} |")
    print(f"| `import pdem.engine.simulation` | {statistics.median(imports):.2f} | "
          f"{min(imports):.2f}-{max(imports):.2f} | | |")
    shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
