#!/usr/bin/env python
"""Reproduce the reference study (Gemeli, Casarin & Trentin 2023) and answer its question with
numbers: what a 10x and a 100x stiffness reduction change in the sandpile, against the
seed-to-seed scatter, and what they save in wall time.

A thin wrapper around ``python -m pdem study paper`` (pdem/app/study.py): the same options, the
same report folder, the same exit status.

    python scripts/reproduce_paper.py [--seeds N] [--duration T] [--ranks N] [--out DIR]
                                      [--cases ...] [--adopt CASE=DIR] [--force] [--no-run]

The full study runs 5 s of simulated time per member: an "initial" member (real moduli,
1e-6 s) is 5e6 steps of 4000 particles, hours on one core; ``--no-run`` writes the report from
the members finished so far.
"""
from __future__ import annotations

import sys

from pdem.app.cli import main

if __name__ == "__main__":
    sys.exit(main(["study", "paper", *sys.argv[1:]]))
