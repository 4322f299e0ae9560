"""Opening and closing Zenoh sessions for the swarm bus, so that neither can hurt a flight.

This module owns ``open_session`` (a failure to open is a ``BusConfigError``), ``close_quietly``
(a close never raises for Zenoh's sake and never waits longer than ``CLOSE_TIMEOUT_S``), the
count of closes left running (``abandoned_closes``) and the exit that such a close requires
(``exit_if_a_close_was_abandoned``), and the one logger name every bus module writes to. It
must not build configs, declare publishers or subscribers, or know what a bus is: its callers
(``peer_bus.py``, ``shared_session.py``, ``zenoh_router.py``) say what each step closes.
"""

from __future__ import annotations

import logging
import os
import sys
import threading
from collections.abc import Callable, Sequence
from typing import Final

import zenoh

from swarmlink.errors import BusConfigError
from swarmlink.transport.bus_config import zerror_text

__all__ = ["CLOSE_TIMEOUT_S", "abandoned_closes", "exit_if_a_close_was_abandoned"]

BUS_LOGGER_NAME: Final = "swarmlink.transport.zenoh_bus"
"""The logger of every bus module (package-internal), the name it had before the bus was split
into modules: ``swarmlink run`` quiets it in the monitor (cli.py), and log lines show it."""


def open_session(config: zenoh.Config, who: str) -> zenoh.Session:
    """``zenoh.open(config)``; a failure (port in use, bad TLS files...) is a BusConfigError
    (package-internal: how ``PeerBus``, ``SharedSession`` and ``Router`` open theirs)."""
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        raise BusConfigError(f"cannot open a zenoh session for {who}: {zerror_text(exc)}") from exc


CLOSE_TIMEOUT_S: Final = 3.0
"""How long a whole close may take before we stop waiting for it [s]. On a working link it
takes milliseconds; on a lossy or cut one Zenoh waits about 10 s before it gives up (``ZError:
close operation timed out!``), and under heavy loss a close was seen to hang for longer. By
then the flight is over and its account written: the process exits and the OS closes the
sockets (peers see the token go when its lease ends)."""

_Logger = logging.Logger | logging.LoggerAdapter[logging.Logger]


def close_quietly(what: str, steps: Sequence[tuple[Callable[[], object], str]], logger: _Logger) -> None:
    """Run the steps of a close in order; a Zenoh error in one is logged as a WARNING (never
    raised) and the next goes on, and steps still running after ``CLOSE_TIMEOUT_S`` in all are
    left behind on a daemon thread.

    Closing sends a last message to every peer and waits for it to go out; on a lossy or cut
    link that times out. Nothing is lost by then (the flight is over), so a close must never
    turn a good flight into a failure, nor keep its exit line from being printed.
    Package-internal: how ``PeerBus``, ``SharedSession`` and ``Router`` close.
    """
    def run() -> None:
        for action, what in steps:
            try:
                action()
            except zenoh.ZError as exc:
                logger.warning("%s: %s (the network is lossy or cut; nothing was lost)", what,
                               zerror_text(exc, location=False))

    worker = threading.Thread(target=run, name="zenoh close", daemon=True)
    worker.start()
    worker.join(CLOSE_TIMEOUT_S)
    if worker.is_alive():
        _abandoned_closes.append(what)
        logger.warning("%s: still not done after %g s; going on without it (the network is "
                       "lossy or cut; nothing was lost)", what, CLOSE_TIMEOUT_S)


_abandoned_closes: list[str] = []


def abandoned_closes() -> int:
    """How many closes were left running so far in this process (``close_quietly``)."""
    return len(_abandoned_closes)


def exit_if_a_close_was_abandoned(code: int, *, since: int = 0) -> None:
    """End the process now with ``code`` if a close was left running (``close_quietly``) after
    ``since`` closes had been (``abandoned_closes()`` when the command began).

    Python's shutdown would stop that thread inside Zenoh's native code, which aborts the
    process (SIGABRT, "FATAL: exception not rethrown", measured): a vehicle that landed would
    exit -6 instead of 0. So the process leaves without that shutdown, after flushing its
    output; the OS closes the sockets. Call it last, once everything else is written.
    """
    if len(_abandoned_closes) <= since:
        return
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    logging.shutdown()
    os._exit(code)
