#!/usr/bin/env python3
"""Replay benchmark (same as ``eigenquad bench replay``); see eigenquad/bench_replay.py."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from eigenquad.bench_replay import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
