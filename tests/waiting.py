"""``wait_until``: the bounded poll every socket-level test uses instead of a bare sleep."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

__all__ = ["wait_until"]


def wait_until(predicate: Callable[[], Any], timeout_s: float, what: str,
               pump: Callable[[], None] | None = None, poll_s: float = 0.01) -> Any:
    """Poll ``predicate`` (calling ``pump`` first each time: read a socket, send a setpoint)
    until it returns something truthy, which is returned.

    Raises:
        AssertionError: at the deadline, naming ``what`` was still false.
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
