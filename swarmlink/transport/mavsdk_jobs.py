"""The MAVSDK backend's own thread: the blocking and the queued MAVSDK calls, one at a time.

Owns: the link's one thread (started by the link, stopped in its ``close``), the queue of jobs
it runs in order (discovery first, then every operation), and the operations in flight
(``Pending``: a ``CommandHandle`` and the ``Future`` a MAVSDK answer completes from any
thread). An operation may wait for another to be ACCEPTED (``after``), and does not start
before the vehicle was discovered.

Must not: finish a ``CommandHandle`` (only the link's ``poll`` does, on the caller's thread,
from the future), touch telemetry, or import pymavlink. It makes no MAVSDK call of its own:
the jobs it is given do. It logs as ``swarmlink.transport.mavsdk_link``, the link's logger.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
from collections.abc import Callable
from concurrent.futures import Future, InvalidStateError
from dataclasses import dataclass

from swarmlink.transport.vehicle_link import CommandHandle, CommandResult

__all__ = ["CLOSE_JOIN_S", "LinkJobs", "Outcome", "Pending"]

log = logging.getLogger("swarmlink.transport.mavsdk_link")

#: How long ``close`` waits for a blocking MAVSDK call on the link's thread (a parameter
#: timeout is 6 sends of 0.5 s in MAVSDK).
CLOSE_JOIN_S = 5.0

#: What a finished operation carries from MAVSDK's threads to ``poll``: result and a value.
Outcome = tuple[CommandResult, float | None]


@dataclass
class Pending:
    handle: CommandHandle
    future: Future[Outcome]
    command_id: int | None = None
    """The MAV_CMD MAVSDK sends, to find its COMMAND_ACK (DENIED detail, DO_SET_MODE follow-up)."""
    sent_s: float = math.inf
    """Clock time the request was handed to MAVSDK (ACKs before it belong to something else)."""
    done_s: float | None = None
    """Clock time ``poll`` first saw the future done."""


class LinkJobs:
    """The thread ``swarmlink-mavsdk-<sysid>`` and its job queue, for one link.

    Args:
        target_sysid: the vehicle's system id (the thread's name, log lines).
        clock: the link's clock (``Pending.sent_s``).
        attached: set once MAVSDK has discovered the vehicle and the link's plugins exist.
        closing: set by the link's ``close``; the thread then runs no further job.
    """

    def __init__(self, target_sysid: int, clock: Callable[[], float], attached: threading.Event,
                 closing: threading.Event) -> None:
        self.target_sysid = target_sysid
        self._clock = clock
        self._attached = attached
        self._closing = closing
        self.pending: list[Pending] = []
        """Operations not yet finished by the link's ``poll``, oldest first."""
        self._jobs: queue.SimpleQueue[Callable[[], None] | None] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run_jobs, name=f"swarmlink-mavsdk-{target_sysid}",
                                        daemon=True)

    def start(self) -> None:
        """Start the thread (once)."""
        self._thread.start()

    def put(self, job: Callable[[], None]) -> None:
        """Run ``job`` on the link's thread after the jobs queued before it."""
        self._jobs.put(job)

    def stop(self, join_s: float = CLOSE_JOIN_S) -> None:
        """End the thread (waiting up to ``join_s`` for a blocking call); cancel what is pending."""
        self._jobs.put(None)
        self._thread.join(join_s)
        if self._thread.is_alive():
            log.warning("sysid %d: a blocking MAVSDK call outlived close() by %.1f s", self.target_sysid,
                        join_s)
        for p in self.pending:
            p.future.cancel()
            p.handle._finish(CommandResult.CANCELLED)
        self.pending.clear()

    def _run_jobs(self) -> None:
        while True:
            job = self._jobs.get()
            if job is None or self._closing.is_set():
                return
            try:
                job()
            except Exception:  # noqa: BLE001 - a MAVSDK surprise must not kill the link's thread
                log.exception("sysid %d: MAVSDK call failed", self.target_sysid)

    def submit(self, description: str, start: Callable[[Callable[[Outcome], None]], None], *,
               command_id: int | None = None, after: Future[Outcome] | None = None) -> Pending:
        """Queue ``start(done)`` to the link's thread; ``done(outcome)`` (any thread) ends it.

        ``after``: start only once that operation was ACCEPTED, otherwise end with its result.
        """
        handle = CommandHandle(description)
        pending = Pending(handle, Future(), command_id)
        self.pending.append(pending)

        def done(outcome: Outcome) -> None:
            try:
                pending.future.set_result(outcome)
            except InvalidStateError:
                pass  # cancelled by close()

        def job() -> None:
            if after is not None:
                first = after.result(timeout=0) if after.done() else (CommandResult.CANCELLED, None)
                if first[0] is not CommandResult.ACCEPTED:
                    done((first[0], None))
                    return
            if not self._attached.is_set():
                done((CommandResult.CANCELLED, None))  # closed before the vehicle was found
                return
            pending.sent_s = self._clock()
            handle.sends = 1
            try:
                start(done)
            except Exception:  # noqa: BLE001 - the binding raises plain errors for null handles etc.
                log.exception("sysid %d: %s failed in MAVSDK", self.target_sysid, description)
                done((CommandResult.FAILED, None))

        self._jobs.put(job)
        return pending
