#!/usr/bin/env python3
"""Controller-parts benchmark (``eigenquad bench parts``); see eigenquad/bench_parts.py."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from eigenquad.bench_parts import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
