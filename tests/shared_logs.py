"""Where the project's shared real flight logs are: ``shared/logs`` beside the checkout (as the
sessions and CI lay it out), or the folder named by ``EIGENQUAD_LOGS``."""

from __future__ import annotations

import os
from pathlib import Path

LOGS = Path(os.environ.get("EIGENQUAD_LOGS")
            or Path(__file__).resolve().parent.parent.parent / "shared" / "logs")
