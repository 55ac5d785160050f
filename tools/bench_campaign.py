#!/usr/bin/env python3
"""Campaign benchmark (same as ``eigenquad bench campaign``); see eigenquad/bench_campaign.py."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from eigenquad.bench_campaign import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
