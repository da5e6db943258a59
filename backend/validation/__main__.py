"""``python -m backend.validation`` (layer: backend validation, UI edge); see ``cli.py``."""

from __future__ import annotations

import sys

from backend.validation.cli import main

if __name__ == "__main__":
    sys.exit(main())
