"""``python scripts/bench ARGS``: the benchmark (see the package's docstring for the options)."""
import sys
from pathlib import Path

# Python puts this folder first on sys.path; its parent goes there instead, so that the
# modules import as the package ``bench`` and none of them shadows a top-level module
sys.path[0] = str(Path(__file__).resolve().parents[1])

from bench.cli import main  # noqa: E402

sys.exit(main())
