#!/usr/bin/env python3
"""Emulated-autopilot benchmark (`eigenquad bench emulation`); see eigenquad/bench_emulation.py."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from eigenquad.bench_emulation import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
