"""Shared by every test folder: makes ``tests/`` importable (``from waiting import wait_until``)."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
