"""Several agent buses of one process on one Zenoh session: ``SharedSession``.

This module owns the session that the ``PeerBus``es of one process share, the one digest
subscription it reads for all of them, and the in-process hand-over of each bus's publish to
the others. It must not keep states, judge them or count drops itself: every state and every
drop goes to the bus concerned through ``PeerBus``'s package-internal side (``hears_digests``,
``admit``, ``count_drop``, ``keep``, ``hand_over``), never through a bus's private attributes.
A bus in turn reaches this session only through ``attach``, ``detach``, ``take_digests`` and
``deliver``. It never closes a bus, and a bus never closes it.
"""

from __future__ import annotations

import logging
import threading
from typing import TYPE_CHECKING

import zenoh

from swarmlink.errors import BusConfigError
from swarmlink.messages import AgentState, StateMessageError, decode_state
from swarmlink.transport.bus_config import zerror_text
from swarmlink.transport.bus_keys import cached_sender, digest_selector
from swarmlink.transport.peer_bus import QUEUE_CAPACITY
from swarmlink.transport.session_lifetime import BUS_LOGGER_NAME, close_quietly, open_session

if TYPE_CHECKING:
    from swarmlink.transport.peer_bus import PeerBus

__all__ = ["SharedSession"]

log = logging.getLogger(BUS_LOGGER_NAME)


class SharedSession:
    """One Zenoh session for the agent buses of one process: ``PeerBus(..., shared=this)``.

    A process flying several vehicles (``swarmlink agent --vehicle A --vehicle B ...``) would
    otherwise hold a session per vehicle, each a peer of every other session in the swarm:
    links, keep-alives and digest deliveries grow with the square of the sessions. Sharing one
    makes the process a single peer. Between its own buses nothing goes through Zenoh: a bus's
    ``publish`` hands the state object to each co-located bus that hears that sender (its
    subscribers take remote samples only), which also spares the encoding round trip and the
    hop through Zenoh's callback thread. Everyone else gets the sample from Zenoh as before.

    Close it after its buses (``run_agents`` does); a bus never closes it.

    Raises:
        BusConfigError: the session could not be opened.
    """

    def __init__(self, config: zenoh.Config, *, swarm: str, who: str = "shared agent session") -> None:
        selector = digest_selector(swarm)  # validates the name before anything opens
        self.swarm = swarm
        """The swarm of every bus on this session."""
        self.session = open_session(config, who)
        """The one session (do not close it: ``close()`` does)."""
        self._lock = threading.Lock()
        self._drain_lock = threading.Lock()
        self._buses: tuple[PeerBus, ...] = ()  # replaced, never mutated: read without the lock
        self._senders_by_key: dict[str, str | None] = {}
        self._closed = False
        try:
            self._digests = self.session.declare_subscriber(
                selector, zenoh.handlers.RingChannel(QUEUE_CAPACITY), allowed_origin=zenoh.Locality.REMOTE
            )
        except zenoh.ZError as exc:
            self.close()
            raise BusConfigError(
                f"cannot subscribe to the digests of swarm {swarm!r}: {zerror_text(exc)}"
            ) from exc

    def __enter__(self) -> SharedSession:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the session (and with it anything a bus left declared). Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._buses = ()
        with self._drain_lock:
            close_quietly("closing the shared zenoh session",
                          [(self.session.close, "closing the shared zenoh session")], log)

    # -- PeerBus's side (package-internal: peer_bus.py calls these, nothing else) --

    def attach(self, bus: PeerBus) -> None:
        """Add ``bus`` (just opened on this session) to those it serves."""
        with self._lock:
            self._buses = (*self._buses, bus)

    def detach(self, bus: PeerBus) -> None:
        """Stop serving ``bus`` (being closed)."""
        with self._lock:
            self._buses = tuple(b for b in self._buses if b is not bus)

    def take_digests(self) -> None:
        """Decode the digests that arrived since the last read of any bus, once for all buses.

        Each bus then sees what its own digest subscription would have brought it: states of
        the agents it does not watch, and drops counted where it would have counted them.
        """
        with self._drain_lock:
            if self._closed:
                return
            for _ in range(QUEUE_CAPACITY):  # bounded: a flood must not hold the reader
                sample = self._digests.try_recv()
                if sample is None:
                    break
                self._on_digest(sample)

    def _on_digest(self, sample: zenoh.Sample) -> None:
        buses = [b for b in self._buses if b.hears_digests]
        sender: str | None = None
        try:
            key = str(sample.key_expr)
            sender = cached_sender(key, "digest", self._senders_by_key)
            if sender is None:
                for bus in buses:
                    bus.count_drop("bad_key", None, f"sample on {key!r}: not a valid agent digest key")
                return
            hearing = [b for b in buses if b.admit(sender, "digest", key)]
            if not hearing:
                return
            try:
                state = decode_state(sample.payload.to_bytes(), key_sender=sender)
            except StateMessageError as exc:
                for bus in hearing:
                    bus.count_drop(exc.reason, sender, str(exc))
                return
            for bus in hearing:
                bus.keep(state)
        except Exception:  # noqa: BLE001  # a bad sample must not end the reader's step
            for bus in buses:
                bus.count_drop("internal", sender, "unexpected error in the digest handler")
            log.exception("unexpected error handling a digest sample from %r", sender)

    def deliver(self, origin: PeerBus, state: AgentState, digest: bool) -> None:
        """What Zenoh would bring the other buses of this session from ``origin``'s publish
        (each bus takes what it hears: ``PeerBus.hand_over``)."""
        for bus in self._buses:
            if bus is not origin:
                bus.hand_over(state, digest)
