#!/usr/bin/env python3
"""Recovery benchmark (same as ``eigenquad bench recovery``); see eigenquad/bench_recovery.py."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from eigenquad.bench_recovery import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
