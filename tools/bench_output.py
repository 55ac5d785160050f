#!/usr/bin/env python3
"""Output-path benchmark (same as ``eigenquad bench output``); see eigenquad/bench_output.py."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from eigenquad.bench_output import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
