#!/usr/bin/env python3
"""Control benchmark (same as ``eigenquad bench control``); see eigenquad/bench_control.py."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from eigenquad.bench_control import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
