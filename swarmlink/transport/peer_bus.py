"""One agent's (or a monitor's) end of the swarm bus: ``PeerBus`` over Eclipse Zenoh.

This module owns what a bus does with the swarm's states and tokens: our publisher, digest
publisher and liveliness token, the subscriptions, which state of each sender is kept (the
rules in ``PeerBus``'s docstring, and the constants below), the drop counters and their
rate-limited log, and the freshness of peers (``is_fresh``, ``neighbours``). It must not run
the control law, read the mission file, or talk MAVLink; ``agent_machine.py`` decides what a
stale neighbour means. It reads time only through an injected ``Clock``. The keys come from
``bus_keys.py``, the config from ``bus_config.py``; opening and closing go through
``session_lifetime.py``. A ``SharedSession`` (shared_session.py) reaches a bus only through the
package-internal methods marked as its side below, never through its private state.

Who hears what. An agent needs its graph neighbours' states at the full rate; of everyone else
it needs only the phase (the start barrier), the share of V (convergence) and, with agent
avoidance, where they are, all of which a few Hz serve. So an agent bus (``watch=`` its
neighbours) subscribes to the neighbours' exact ``state`` keys and to every ``digest``, which
agents publish every few ticks; a monitor (``watch=None``) takes every ``state``. Each agent then
decodes (degree x rate + N x digest rate) messages a second instead of N x rate, which is what
lets one machine fly a large swarm (bench/bench_swarm.py). A digest from a watched sender is a
copy of a state already received and is ignored without counting.

Receive path. Zenoh calls ``PeerBus._on_state`` on its own thread for every sample; the callback
decodes, checks the sender against the key, and stores the newest state per sender in a dict
behind a lock, then sets ``wake`` or, given ``act_on_news``, lets the agent act on it right
there. The agent's loop reads copies (``snapshot``, ``neighbours``) when it ticks. Buses on one
``SharedSession`` (several vehicles in one process) hand their states to each other
in-process. "Newest" is judged against the state kept from that sender, and no single message
may lock the real sender out (see ``PeerBus``): a stamp from the future is never kept, a seq
may move only as far as a sender could count since the kept state arrived, a newer seq with a
much older stamp is a replay, a sender whose liveliness token comes back is followed from its
next state whatever its seq, and a sender all of whose states have been dropped for
``RESYNC_AFTER_S`` while agreeing among themselves is followed again. The callback never
raises: a bad message is counted under ``dropped[reason]`` and logged at most once per sender
every ``DROP_LOG_INTERVAL_S`` (remote errors are counted, not raised). Its only allocations
beyond the decode are the key string Zenoh hands over and the stored ``ReceivedState`` (and a
drop's log text), because this path sits inside the reaction latency (a neighbour publishes ->
our setpoint leaves the socket).

Facts about zenoh-python 1.10 this module relies on:

- ``session.liveliness().declare_subscriber(selector, callback, history=True)`` reports tokens
  that existed before it was declared as PUT samples; a token's end (undeclare, session close,
  or its lease expiring after a crash, 10 s by default) is a DELETE. Tokens are reported per
  key: two sessions holding the same key give one PUT and one DELETE when the last goes.
- Under the DROP congestion policy (ours, so a slow link never stalls the control loop) a
  burst of puts can lose messages, most often right after a link comes up (measured on
  loopback: up to 100 of a 100-message burst). One state per tick is not a burst, and the next
  tick supersedes a lost state.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Final

import zenoh

from swarmlink.clock import Clock
from swarmlink.errors import BusConfigError
from swarmlink.messages import (
    REJECT_REASONS,
    AgentState,
    StateMessageError,
    decode_state,
    encode_state,
)
from swarmlink.transport.bus_config import zerror_text
from swarmlink.transport.bus_keys import (
    alive_key,
    alive_selector,
    cached_sender,
    digest_key,
    digest_selector,
    sender_from_alive_key,
    state_key,
    state_selector,
)
from swarmlink.transport.session_lifetime import BUS_LOGGER_NAME, close_quietly, open_session

if TYPE_CHECKING:
    from swarmlink.transport.shared_session import SharedSession

__all__ = [
    "DROP_REASONS",
    "DROP_LOG_INTERVAL_S",
    "MAX_SEQ_RATE_HZ",
    "MAX_STAMP_AHEAD_S",
    "MAX_STAMP_BACK_S",
    "RESYNC_AFTER_S",
    "RESYNC_MIN_STATES",
    "ReceivedState",
    "PeerBus",
]

log = logging.getLogger(BUS_LOGGER_NAME)

DROP_REASONS: Final = (
    *REJECT_REASONS, "stale_seq", "future_stamp", "seq_jump", "replayed", "own_id",
    "unknown_sender", "bad_key", "internal"
)
"""Keys of ``PeerBus.dropped``. Those of ``messages.REJECT_REASONS`` come from
``decode_state``; the bus adds (the rules are in ``PeerBus``'s docstring):

- ``stale_seq``: a seq not newer than the last one kept from that sender (reordered, duplicate,
  or a restarted sender not recognised yet);
- ``future_stamp``: a stamp more than ``MAX_STAMP_AHEAD_S`` ahead of our wall clock (a forgery,
  or a sender whose clock is far off); never kept;
- ``seq_jump``: a seq further past the kept one than the sender could have counted since that
  arrived (``MAX_SEQ_RATE_HZ``): a forgery;
- ``replayed``: a newer seq whose stamp is more than ``MAX_STAMP_BACK_S`` older than the kept
  one's: states captured before the sender restarted, played back (or its clock stepped back);
- ``own_id``: another session publishes under our own agent id (two agents share an id);
- ``unknown_sender``: a valid message from an id outside ``PeerBus(peers=...)``;
- ``bad_key``: a sample on a key that does not name a valid agent id;
- ``internal``: an unexpected exception in our callback (a bug; logged with its traceback).

A sender's ``stale_seq``, ``seq_jump`` and ``replayed`` drops can end in a resynchronisation
(``RESYNC_AFTER_S``), after which its states are kept again.
"""

MAX_STAMP_AHEAD_S: Final = 5.0
"""A state stamped more than this ahead of our wall clock is dropped as ``future_stamp`` [s].

Field clocks are GPS or NTP disciplined, within milliseconds of each other, so 5 s is only ever
passed by a forgery or a broken clock. Such a state must never be kept: every genuine state
after it would look like a replay (``MAX_STAMP_BACK_S``). The price is that a vehicle whose
clock runs more than 5 s ahead of ours is not heard at all (each drop is logged)."""

MAX_SEQ_RATE_HZ: Final = 1000.0
"""The fastest a sender's seq can grow [1/s]: a seq more than ``MAX_SEQ_RATE_HZ * (t + 1 s)``
past the kept one, ``t`` after that one arrived, is a ``seq_jump``.

Agents count one seq per tick (``control.rate_hz``, 20 Hz by default, 100 Hz at most in
practice), so this is ten times the fastest real sender; the allowance grows with the time
since the kept state, so a sender heard again after any partition passes (60 s at 20 Hz is
1200 seqs against 61 000 allowed), while one message cannot move the seq to 2**52 and lock the
real sender's lower seqs out. The 1 s covers states taken in at a read (``ReceivedState``)."""

MAX_STAMP_BACK_S: Final = 1.0
"""A newer seq with a stamp more than this older than the kept state's is ``replayed`` [s].

Within one sender process seq and wall clock both go forward, so a newer seq with a clearly
older stamp is a capture from an earlier process played back after the sender restarted with
seq 1; 1 s leaves room for a clock that is slewed or stepped back a little (a larger step is
resynchronised, ``RESYNC_AFTER_S``)."""

RESYNC_AFTER_S: Final = 1.0
"""How long a sender's states may all be dropped before the newest of them is kept [s].

The rules above judge each state against the one kept, so a kept state that is wrong (a forged
first message, or the last one before a restart or a clock step we did not recognise) would
otherwise lock the real sender out for good. When every state from a sender for this long
(and at least ``RESYNC_MIN_STATES`` of them) was dropped as ``stale_seq``, ``seq_jump`` or
``replayed``, and those states agree among themselves (each seq and stamp later than the one's
before, as far as one sender could have moved them: ``PeerBus`` rule 7), they are one live
sender's stream, and the bus follows it again. A sender whose states are kept never gets here,
so a forger or a replay cannot use this while the real sender is heard. 1 s is two digest
periods (agent_peers.py ``DIGEST_RATE_HZ``); a kept state unrefreshed goes stale before that
(``network.stale_after_s``, 0.5 s by default), so neighbours hover for the rest of the wait
rather than fly on a forged state."""

RESYNC_MIN_STATES: Final = 3
"""The fewest dropped states that can resynchronise a sender (``RESYNC_AFTER_S``): a sender
heard only by digest (2 Hz) sends 3 in 1 s, and two stray messages a second apart are no
stream."""

DROP_LOG_INTERVAL_S: Final = 5.0
"""At most one WARNING about dropped messages per sender in this many seconds."""

_MAX_LOG_BUCKETS: Final = 256

QUEUE_CAPACITY: Final = 8192
"""Samples a queued subscription holds between two reads (then the oldest go): 100 agents'
states at 20 Hz for four seconds (package-internal: a SharedSession's digest queue too)."""


@dataclass(frozen=True, slots=True)
class ReceivedState:
    """The newest state kept from one sender, with when it arrived."""

    state: AgentState
    """The decoded message."""
    received_monotonic_s: float
    """Our clock's ``monotonic_s()`` when we stored it [s]: on arrival for a state that wakes
    us, else at the first read after it arrived (so up to one read interval late)."""


class _DropLog:
    """Drops from one sender since its last WARNING, for rate-limited logging."""

    __slots__ = ("last_warning_s", "counts")

    def __init__(self) -> None:
        self.last_warning_s: float | None = None
        self.counts: dict[str, int] = {}


class _DroppedRun:
    """The states of one sender dropped since its last kept one, as far as they agree among
    themselves (``RESYNC_AFTER_S``); one per sender for the bus's life, reset in place."""

    __slots__ = ("count", "since_s", "last", "last_s")

    def __init__(self) -> None:
        self.count = 0
        """States in the run; 0: none since the last kept state."""
        self.since_s = 0.0
        """Our ``monotonic_s()`` when its first state arrived [s]."""
        self.last: AgentState | None = None
        """Its newest state (the one a resynchronisation keeps)."""
        self.last_s = 0.0
        """Our ``monotonic_s()`` when ``last`` arrived [s]."""


class PeerBus:
    """One Zenoh session for one agent (or a monitor): publish our state, keep the others'.

    An agent (``agent_id`` given) declares a publisher on ``state_key`` and a liveliness token
    on ``alive_key``. Anyone subscribed (``subscribe=True``, the default) keeps the newest
    state per sender and the set of live tokens. A monitor (``agent_id=None``) publishes
    nothing and declares no token.

    Use as a context manager; leaving it undeclares everything and closes the session, which
    removes our token at once for every peer::

        with PeerBus("demo", "uav-1", config=zenoh_config([ep], [], None), clock=clock) as bus:
            bus.publish(state)
            fresh = bus.neighbours(clock.monotonic_s(), stale_after_s=1.0)

    Messages from our own session never come back to us (the subscriber takes remote samples
    only); on a ``SharedSession`` the other buses' messages reach us in-process instead.

    Which state of a sender is kept. Each is judged against the one kept from that sender
    (its seq and stamp, messages.py), in this order:

    1. a stamp more than ``MAX_STAMP_AHEAD_S`` ahead of ``clock.wall_s()``: ``future_stamp``;
    2. the sender's first state, or its first since its liveliness token came back after going
       (a new session: a restarted agent counts from seq 1, and its clock may have stepped):
       kept whatever its seq, logged at INFO;
    3. a seq not above the kept one: ``stale_seq``;
    4. a seq more than ``MAX_SEQ_RATE_HZ * (t + 1 s)`` above it, ``t`` after it arrived:
       ``seq_jump``;
    5. a stamp more than ``MAX_STAMP_BACK_S`` before the kept one's: ``replayed``;
    6. anything else is kept;
    7. a state dropped by 3-5 is kept after all ("resynchronised", a WARNING naming both seqs)
       when it ends a run of such drops since the last kept state that spans
       ``RESYNC_AFTER_S`` and ``RESYNC_MIN_STATES`` states, each one's seq and stamp later than
       the one's before it, by no more than rules 4 and 5 allow for the time between them
       (``MAX_SEQ_RATE_HZ * (t + 1 s)`` seqs, ``t + MAX_STAMP_BACK_S`` seconds); a dropped
       state that does not continue the run starts a new one, except a copy of the kept state
       (same seq), which is ignored.

    Rules 1 and 3-5 bound what one message can do to the sender's kept state; rule 7 bounds
    what a wrong kept state can do to the sender: a forged first message, or the last state
    before a restart or clock step that rule 2 did not see (a token that never went), locks
    the sender out for about ``RESYNC_AFTER_S``. A forged or replayed message amid the real
    stream costs nothing: each real state kept ends the run, which is also why reordering
    never resynchronises. A plausible forgery (a seq a little ahead, a current stamp), or a
    replay of the last second before a restart, cannot be told from the sender and is kept,
    after which rule 7 recovers as above. Whoever can keep publishing under a vehicle's key
    (its credentials) can always speak for it, and each message that breaks the run puts rule
    7 off by up to ``RESYNC_AFTER_S``; keeping others off that key is access control's job
    (zenoh_security.py).

    Args:
        swarm: the swarm (mission) name, a key segment.
        agent_id: our agent id, or None for a monitor.
        config: the configuration of a session of our own (see ``zenoh_config``); or
        shared: a ``SharedSession`` to use instead (exactly one of the two).
        clock: where ``received_monotonic_s``, the drop-log rate limit and the rules above read
            time (the wall clock only for rule 1).
        subscribe: whether to receive states and liveliness (an agent that only publishes, or
            a test sender, may pass False).
        peers: if given, the only agent ids whose states and tokens are kept (the mission's
            vehicles); others are dropped as ``unknown_sender`` (tokens: ignored). Without it a
            peer inventing ids could grow the state table without bound.
        watch: None: every agent's full-rate states. Given (an agent): the full-rate states
            of these agents only (its graph neighbours), and every agent's digest. A monitor
            (``agent_id=None``) takes in what arrived at each read rather than on arrival,
            which is cheaper but cannot ``wake``; so do an agent's digests.

    Raises:
        BusConfigError: a bad swarm name or agent id, or the session could not be opened.
        TypeError: ``watch`` or ``peers`` is a string rather than a collection of ids, or
            not exactly one of ``config`` and ``shared`` is given.
    """

    def __init__(
        self,
        swarm: str,
        agent_id: str | None,
        *,
        config: zenoh.Config | None = None,
        clock: Clock,
        subscribe: bool = True,
        peers: Collection[str] | None = None,
        watch: Collection[str] | None = None,
        shared: SharedSession | None = None,
    ) -> None:
        self.swarm = swarm
        """The swarm name in every key."""
        self.agent_id = agent_id
        """Our agent id, or None for a monitor."""
        if (config is None) == (shared is None):
            raise TypeError("PeerBus takes exactly one of config= (a session of its own) and shared=")
        for name, ids in (("watch", watch), ("peers", peers)):
            if isinstance(ids, str):  # a lone id would be taken for a set of one-letter ids
                raise TypeError(f"PeerBus {name} must be a collection of agent ids; got the string {ids!r}")
        self._clock = clock
        self._lock = threading.Lock()
        self._states: dict[str, ReceivedState] = {}
        self._alive: set[str] = set()
        # Per sender with a kept state (so bounded like _states): its dropped run (rule 7), and
        # whether its token went (_gone) and came back (_reborn: take its next state, rule 2).
        self._runs: dict[str, _DroppedRun] = {}
        self._gone: set[str] = set()
        self._reborn: set[str] = set()
        self._dropped: dict[str, int] = dict.fromkeys(DROP_REASONS, 0)
        self._received = 0
        self._drop_logs: dict[str, _DropLog] = {}
        self._senders_by_key: dict[str, str | None] = {}
        self._digest_senders_by_key: dict[str, str | None] = {}
        self._watch = frozenset(watch) if watch is not None else None
        self._peers = frozenset(peers) if peers is not None else None
        self._wake_on: frozenset[str] = frozenset()
        self._on_news: Callable[[], bool] | None = None
        self.wake = threading.Event()
        """Set from Zenoh's thread on news from a ``wake_on`` sender; the reader clears it."""
        self._closed = False
        self._log = logging.LoggerAdapter(log, {"agent": agent_id or "monitor"})

        # Validate every key before opening anything, so a bad name leaks no session.
        if watch is None:
            state_selectors = [state_selector(swarm)]
        else:
            state_selectors = [state_key(swarm, vid) for vid in sorted(set(watch))]
        liveliness_selector = alive_selector(swarm)
        own_state_key = state_key(swarm, agent_id) if agent_id is not None else None
        own_digest_key = digest_key(swarm, agent_id) if agent_id is not None else None
        own_alive_key = alive_key(swarm, agent_id) if agent_id is not None else None
        # On a SharedSession the session takes every agent's digests in once, for all its buses.
        watched_digests = digest_selector(swarm) if watch is not None and shared is None else None
        if shared is not None and shared.swarm != swarm:
            raise BusConfigError(
                f"PeerBus of swarm {swarm!r} on the SharedSession of swarm {shared.swarm!r}"
            )

        self._shared = shared
        if shared is not None:
            self._session = shared.session
        else:
            assert config is not None
            self._session = open_session(config, f"agent {agent_id!r}" if agent_id else "monitor")
        self._subscribed = subscribe
        self._publisher: zenoh.Publisher | None = None
        self._digest_publisher: zenoh.Publisher | None = None
        self._token: zenoh.LivelinessToken | None = None
        self._subscribers: list[zenoh.Subscriber[Any]] = []
        self._queued: list[tuple[zenoh.Subscriber[Any], Callable[[zenoh.Sample], None]]] = []
        try:
            if subscribe:
                # States that may wake us (an agent's) arrive by callback; the rest (a
                # monitor's, an agent's digests) wait in a queue for our next read.
                for selector in state_selectors:
                    self._subscribe(selector, self._on_state, queued=agent_id is None)
                if watched_digests is not None:
                    self._subscribe(watched_digests, self._on_digest, queued=True)
                # history=True: tokens declared before we joined are reported as PUTs.
                self._subscribers.append(self._session.liveliness().declare_subscriber(
                    liveliness_selector, self._on_alive, history=True
                ))
            if own_state_key is not None and own_digest_key is not None and own_alive_key is not None:
                # DROP, not BLOCK: a slow link must never stall the control loop, and the next
                # tick's state supersedes a dropped one anyway. express: no batching delay.
                # BEST_EFFORT: a lost state is never re-sent (the next one is newer); Zenoh
                # carries it on a best-effort link (udp/...?rel=0) when there is one, else on
                # the reliable one.
                self._publisher = self._session.declare_publisher(
                    own_state_key,
                    encoding=zenoh.Encoding.APPLICATION_JSON,
                    congestion_control=zenoh.CongestionControl.DROP,
                    express=True,
                    reliability=zenoh.Reliability.BEST_EFFORT,
                )
                self._digest_publisher = self._session.declare_publisher(
                    own_digest_key,
                    encoding=zenoh.Encoding.APPLICATION_JSON,
                    congestion_control=zenoh.CongestionControl.DROP,
                    reliability=zenoh.Reliability.BEST_EFFORT,
                )
                self._token = self._session.liveliness().declare_token(own_alive_key)
        except zenoh.ZError as exc:
            self.close()
            raise BusConfigError(
                f"cannot declare on the zenoh session of swarm {swarm!r}: {zerror_text(exc)}"
            ) from exc
        if shared is not None:
            shared.attach(self)
        self._log.debug("peer bus open: swarm %r, zid %s", swarm, self._session.zid())

    def _subscribe(self, selector: str, handle: Callable[[zenoh.Sample], None], *, queued: bool) -> None:
        """Declare a subscriber to others' samples (ours would come straight back) that ``handle``s
        each sample on arrival or, if ``queued``, at the start of our next read.

        Queued samples cost nothing until then: Zenoh keeps them in a ring (the oldest go
        first if it fills), and one read takes them all in while the reading thread is
        already awake. A callback per sample instead wakes a Python thread for each, which
        for every agent's digests is O(swarm) wake-ups a second in every agent.
        """
        subscriber: zenoh.Subscriber[Any]
        if queued:
            subscriber = self._session.declare_subscriber(
                selector, zenoh.handlers.RingChannel(QUEUE_CAPACITY), allowed_origin=zenoh.Locality.REMOTE
            )
            self._queued.append((subscriber, handle))
        else:
            subscriber = self._session.declare_subscriber(
                selector, handle, allowed_origin=zenoh.Locality.REMOTE
            )
        self._subscribers.append(subscriber)

    def _take_queued(self) -> None:
        """Handle every sample waiting in the queued subscriptions (called by each read)."""
        if self._closed:
            return
        if self._shared is not None and self._watch is not None and self._subscribed:
            self._shared.take_digests()
        for subscriber, handle in self._queued:
            for _ in range(QUEUE_CAPACITY):  # bounded: a flood must not hold the reader
                sample = subscriber.try_recv()
                if sample is None:
                    break
                handle(sample)

    # -- context manager and lifetime --

    def __enter__(self) -> PeerBus:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        """True after ``close()``."""
        return self._closed

    @property
    def session(self) -> zenoh.Session:
        """The underlying session, ours or the SharedSession's (for diagnostics such as
        ``session.info``; do not close it)."""
        return self._session

    def close(self) -> None:
        """Undeclare the token, subscribers and publisher, then close the session. Idempotent.

        Never raises for Zenoh's sake: on a lossy or cut network Zenoh's close can time out
        (``ZError: close operation timed out!``), and a vehicle that landed fine must not
        report a failure for it. Such errors are logged as warnings (``close_quietly``)."""
        if self._closed:
            return
        self._closed = True
        # The token first: peers should see us leave before our data stops.
        steps: list[tuple[Callable[[], object], str]] = []
        if self._token is not None:
            steps.append((self._token.undeclare, "undeclaring our liveliness token"))
        steps += [(subscriber.undeclare, "undeclaring a subscriber") for subscriber in self._subscribers]
        steps += [(publisher.undeclare, "undeclaring a publisher")
                  for publisher in (self._publisher, self._digest_publisher) if publisher is not None]
        if self._shared is None:  # else the session is the SharedSession's to close
            steps.append((self._session.close, "closing the zenoh session"))
        close_quietly("closing the peer bus", steps, self._log)
        if self._shared is not None:
            self._shared.detach(self)
        self._log.debug("peer bus closed")

    # -- sending --

    def publish(self, state: AgentState, *, digest: bool = False) -> None:
        """Send our state on ``state_key(swarm, agent_id)`` (and ``digest_key`` if ``digest``).

        Args:
            state: our state; ``state.sender`` must be our agent id.
            digest: also send it to those who hear us only at the digest rate (an agent does
                this every few ticks).

        Raises:
            RuntimeError: this bus is a monitor or is closed.
            ValueError: ``state.sender`` is not our id, or the state breaks a wire rule.
        """
        if self._publisher is None or self._closed:
            raise RuntimeError(
                "this PeerBus cannot publish: it is "
                + ("closed" if self._closed else "a monitor (agent_id=None)")
            )
        if state.sender != self.agent_id:
            raise ValueError(
                f"state.sender must be this bus's agent id {self.agent_id!r}; got {state.sender!r}"
            )
        payload = encode_state(state)
        self._publisher.put(payload)
        if digest and self._digest_publisher is not None:
            self._digest_publisher.put(payload)
        if self._shared is not None:
            self._shared.deliver(self, state, digest)

    def wake_on(self, senders: Collection[str]) -> None:
        """Set ``wake`` on news from these senders: a newer state kept, or their token coming or
        going. An agent names its graph neighbours, so it can step the moment they move.

        Raises:
            RuntimeError: this bus is a monitor, which takes states in only when read.
        """
        if self.agent_id is None:
            raise RuntimeError("a monitor PeerBus cannot wake on news: it reads states only when asked")
        self._wake_on = frozenset(senders)

    def act_on_news(self, handler: Callable[[], bool] | None) -> None:
        """Have Zenoh's callback thread call ``handler()`` right after it kept a newer state from
        a ``wake_on`` sender, instead of setting ``wake`` for another thread to act on it.

        This spares the news a thread wake-up (tens to hundreds of microseconds on a loaded
        machine). ``handler`` returns False when it cannot act now (the reader is busy): then
        ``wake`` is set as without a handler. States handed over in-process by a SharedSession
        only set ``wake``: the publishing agent's thread must not do another agent's work.
        ``handler`` must not raise; None removes it.
        """
        self._on_news = handler

    # -- reading --

    def snapshot(self) -> dict[str, ReceivedState]:
        """A copy of the newest state kept per sender (stale ones included)."""
        self._take_queued()
        with self._lock:
            return dict(self._states)

    def states(self, senders: Sequence[str]) -> dict[str, ReceivedState]:
        """The newest state kept of each of ``senders`` that has one: ``snapshot``, narrowed, and
        without taking in queued samples first (a reaction reads this, and must not pay for
        the digests that arrived since the last tick; the tick's ``snapshot`` does)."""
        with self._lock:
            states = self._states
            return {vid: states[vid] for vid in senders if vid in states}

    def alive_ids(self) -> frozenset[str]:
        """Agent ids whose liveliness token is present (ours included, once declared)."""
        with self._lock:
            return frozenset(self._alive)

    def is_fresh(self, sender: str, now_s: float, stale_after_s: float) -> bool:
        """Whether ``sender`` counts as a live neighbour at ``now_s``.

        Fresh means both: its last state arrived at most ``stale_after_s`` before ``now_s``,
        and its liveliness token is present (a token's DELETE makes it stale at once, without
        waiting for the age to run out).

        Args:
            sender: the agent id.
            now_s: the current time on this bus's clock (``clock.monotonic_s()``) [s].
            stale_after_s: the mission's ``network.stale_after_s`` [s].
        """
        self._take_queued()
        with self._lock:
            received = self._states.get(sender)
            return (
                received is not None
                and sender in self._alive
                and now_s - received.received_monotonic_s <= stale_after_s
            )

    def neighbours(self, now_s: float, stale_after_s: float) -> dict[str, AgentState]:
        """The states of every fresh sender other than us (see ``is_fresh``).

        Args:
            now_s: the current time on this bus's clock [s].
            stale_after_s: the mission's ``network.stale_after_s`` [s].
        """
        self._take_queued()
        with self._lock:
            return {
                sender: received.state
                for sender, received in self._states.items()
                if sender != self.agent_id
                and sender in self._alive
                and now_s - received.received_monotonic_s <= stale_after_s
            }

    @property
    def dropped(self) -> dict[str, int]:
        """A copy of the drop counters: every key of ``DROP_REASONS``, zero or more."""
        self._take_queued()
        with self._lock:
            return dict(self._dropped)

    @property
    def received(self) -> int:
        """States accepted so far (stored in the snapshot)."""
        self._take_queued()
        with self._lock:
            return self._received

    # -- SharedSession's side (package-internal: shared_session.py calls these, nothing else) --

    @property
    def hears_digests(self) -> bool:
        """Whether this bus takes in the digests of the agents it does not ``watch``: it
        subscribes, and watches only some agents (an agent's bus). On a SharedSession the
        session reads the digests once for all such buses (``SharedSession.take_digests``)."""
        return self._subscribed and self._watch is not None

    def admit(self, sender: str, leaf: str, key: str) -> bool:
        """Whether a ``leaf`` sample from ``sender``, read on this bus's behalf, is for this bus
        (a bad one is counted as dropped; ``key`` names where it came from, for the log)."""
        return self._admit(sender, leaf, key)

    def count_drop(self, reason: str, sender: str | None, detail: str) -> None:
        """Count one sample dropped on this bus's behalf under ``reason`` (``DROP_REASONS``), and
        log it at most once per sender per ``DROP_LOG_INTERVAL_S``, as this bus would have."""
        self._drop(reason, sender, detail)

    def keep(self, state: AgentState) -> None:
        """Store a state decoded on this bus's behalf if the rules in the class docstring keep
        it, and set ``wake`` if it is news from a ``wake_on`` sender (never ``act_on_news``:
        that is for Zenoh's own callback thread)."""
        self._keep(state)

    def hand_over(self, state: AgentState, digest: bool) -> None:
        """Take what Zenoh would have brought this bus when another bus of its SharedSession
        published ``state`` (with its digest if ``digest``): nothing if this bus does not
        subscribe; the state if it hears that sender at the full rate; else the digest, if any."""
        if not self._subscribed:
            return
        if self._watch is None or state.sender in self._watch:
            self._take_local(state, "state")
        elif digest:
            self._take_local(state, "digest")

    # -- sample handlers (Zenoh's threads, or a reader's for queued samples; must never raise) --

    def _on_state(self, sample: zenoh.Sample) -> None:
        # An agent's states arrive by callback, on Zenoh's thread; a monitor's are queued.
        self._on_sample(sample, "state", self._senders_by_key, from_zenoh=self.agent_id is not None)

    def _on_digest(self, sample: zenoh.Sample) -> None:
        self._on_sample(sample, "digest", self._digest_senders_by_key)

    def _on_sample(self, sample: zenoh.Sample, leaf: str, senders_by_key: dict[str, str | None],
                   *, from_zenoh: bool = False) -> None:
        sender: str | None = None
        try:
            key = str(sample.key_expr)
            sender = cached_sender(key, leaf, senders_by_key)
            if sender is None:
                self._drop("bad_key", None, f"sample on {key!r}: not a valid agent {leaf} key")
                return
            if not self._admit(sender, leaf, key):
                return
            try:
                state = decode_state(sample.payload.to_bytes(), key_sender=sender)
            except StateMessageError as exc:
                self._drop(exc.reason, sender, str(exc))
                return
            self._keep(state, from_zenoh=from_zenoh)
        except Exception:  # noqa: BLE001  # a callback that raises is lost inside Zenoh
            self._drop("internal", sender, "unexpected error in the state callback")
            self._log.exception("unexpected error handling a state sample from %r", sender)

    def _admit(self, sender: str, leaf: str, key: str) -> bool:
        """Whether a ``leaf`` sample from ``sender`` is for us (a bad one is counted as dropped;
        ``key`` names where it came from, for the log)."""
        if leaf == "digest" and self._watch is not None and sender in self._watch:
            return False  # a copy of a state we take at the full rate
        if sender == self.agent_id:
            self._drop("own_id", sender, f"another session publishes under our id on {key!r}")
            return False
        if self._peers is not None and sender not in self._peers:
            self._drop("unknown_sender", sender, f"{sender!r} is not one of this bus's peers")
            return False
        return True

    def _take_local(self, state: AgentState, leaf: str) -> None:
        """A state from another bus of our SharedSession, handed over in-process (so already
        valid, and never under our own id)."""
        if self._admit(state.sender, leaf, "an in-process hand-over"):
            self._keep(state)

    def _keep(self, state: AgentState, *, from_zenoh: bool = False) -> None:
        """Store ``state`` if the rules in the class docstring keep it; wake if we should
        (``from_zenoh``: on Zenoh's callback thread, where ``act_on_news`` may act at once)."""
        sender, seq, stamp_s = state.sender, state.seq, state.stamp_s
        now_s = self._clock.monotonic_s()
        ahead_s = stamp_s - self._clock.wall_s()
        if ahead_s > MAX_STAMP_AHEAD_S:  # rule 1: not even rule 2 or 7 may keep it
            self._drop("future_stamp", sender,
                       f"stamp {stamp_s:.3f} is {ahead_s:.1f} s ahead of our wall clock (more "
                       f"than MAX_STAMP_AHEAD_S = {MAX_STAMP_AHEAD_S:g} s)")
            return
        verdict = "newer"  # or "restarted" (rule 2), or why it is dropped (3-5)
        resync = False
        run_count, run_s = 0, 0.0
        with self._lock:
            kept = self._states.get(sender)
            if kept is None:
                keep = True
            else:
                old = kept.state
                if sender in self._reborn:
                    self._reborn.discard(sender)
                    verdict = "restarted"
                elif seq <= old.seq:
                    verdict = "stale_seq"
                elif seq - old.seq > MAX_SEQ_RATE_HZ * (now_s - kept.received_monotonic_s + 1.0):
                    verdict = "seq_jump"
                elif stamp_s < old.stamp_s - MAX_STAMP_BACK_S:
                    verdict = "replayed"
                keep = verdict == "newer" or verdict == "restarted"
                run = self._runs.get(sender)
                # A copy of the kept state (seq equal) is neither for nor against it: a forger
                # repeating its one message must not hold the real sender's run back.
                if not keep and seq != old.seq:
                    if run is None:
                        run = self._runs[sender] = _DroppedRun()
                    last = run.last
                    # One sender's next state: its seq and its clock went on, but no further
                    # than rules 4 and 5 allow since the one before, so that a forger's one
                    # message (seq 2**52, a stamp ahead) cannot pass for it.
                    since_last_s = now_s - run.last_s
                    if (run.count and last is not None and seq > last.seq
                            and seq - last.seq <= MAX_SEQ_RATE_HZ * (since_last_s + 1.0)
                            and last.stamp_s <= stamp_s
                            <= last.stamp_s + since_last_s + MAX_STAMP_BACK_S):
                        run.count += 1
                    else:
                        # Starting afresh on anything that does not fit keeps one stray message
                        # (a forger's, or a reordered one) from holding the run back for longer
                        # than one RESYNC_AFTER_S.
                        run.count, run.since_s = 1, now_s
                    run.last, run.last_s = state, now_s
                    run_count, run_s = run.count, now_s - run.since_s
                    keep = resync = run_count >= RESYNC_MIN_STATES and run_s >= RESYNC_AFTER_S
                if keep and run is not None:
                    run.count = 0
            if keep:
                self._states[sender] = ReceivedState(state, now_s)
                self._received += 1
        if keep and sender in self._wake_on:
            handler = self._on_news
            if handler is None or not from_zenoh or not handler():
                self.wake.set()
        if kept is None or verdict == "newer":
            return
        old = kept.state
        if resync:
            self._log.warning(
                "neighbour %r resynchronised: kept its seq %d (stamp %.3f) in place of seq %d "
                "(stamp %.3f) after dropping %d of its states over %.1f s, each following on the "
                "one before (the last as %s); the replaced state was forged, or the sender "
                "restarted or stepped its clock", sender, seq, stamp_s, old.seq, old.stamp_s,
                run_count, run_s, verdict)
        elif verdict == "restarted":
            self._log.info("neighbour %r restarted (its liveliness token came back): following its "
                           "seq %d in place of %d", sender, seq, old.seq)
        elif verdict == "stale_seq":
            self._drop(verdict, sender, f"seq {seq} is not newer than {old.seq}")
        elif verdict == "seq_jump":
            elapsed_s = now_s - kept.received_monotonic_s
            self._drop(verdict, sender,
                       f"seq {seq} is {seq - old.seq} past the kept {old.seq}, more than the "
                       f"{MAX_SEQ_RATE_HZ * (elapsed_s + 1.0):.0f} a sender can count "
                       f"{elapsed_s:.1f} s after it (MAX_SEQ_RATE_HZ = {MAX_SEQ_RATE_HZ:g}/s, "
                       f"plus 1 s)")
        else:
            self._drop(verdict, sender,
                       f"seq {seq} is newer than the kept {old.seq} but its stamp {stamp_s:.3f} is "
                       f"{old.stamp_s - stamp_s:.1f} s older than that one's (more than "
                       f"MAX_STAMP_BACK_S = {MAX_STAMP_BACK_S:g} s): a replay from before a "
                       f"restart?")

    def _on_alive(self, sample: zenoh.Sample) -> None:
        try:
            key = str(sample.key_expr)
            agent = sender_from_alive_key(key)
            if agent is None:
                self._drop("bad_key", None, f"liveliness token {key!r}: not a valid agent key")
                return
            if self._peers is not None and agent not in self._peers and agent != self.agent_id:
                return  # not ours to track; its states are dropped as unknown_sender
            joined = sample.kind == zenoh.SampleKind.PUT
            reborn = False
            with self._lock:
                changed = (agent in self._alive) != joined
                if joined:
                    self._alive.add(agent)
                    # Zenoh reports a key's token once per coming and going, so a PUT after a
                    # DELETE is a new session: its seq starts over (rule 2 of the class docstring).
                    if agent in self._gone:
                        self._gone.discard(agent)
                        reborn = agent in self._states
                        if reborn:
                            self._reborn.add(agent)
                else:
                    self._alive.discard(agent)
                    if agent != self.agent_id:
                        self._gone.add(agent)
            if changed and agent in self._wake_on:
                self.wake.set()
            if reborn:
                self._log.info("neighbour %r joined again: a new session, whose next state is "
                               "followed whatever its seq", agent)
            elif changed and agent != self.agent_id:
                self._log.info("neighbour %r %s", agent, "joined" if joined else "left")
        except Exception:  # noqa: BLE001  # a callback that raises is lost inside Zenoh
            self._drop("internal", None, "unexpected error in the liveliness callback")
            self._log.exception("unexpected error handling a liveliness sample")

    def _drop(self, reason: str, sender: str | None, detail: str) -> None:
        """Count one dropped sample and log it, at most once per sender per interval."""
        now_s = self._clock.monotonic_s()
        bucket_name = sender if sender is not None else "?"
        with self._lock:
            self._dropped[reason] = self._dropped.get(reason, 0) + 1
            bucket = self._drop_logs.get(bucket_name)
            if bucket is None:
                # A hostile peer inventing ids must not grow this without bound.
                if len(self._drop_logs) >= _MAX_LOG_BUCKETS:
                    bucket_name = "*"
                bucket = self._drop_logs.setdefault(bucket_name, _DropLog())
            bucket.counts[reason] = bucket.counts.get(reason, 0) + 1
            due = (
                bucket.last_warning_s is None
                or now_s - bucket.last_warning_s >= DROP_LOG_INTERVAL_S
            )
            if not due:
                return
            counts = bucket.counts
            bucket.counts = {}
            bucket.last_warning_s = now_s
        total = sum(counts.values())
        summary = ", ".join(f"{name}: {n}" for name, n in sorted(counts.items()))
        self._log.warning(
            "dropped %d message(s) from %s (%s); latest: %s",
            total,
            repr(sender) if sender is not None else "an unknown sender",
            summary,
            detail,
        )
