#!/usr/bin/env python
"""Reproduce the reference study (Gemeli, Casarin & Trentin 2023): initial vs reduction 1.

A thin wrapper around ``python -m pdem study paper`` (pdem/app/study.py, ``run_study``): the same
options, the same report folder, the same exit status.

    python scripts/reproduce_paper.py [--duration T] [--ranks N] [--out DIR] [--cases ...]

The full study (5 s of simulated time per case) costs about 1.5 h on 2 cores for the
"initial" case alone; ``--duration 0.3`` is a quick look at the first impacts.
"""
from __future__ import annotations

import sys

from pdem.app.cli import main

if __name__ == "__main__":
    sys.exit(main(["study", "paper", *sys.argv[1:]]))
