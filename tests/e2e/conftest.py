"""Fixtures of the e2e tests; the harness itself is in ``_e2e_harness.py``."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from _e2e_harness import launch, port_bases  # noqa: E402,F401  (fixtures)
