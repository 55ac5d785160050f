#!/usr/bin/env python3
"""Estimator benchmark (same as ``eigenquad bench estimator``); see eigenquad/bench_estimator.py."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from eigenquad.bench_estimator import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
