#!/usr/bin/env python3
"""Fix benchmark (same as ``eigenquad bench fixes``); see eigenquad/bench_fixes.py."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from eigenquad.bench_fixes import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
