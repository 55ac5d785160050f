#!/usr/bin/env python3
"""Attitude-controller benchmark (``eigenquad bench attitude``); see eigenquad/bench_attitude.py."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from eigenquad.bench_attitude import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
