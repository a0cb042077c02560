#!/usr/bin/env python
"""Where the pair kernel's time goes: touch scan, staging, contact law, write-back.

Loads a cached settled bed of scripts/bench (``bench-cache/bed_<N>.npz``; pour it first with
``python scripts/bench --sizes N --settle-only``), runs 300 steps, then times four versions
of ``pdem.core.contact.pair_forces`` on the same state, interleaved, median of 5 rounds:

* full: the kernel as it is;
* scan: only the first pass (which listed pairs touch);
* scan+stage: plus copying the touching pairs' inputs into the block buffers;
* scan+stage+law: plus the vectorised contact law, without writing results back.

The versions are made from the kernel's own source with the later parts cut out and compiled
without the disk cache, so they time exactly the code that runs. Differences give ns per
contact for each part. Usage: ``python scripts/bench_pair_kernel.py [N]`` (default 4000).
"""
from __future__ import annotations

import statistics
import sys
import time
import types
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench.beds import settled_simulation  # noqa: E402
from decomposition import world_comm  # noqa: E402

import pdem.core.contact as kernel  # noqa: E402

WRITE_BACK = "        for k in range(m):\n            q = touching[first + k]"
END = "    return contacts, max_ratio"
LAW_CALL = "        _contact_block(b, m, hertz, tangential, walton, dt)\n"


def variant(source: str, cut_from: str | None, drop_law: bool = False):
    """pair_forces compiled from ``source`` with [cut_from, END) removed (and the law call)."""
    s = source.replace("from __future__ import annotations\n", "")
    if drop_law:
        s = s.replace(LAW_CALL, "")
    if cut_from:
        i = s.index(cut_from)
        s = s[:i] + s[s.index(END, i):]
    module = types.ModuleType("pair_kernel_variant")
    exec(compile(s.replace("cache=True", "cache=False"), "pair_kernel_variant", "exec"),
         module.__dict__)
    return module.pair_forces


def main() -> int:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 4000
    source = Path(kernel.__file__).read_text()
    versions = {"full": kernel.pair_forces,
                "scan": variant(source, "    # pass 2:"),
                "scan+stage": variant(source, WRITE_BACK, drop_law=True),
                "scan+stage+law": variant(source, WRITE_BACK)}
    sim = settled_simulation(n, 1e-5, world_comm())
    for _ in range(300):
        sim.advance()
    loc = sim.local
    springs = sim.pair_hist.copy()

    def call(fn):
        return fn(sim.pair_lo, sim.pair_hi, loc["position"], loc["velocity"], sim._omega,
                  loc["radius"], loc["mass"], loc["material"], sim.params, sim.contact.normal_id,
                  sim.contact.tangential_id, sim.contact.rolling_id, sim.dt, sim.pair_hist,
                  sim.pair_force, sim.pair_torque, sim.pair_roll, sim.pair_touch,
                  sim.pair_scratch, sim.n_owned, sim.pair_shift)

    contacts = call(kernel.pair_forces)[0]
    for fn in versions.values():
        call(fn)
    reps = max(20, int(2e6 / n))
    times = {k: [] for k in versions}
    for _ in range(5):
        for name, fn in versions.items():
            sim.pair_hist[:] = springs       # every version starts from the same springs
            t0 = time.perf_counter()
            for _ in range(reps):
                call(fn)
            times[name].append((time.perf_counter() - t0) / reps)
    med = {k: statistics.median(v) * 1e6 for k, v in times.items()}
    print(f"N = {n}: {len(sim.pair_lo)} listed pairs, {contacts} contacts; "
          + ", ".join(f"{k} {v:.0f} us" for k, v in med.items()))
    per = lambda a, b: (med[a] - (med[b] if b else 0.0)) / contacts * 1e3   # noqa: E731
    print(f"ns per contact: scan {per('scan', None):.1f}, staging {per('scan+stage', 'scan'):.1f}, "
          f"law {per('scan+stage+law', 'scan+stage'):.1f}, "
          f"write-back {per('full', 'scan+stage+law'):.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
