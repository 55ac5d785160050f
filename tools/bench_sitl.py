#!/usr/bin/env python3
"""SITL benchmark (same as ``eigenquad bench sitl``); see eigenquad/bench_sitl.py."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from eigenquad.bench_sitl import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
