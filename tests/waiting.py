"""``wait_until``: the bounded poll every socket-level test uses instead of a bare sleep.

The one definition for every test folder (tests/ is on sys.path through tests/conftest.py).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

__all__ = ["wait_until"]


def wait_until(predicate: Callable[[], Any], timeout_s: float, what: str,
               pump: Callable[[], None] | None = None, poll_s: float = 0.01) -> Any:
    """Poll ``predicate`` (calling ``pump`` first each time: read a socket, send a setpoint)
    until it returns something truthy, which is returned.

    The predicate is always tried at least once, and a timeout is reported only after a try that
    ended at or after the deadline, so a condition that came true during the last sleep is seen.

    Args:
        predicate: called repeatedly; its first truthy return value is returned.
        timeout_s: deadline, seconds from now.
        what: names the condition in the failure message ("vehicle 1 armed").
        pump: called before each poll (pump a socket, stream setpoints, ...).
        poll_s: pause between polls (also the rate at which ``pump`` runs).

    Raises:
        AssertionError: at the deadline, naming ``what`` was still false (callers catch it to
            add context).
    """
    deadline = time.monotonic() + timeout_s
    while True:
        if pump is not None:
            pump()
        value = predicate()
        if value:
            return value
        if time.monotonic() >= deadline:
            raise AssertionError(f"timed out after {timeout_s:.1f} s waiting for: {what}")
        time.sleep(poll_s)
