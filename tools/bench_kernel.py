#!/usr/bin/env python3
"""Kernel benchmark (same as ``eigenquad bench kernel``); see eigenquad/bench_kernel.py."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from eigenquad.bench_kernel import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
