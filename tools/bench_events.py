#!/usr/bin/env python3
"""Event benchmark (same as ``eigenquad bench events``); see eigenquad/bench_events.py."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from eigenquad.bench_events import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
