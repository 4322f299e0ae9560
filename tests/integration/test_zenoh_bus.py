"""PeerBus between real Zenoh sessions on loopback TCP, multicast scouting off.

Every session is opened through the ``net`` fixture, which closes all of them at teardown even
when a test fails. Every wait is a bounded ``wait_until``: discovery and declarations propagate
asynchronously, so senders publish repeatedly until the receiver has what the test needs, and
timeouts are generous for a loaded 2-core CI machine (no timing is asserted).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import threading
import time
from collections.abc import Callable, Collection, Iterator

import pytest
import zenoh

from swarmlink.clock import Clock, ManualClock, MonotonicClock
from swarmlink.messages import AgentState, encode_state
from swarmlink.transport.zenoh_bus import (
    DROP_REASONS,
    BusConfigError,
    PeerBus,
    Router,
    SharedSession,
    alive_key,
    digest_key,
    state_key,
    zenoh_config,
)
from ports import free_tcp_port  # tests/ is on sys.path (tests/conftest.py)
from waiting import wait_until

SWARM = "itest"
TIMEOUT_S = 15.0
LOOPBACK_ANY_PORT = "tcp/127.0.0.1:0"


def state_of(sender: str, seq: int, **changes: object) -> AgentState:
    base = AgentState(
        sender=sender, seq=seq, stamp_s=time.time(), phase="formation",
        pos_ned_m=(float(seq), 1.0, -5.0), vel_ned_m_s=(0.5, 0.0, 0.0), yaw_rad=0.25,
        v_share=0.5, degraded=False,
    )
    return dataclasses.replace(base, **changes)


class Sender:
    """Publishes a fresh state (next seq) for one agent each time it is called.

    The bus publishes with Zenoh's DROP congestion policy, so a state in a burst may be lost
    (the next tick supersedes it); tests therefore keep sending until the receiver has what
    they need, and look sent states up in ``sent`` by seq.
    """

    def __init__(self, bus: PeerBus) -> None:
        assert bus.agent_id is not None
        self.bus = bus
        self.seq = 0
        self.sent: dict[int, AgentState] = {}
        self.digest_seqs: set[int] = set()
        """The seqs published with ``digest=True`` (also on the digest key)."""

    def __call__(self, *, digest: bool = False, **changes: object) -> AgentState:
        self.seq += 1
        state = state_of(self.bus.agent_id or "", self.seq, **changes)
        self.bus.publish(state, digest=digest)
        self.sent[self.seq] = state
        if digest:
            self.digest_seqs.add(self.seq)
        return state


class Net:
    """Opens sessions on one loopback swarm and remembers them for teardown."""

    def __init__(self) -> None:
        self.closers: list[Callable[[], None]] = []
        self.endpoint = ""

    def hub(self, agent_id: str | None = "hub", **kwargs: object) -> PeerBus:
        """The first bus: listens on a free port, which becomes ``self.endpoint``."""
        for _ in range(5):
            endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
            try:
                bus = self._bus(agent_id, zenoh_config([], [endpoint], None), **kwargs)
            except BusConfigError as exc:
                if "Address already in use" in str(exc):
                    continue  # someone took the port between our probe and Zenoh's bind
                raise
            self.endpoint = endpoint
            return bus
        pytest.fail("no free loopback port after 5 tries")

    def bus(self, agent_id: str | None, *, connect: str | None = None, mode: str | None = None,
            **kwargs: object) -> PeerBus:
        """A bus that connects to ``connect`` (default: the hub) and listens on loopback only."""
        target = connect or self.endpoint
        assert target, "open the hub first"
        listen = [] if mode == "client" else [LOOPBACK_ANY_PORT]
        return self._bus(agent_id, zenoh_config([target], listen, None, mode=mode), **kwargs)

    def raw_session(self, *, connect: str | None = None) -> zenoh.Session:
        """A plain Zenoh session, as a hostile or buggy peer would have."""
        session = zenoh.open(zenoh_config([connect or self.endpoint], [LOOPBACK_ANY_PORT], None))
        self.closers.append(session.close)
        return session

    def router(self) -> Router:
        router = Router(LOOPBACK_ANY_PORT)
        self.closers.append(router.close)
        return router

    def shared(self) -> SharedSession:
        """A session for several buses, joined to the hub (closed after its buses)."""
        assert self.endpoint, "open the hub first"
        shared = SharedSession(zenoh_config([self.endpoint], [LOOPBACK_ANY_PORT], None), swarm=SWARM)
        self.closers.append(shared.close)
        return shared

    def on(self, shared: SharedSession, agent_id: str | None, *, clock: Clock | None = None,
           watch: Collection[str] | None = None, peers: set[str] | None = None) -> PeerBus:
        """A bus on ``shared`` rather than a session of its own."""
        bus = PeerBus(SWARM, agent_id, shared=shared, clock=clock or MonotonicClock(),
                      watch=watch, peers=peers)
        self.closers.append(bus.close)
        return bus

    def _bus(self, agent_id: str | None, config: zenoh.Config, *, clock: Clock | None = None,
             subscribe: bool = True, peers: set[str] | None = None,
             watch: Collection[str] | None = None) -> PeerBus:
        bus = PeerBus(SWARM, agent_id, config=config, clock=clock or MonotonicClock(),
                      subscribe=subscribe, peers=peers, watch=watch)
        self.closers.append(bus.close)
        return bus

    def close_all(self) -> None:
        errors = []
        for close in reversed(self.closers):
            try:
                close()
            except Exception as exc:  # keep closing the rest; report at the end
                errors.append(exc)
        self.closers.clear()
        assert not errors, errors


@pytest.fixture
def net() -> Iterator[Net]:
    network = Net()
    try:
        yield network
    finally:
        network.close_all()


def test_agents_receive_each_others_states_and_a_monitor_sees_everyone(net: Net):
    a = net.hub("a")
    b = net.bus("b")
    c = net.bus("c")
    monitor = net.bus(None)
    senders = {bus.agent_id: Sender(bus) for bus in (a, b, c)}
    expected_everywhere = {"a", "b", "c"}

    def all_received() -> bool:
        for send in senders.values():
            send()
        return (
            set(a.snapshot()) == {"b", "c"}
            and set(b.snapshot()) == {"a", "c"}
            and set(c.snapshot()) == {"a", "b"}
            and set(monitor.snapshot()) == expected_everywhere
        )

    wait_until(all_received, TIMEOUT_S, what="every agent has the other two states, the monitor all three")

    send_b = senders["b"]
    wait_until(lambda: send_b(phase="takeoff", degraded=True)
               and monitor.snapshot()["b"].state.phase == "takeoff", TIMEOUT_S, what="monitor has b's takeoff")
    kept = monitor.snapshot()["b"].state
    assert kept == send_b.sent[kept.seq]
    assert kept.degraded
    assert "a" not in a.snapshot(), "our own publications never come back to us"
    assert sum(a.dropped.values()) == 0
    assert sum(monitor.dropped.values()) == 0


def test_a_late_monitor_sees_existing_tokens_and_a_closed_session_disappears(net: Net):
    a = net.hub("a")
    b = net.bus("b")
    wait_until(lambda: a.alive_ids() >= {"a", "b"}, TIMEOUT_S, what="a sees both tokens")

    monitor = net.bus(None)  # joins after both tokens exist: liveliness history reports them
    wait_until(lambda: monitor.alive_ids() == {"a", "b"}, TIMEOUT_S, what="monitor sees a and b alive")
    send_b = Sender(b)
    wait_until(lambda: send_b() and "b" in monitor.snapshot(), TIMEOUT_S, what="monitor gets b's state")
    now_s = MonotonicClock().monotonic_s()
    assert monitor.is_fresh("b", now_s, stale_after_s=60.0)

    b.close()
    wait_until(lambda: "b" not in monitor.alive_ids(), TIMEOUT_S, what="b's token gone after b closed")
    wait_until(lambda: "b" not in a.alive_ids(), TIMEOUT_S, what="a also sees b leave")
    # The last state is kept, but without a token b is stale however recent that state is.
    assert "b" in monitor.snapshot()
    assert not monitor.is_fresh("b", MonotonicClock().monotonic_s(), stale_after_s=60.0)
    assert "b" not in a.neighbours(MonotonicClock().monotonic_s(), stale_after_s=60.0)
    assert monitor.alive_ids() == {"a"}


def test_a_neighbour_goes_stale_when_its_last_state_is_older_than_stale_after(net: Net):
    # Its wall clock stands a minute ahead of the senders' real stamps, which the bus would
    # otherwise drop as from the future (MAX_STAMP_AHEAD_S) once real time passed it.
    clock = ManualClock(start_monotonic_s=100.0, start_wall_s=time.time() + 60.0)
    a = net.hub("a", clock=clock)
    b = net.bus("b")
    send_b = Sender(b)
    wait_until(lambda: send_b() and a.is_fresh("b", 100.0, 1.0), TIMEOUT_S, what="a has a fresh state of b")
    assert a.snapshot()["b"].received_monotonic_s == 100.0  # stamped with the injected clock

    assert a.is_fresh("b", now_s=101.0, stale_after_s=1.0)  # exactly stale_after_s: still fresh
    assert not a.is_fresh("b", now_s=101.001, stale_after_s=1.0)
    assert set(a.neighbours(100.5, 1.0)) == {"b"}
    assert a.neighbours(102.0, 1.0) == {}
    assert not a.is_fresh("nobody", 100.0, 1.0)

    clock.advance(5.0)
    wait_until(lambda: send_b() and a.snapshot()["b"].received_monotonic_s == 105.0, TIMEOUT_S,
               what="a new state of b is stamped at the new time")
    assert a.is_fresh("b", now_s=105.5, stale_after_s=1.0)


def test_bad_messages_are_dropped_and_counted_while_good_ones_keep_flowing(
    net: Net, caplog: pytest.LogCaptureFixture
):
    caplog.set_level(logging.WARNING, logger="swarmlink.transport.zenoh_bus")
    # Frozen: the drop-log rate limit is exact. Its wall clock stands a minute ahead of the
    # senders' real stamps, which the bus would otherwise drop as from the future.
    clock = ManualClock(start_wall_s=time.time() + 60.0)
    a = net.hub("a", clock=clock)
    b = net.bus("b", subscribe=False)
    send_b = Sender(b)
    wait_until(lambda: send_b() and "b" in a.snapshot(), TIMEOUT_S, what="a receives b")

    attacker = net.raw_session()
    # BLOCK: a burst of puts right after a link comes up can overflow Zenoh's queue under the
    # default DROP policy, and this test counts every hostile message exactly.
    block = zenoh.CongestionControl.BLOCK
    on_b = attacker.declare_publisher(state_key(SWARM, "b"), congestion_control=block)
    on_a = attacker.declare_publisher(state_key(SWARM, "a"), congestion_control=block)
    on_bad_key = attacker.declare_publisher(
        f"swarmlink/{SWARM}/agent/not.an.id/state", congestion_control=block
    )
    for publisher in (on_b, on_a, on_bad_key):
        wait_until(lambda: publisher.matching_status.matching, TIMEOUT_S, what=f"{publisher.key_expr} reaches a")

    valid = json.loads(encode_state(state_of("b", 1)))
    hostile = {
        "decode": [b"\xff\xfe", b"{not json", b"[]"],
        "version": [json.dumps({**valid, "v": 2}).encode()],
        "nonfinite": [json.dumps({**valid, "p": [0.0, math.nan, 0.0]}).encode()],
        "schema": [json.dumps({**valid, "p": [1.0, 2.0]}).encode()],
        "spoofed": [encode_state(state_of("c", 10**6))],  # c's message on b's key
        "stale_seq": [encode_state(state_of("b", 1, stamp_s=0.0))],  # an old replay
    }
    before = a.received
    for payloads in hostile.values():
        for payload in payloads:
            on_b.put(payload)
            send_b()  # good messages interleaved with the bad
    on_a.put(encode_state(state_of("a", 5)))  # someone else claims to be us
    on_bad_key.put(b"{}")

    expected = {reason: len(payloads) for reason, payloads in hostile.items()}
    expected.update(own_id=1, bad_key=1)
    wait_until(lambda: all(a.dropped[r] >= n for r, n in expected.items()), TIMEOUT_S,
               what=f"drop counters reach {expected}; now {a.dropped}")
    mark = send_b.seq
    wait_until(lambda: send_b() and a.snapshot()["b"].state.seq > mark, TIMEOUT_S,
               what="b's states keep arriving after the attack")

    dropped = a.dropped
    assert set(dropped) == set(DROP_REASONS)
    assert {r: dropped[r] for r in expected} == expected
    assert dropped["internal"] == 0
    assert a.received > before  # good messages interleaved with the attack were kept
    assert set(a.snapshot()) == {"b"}, "no state for the spoofed or bad-key senders"

    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    about_b = [m for m in warnings if "from 'b'" in m]
    assert len(about_b) == 1, warnings  # rate-limited: one per sender per 5 s
    assert "dropped 1 message(s) from 'b' (decode: 1); latest: state message: must be UTF-8" in about_b[0]
    assert any("from 'a' (own_id: 1)" in m for m in warnings)
    assert any("from an unknown sender (bad_key: 1)" in m for m in warnings)

    clock.advance(5.0)  # the next drop from b is due a WARNING, with what piled up meanwhile
    on_b.put(b"again")
    wait_until(lambda: a.dropped["decode"] == 4, TIMEOUT_S, what="the fourth decode drop")
    wait_until(lambda: len([r for r in caplog.records if "from 'b'" in r.getMessage()]) == 2, TIMEOUT_S,
               what="a second warning about b")
    second = [r.getMessage() for r in caplog.records if "from 'b'" in r.getMessage()][-1]
    # b's 8 hostile messages plus "again", less the one already reported in the first warning.
    assert second.startswith("dropped 8 message(s) from 'b' (decode: 3, nonfinite: 1, schema: 1, "
                             "spoofed: 1, stale_seq: 1, version: 1); latest: state message: must be JSON")


def test_only_the_given_peers_are_kept_when_a_peer_list_is_given(net: Net):
    a = net.hub("a", peers={"b"})
    b, stranger = net.bus("b", subscribe=False), net.bus("zz", subscribe=False)
    send_b, send_stranger = Sender(b), Sender(stranger)
    wait_until(lambda: send_b() and send_stranger() and "b" in a.snapshot()
               and a.dropped["unknown_sender"] > 0, TIMEOUT_S, what="b kept and the stranger dropped")
    wait_until(lambda: "b" in a.alive_ids(), TIMEOUT_S, what="b's token tracked")
    assert set(a.snapshot()) == {"b"}
    assert a.alive_ids() <= {"a", "b"}


def test_a_restarted_sender_is_accepted_although_its_seq_starts_over(net: Net):
    a = net.hub("a")
    first = Sender(net.bus("b", subscribe=False))
    first.seq = 100
    wait_until(lambda: first() and "b" in a.snapshot(), TIMEOUT_S, what="a has the first b's state")
    assert a.snapshot()["b"].state.seq > 100
    first.bus.close()
    wait_until(lambda: "b" not in a.alive_ids(), TIMEOUT_S, what="the first b left")

    second = net.bus("b", subscribe=False)
    # Its token coming back is what tells a that b restarted (PeerBus rule 2); a state that
    # reached a before it would be judged against the first b's, as stale_seq.
    wait_until(lambda: "b" in a.alive_ids(), TIMEOUT_S, what="the restarted b's token reaches a")
    restarted = Sender(second)
    wait_until(lambda: restarted() and a.snapshot()["b"].state.seq < 100, TIMEOUT_S,
               what="a takes the restarted b's low seq")
    wait_until(lambda: a.is_fresh("b", MonotonicClock().monotonic_s(), 60.0), TIMEOUT_S,
               what="the restarted b is fresh (new token, new state)")
    assert a.dropped["stale_seq"] == 0


@pytest.mark.parametrize("mode", ["peer", "client"])
def test_the_router_joins_sessions_that_know_only_the_router(net: Net, mode: str):
    router = net.router()
    endpoint = router.endpoints[0]
    assert endpoint.startswith("tcp/127.0.0.1:") and not endpoint.endswith(":0")

    a = net.bus("a", connect=endpoint, mode=mode)
    b = net.bus("b", connect=endpoint, mode=mode)
    monitor = net.bus(None, connect=endpoint, mode=mode)
    send_a, send_b = Sender(a), Sender(b)

    def exchanged() -> bool:
        send_a()
        send_b()
        return "b" in a.snapshot() and "a" in b.snapshot() and set(monitor.snapshot()) == {"a", "b"}

    wait_until(exchanged, TIMEOUT_S, what=f"{mode}s exchange states through the router")
    wait_until(lambda: monitor.alive_ids() == {"a", "b"}, TIMEOUT_S, what="monitor sees both tokens")
    if mode == "client":
        # Clients have one link, to the router: everything above was relayed by it.
        assert a.session.info.peers_zid() == []
        assert [str(z) for z in a.session.info.routers_zid()] == [str(router.session.zid())]


def test_the_router_reports_a_port_in_use_as_a_bus_config_error(net: Net):
    router = net.router()
    with pytest.raises(BusConfigError, match=r"Address already in use"):
        Router(router.endpoints[0])


def test_misuse_of_publish_raises_locally(net: Net):
    a = net.hub("a")
    monitor = net.bus(None)
    with pytest.raises(RuntimeError, match="a monitor"):
        monitor.publish(state_of("a", 1))
    with pytest.raises(ValueError, match=r"state.sender must be this bus's agent id 'a'; got 'b'"):
        a.publish(state_of("b", 1))
    with pytest.raises(ValueError, match=r"'p\[0\]'|Out of range"):
        a.publish(state_of("a", 1, pos_ned_m=(math.nan, 0.0, 0.0)))
    a.close()
    a.close()  # idempotent
    assert a.closed
    with pytest.raises(RuntimeError, match="closed"):
        a.publish(state_of("a", 2))


def test_liveliness_keys_of_other_swarms_and_tokens_by_raw_sessions_are_tracked_by_key(net: Net):
    a = net.hub("a")
    raw = net.raw_session()
    token = raw.liveliness().declare_token(alive_key(SWARM, "x"))
    other = raw.liveliness().declare_token(alive_key("other-swarm", "y"))
    wait_until(lambda: "x" in a.alive_ids(), TIMEOUT_S, what="a sees x's token")
    assert "y" not in a.alive_ids()
    token.undeclare()
    other.undeclare()
    wait_until(lambda: "x" not in a.alive_ids(), TIMEOUT_S, what="x's token gone after undeclare")


# -- wake: an agent steps the moment a graph neighbour has news, not at its next tick --


def joined_and_woken(bus: PeerBus, sender: str) -> None:
    """Wait until ``bus`` tracks ``sender``'s token and its join set ``wake``; then clear it."""
    wait_until(lambda: sender in bus.alive_ids() and bus.wake.is_set(), TIMEOUT_S,
               what=f"{sender}'s token seen and wake set by its arrival")
    bus.wake.clear()


def latest_state_arrived(bus: PeerBus, send: Sender, *, digest: bool = False) -> AgentState:
    """Publish one state at a time until ``bus`` keeps the one just sent, so no state of that
    sender is still in flight (Zenoh keeps one link's order), and return it."""
    sender = send.bus.agent_id or ""

    def arrived() -> bool:
        state = send(digest=digest)
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            received = bus.snapshot().get(sender)
            if received is not None and received.state == state:
                return True
            time.sleep(0.005)
        return False  # lost under the DROP policy: send the next one

    wait_until(arrived, TIMEOUT_S, what=f"{bus.agent_id} keeps {sender}'s latest state")
    return send.sent[send.seq]


def test_wake_is_set_by_a_wake_on_neighbours_token_and_each_new_state(net: Net):
    a = net.hub("a")
    a.wake_on({"b"})
    assert not a.wake.is_set()
    b = net.bus("b", subscribe=False)
    joined_and_woken(a, "b")  # the token coming is news too

    send_b = Sender(b)
    wait_until(lambda: send_b() and a.wake.wait(0.05), TIMEOUT_S, what="wake set by b's state")
    # The state is stored before wake is set, so a reader woken by it finds the state.
    first = a.snapshot()["b"].state.seq
    assert first in send_b.sent
    a.wake.clear()
    wait_until(lambda: send_b() and a.wake.wait(0.05), TIMEOUT_S, what="wake set again by b's next state")
    assert a.snapshot()["b"].state.seq > first


def test_wake_is_not_set_by_a_sender_outside_wake_on(net: Net):
    a = net.hub("a")
    a.wake_on({"b"})
    b = net.bus("b", subscribe=False)
    joined_and_woken(a, "b")
    c = net.bus("c", subscribe=False)
    send_c = Sender(c)
    wait_until(lambda: send_c() and "c" in a.snapshot() and "c" in a.alive_ids()
               and a.snapshot()["c"].state.seq >= 5, TIMEOUT_S, what="a has several of c's states and its token")
    assert not a.wake.is_set(), "c is not a graph neighbour of a: its news must not wake a"
    c.close()
    wait_until(lambda: "c" not in a.alive_ids(), TIMEOUT_S, what="c's token gone")
    assert not a.wake.is_set(), "nor must c leaving"

    send_b = Sender(b)  # the control: the same bus does wake on b
    wait_until(lambda: send_b() and a.wake.wait(0.05), TIMEOUT_S, what="wake set by b's state")


def test_an_agent_whose_ticks_wake_late_stops_waking_on_news_until_they_are_on_time_again(net: Net):
    """ReactionShedding on a real bus: a late tick stops a neighbour's news from waking the agent
    (so it no longer steps between ticks), a second of on-time ticks brings the wake back."""
    from types import SimpleNamespace

    from swarmlink.agent_runner import SHED_RECOVER_S, ReactionShedding
    from swarmlink.agent_stats import AgentStats

    a = net.hub("a")
    a.wake_on({"b"})
    b = net.bus("b", subscribe=False)
    joined_and_woken(a, "b")
    agent = SimpleNamespace(bus=a, stats=AgentStats(), local=SimpleNamespace(neighbours=("b",)),
                            vehicle_id="a")
    period_s = 0.05
    shedding = ReactionShedding(agent, period_s)  # type: ignore[arg-type]
    send_b = Sender(b)
    shedding.tick_woke(10.0, 10.0 + 0.003)  # on time: nothing changes
    assert not shedding.shedding
    shedding.tick_woke(10.05, 10.05 + 0.012)  # 12 ms late at 20 Hz: shed
    assert shedding.shedding and agent.stats.shed_episodes == 1
    a.wake.clear()
    first = send_b.seq + 1
    wait_until(lambda: send_b() and "b" in a.snapshot() and a.snapshot()["b"].state.seq >= first + 5,
               TIMEOUT_S, what="several of b's states kept while shedding")
    assert not a.wake.is_set(), "b's news must not wake an agent that sheds its reactions"
    due_s = 10.1
    for _ in range(round(SHED_RECOVER_S / period_s) - 1):
        shedding.tick_woke(due_s, due_s + 0.001)
        due_s += period_s
    assert shedding.shedding, "one on-time tick short of the recovery"
    shedding.tick_woke(due_s, due_s + 0.001)
    assert not shedding.shedding
    assert agent.stats.shed_s == pytest.approx(due_s + 0.001 - 10.062)
    wait_until(lambda: send_b() and a.wake.wait(0.05), TIMEOUT_S, what="b's news wakes a again")


def test_wake_is_not_set_by_rejected_or_stale_messages_from_a_wake_on_sender(net: Net):
    a = net.hub("a")
    a.wake_on({"b"})
    b = net.bus("b", subscribe=False)
    joined_and_woken(a, "b")
    send_b = Sender(b)
    send_b.seq = 10
    kept = latest_state_arrived(a, send_b)
    a.wake.clear()

    attacker = net.raw_session()
    on_b = attacker.declare_publisher(state_key(SWARM, "b"),
                                      congestion_control=zenoh.CongestionControl.BLOCK)
    wait_until(lambda: on_b.matching_status.matching, TIMEOUT_S, what="the attacker's publisher reaches a")
    valid = json.loads(encode_state(state_of("b", 10**6)))
    hostile = {
        "decode": [b"\xff\xfe", b"{not json"],
        "version": [json.dumps({**valid, "v": 2}).encode()],
        "nonfinite": [json.dumps({**valid, "p": [0.0, math.inf, 0.0]}).encode()],
        "schema": [json.dumps({**valid, "p": [1.0, 2.0]}).encode()],
        "spoofed": [encode_state(state_of("c", 10**6))],  # c's message on b's key
        # An old replay (lower seq, older stamp) and a duplicate of the state a kept.
        "stale_seq": [encode_state(state_of("b", 1, stamp_s=0.0)), encode_state(kept)],
    }
    for payloads in hostile.values():
        for payload in payloads:
            on_b.put(payload)
    expected = {reason: len(payloads) for reason, payloads in hostile.items()}
    # The wake decision for a message is made before it is counted as dropped.
    wait_until(lambda: all(a.dropped[r] >= n for r, n in expected.items()), TIMEOUT_S,
               what=f"drop counters reach {expected}; now {a.dropped}")
    assert {r: a.dropped[r] for r in expected} == expected
    assert not a.wake.is_set(), f"a rejected or stale message is no news; kept {a.snapshot()['b'].state}"
    assert a.snapshot()["b"].state == kept

    wait_until(lambda: send_b() and a.wake.wait(0.05), TIMEOUT_S, what="b's real next state still wakes a")
    assert a.snapshot()["b"].state.seq > kept.seq


def test_wake_is_set_when_a_wake_on_neighbours_bus_closes(net: Net):
    a = net.hub("a")
    a.wake_on({"b"})
    b = net.bus("b", subscribe=False)
    joined_and_woken(a, "b")
    b.close()
    wait_until(lambda: a.wake.is_set(), TIMEOUT_S, what="wake set by b's token going away")
    assert "b" not in a.alive_ids()


# -- watch: an agent hears its graph neighbours at the full rate and everyone else by digest --


def no_drops(bus: PeerBus) -> bool:
    return not any(bus.dropped.values())


def test_a_watching_bus_hears_watched_agents_at_full_rate_and_the_others_only_by_digest(net: Net):
    w = net.hub("w", watch=["b"])
    b, c = net.bus("b", subscribe=False), net.bus("c", subscribe=False)
    monitor = net.bus(None)  # the control: it hears c's full-rate states, so they are sent
    send_b, send_c = Sender(b), Sender(c)

    wait_until(lambda: send_b() and "b" in w.snapshot(), TIMEOUT_S, what="w gets b's full-rate states")
    assert w.snapshot()["b"].state == send_b.sent[w.snapshot()["b"].state.seq]
    wait_until(lambda: send_c() and "c" in monitor.snapshot()
               and monitor.snapshot()["c"].state.seq >= 5, TIMEOUT_S, what="c's full-rate states flow")
    assert send_c.digest_seqs == set()
    assert "c" not in w.snapshot(), "w does not watch c: c's full-rate states are not for it"

    wait_until(lambda: send_c(digest=True) and "c" in w.snapshot(), TIMEOUT_S, what="w gets c's digest")
    kept = w.snapshot()["c"].state
    assert kept.seq in send_c.digest_seqs
    assert kept == send_c.sent[kept.seq]

    # Now that c's link to w carries data, full-rate states sent before a digest arrive before
    # it: had w subscribed to them, it would have kept (and counted) them on the way.
    latest_state_arrived(w, send_b)
    latest_state_arrived(w, send_c, digest=True)  # nothing of b's or c's still in flight
    received_before, digests_before = w.received, len(send_c.digest_seqs)
    for _ in range(10):
        send_c()
    mark = send_c.seq
    wait_until(lambda: send_c(digest=True) and w.snapshot()["c"].state.seq > mark, TIMEOUT_S,
               what="w gets c's next digest")
    assert w.snapshot()["c"].state.seq in send_c.digest_seqs
    assert w.received - received_before <= len(send_c.digest_seqs) - digests_before, (
        "w kept more of c's states than c sent digests: it heard c's full-rate states"
    )
    assert set(w.snapshot()) == {"b", "c"}
    assert no_drops(w), w.dropped


def test_a_watched_agents_digest_copy_is_not_stored_twice_nor_counted_as_dropped(net: Net):
    w = net.hub("w", watch=["b"])
    b = net.bus("b", subscribe=False)
    x = net.bus("x", watch=[])  # the control: hears b only through b's digests
    send_b = Sender(b)
    wait_until(lambda: send_b(digest=True) and "b" in w.snapshot() and "b" in x.snapshot(), TIMEOUT_S,
               what="w and x both get b's states")
    latest_state_arrived(w, send_b, digest=True)  # no state of b's still in flight to w

    received_before, mark = w.received, send_b.seq
    wait_until(lambda: send_b(digest=True) and w.snapshot()["b"].state.seq > mark
               and x.snapshot()["b"].state.seq > mark, TIMEOUT_S, what="b's copies reach w and x")
    # A state without a digest after them: on b's link to w every digest copy sent so far has
    # now been delivered, so an undue stale_seq (the copy of a state w kept) would be counted.
    last = latest_state_arrived(w, send_b)

    assert w.snapshot()["b"].state == last
    assert no_drops(w), f"the digest copies of b's states were counted: {w.dropped}"
    assert w.received - received_before <= send_b.seq - mark, "a state was stored twice"
    assert x.snapshot()["b"].state.seq in send_b.digest_seqs
    assert no_drops(x), x.dropped


@pytest.mark.parametrize("session", ["own", "shared"])
def test_bad_digests_from_unwatched_senders_are_dropped_and_counted_and_the_bus_keeps_working(
    net: Net, session: str,
):
    colocated: PeerBus | None = None
    if session == "own":
        w = net.hub("w", watch=["b"])
    else:
        # A SharedSession decodes each digest once for all its buses: each still counts what
        # its own subscription would have (the co-located v is not w, so w's id is no spoof to v).
        net.hub(None, subscribe=False)
        shared = net.shared()
        w = net.on(shared, "w", watch=["b"])
        colocated = net.on(shared, "v", watch=["b"])
    b, c = net.bus("b", subscribe=False), net.bus("c", subscribe=False)
    send_b, send_c = Sender(b), Sender(c)
    wait_until(lambda: send_b() and send_c(digest=True) and set(w.snapshot()) == {"b", "c"}, TIMEOUT_S,
               what="w has b's state and c's digest")
    kept_b, kept_c = latest_state_arrived(w, send_b), latest_state_arrived(w, send_c, digest=True)

    attacker = net.raw_session()
    block = zenoh.CongestionControl.BLOCK  # every hostile message is counted exactly
    on_c = attacker.declare_publisher(digest_key(SWARM, "c"), congestion_control=block)
    on_b = attacker.declare_publisher(digest_key(SWARM, "b"), congestion_control=block)
    on_w = attacker.declare_publisher(digest_key(SWARM, "w"), congestion_control=block)
    on_bad_key = attacker.declare_publisher(
        f"swarmlink/{SWARM}/agent/not.an.id/digest", congestion_control=block
    )
    for publisher in (on_c, on_b, on_w, on_bad_key):
        wait_until(lambda: publisher.matching_status.matching, TIMEOUT_S, what=f"{publisher.key_expr} reaches w")

    # On a watched sender's digest key anything is ignored, unread and uncounted: w takes b's
    # full-rate states, not b's digests (even a newer, valid one).
    on_b.put(b"\xff\xfe")
    on_b.put(encode_state(state_of("b", 10**6)))
    valid = json.loads(encode_state(state_of("c", 10**6)))
    hostile = {
        "decode": [b"\xff\xfe", b"{not json", b"[]"],
        "version": [json.dumps({**valid, "v": 2}).encode()],
        "nonfinite": [json.dumps({**valid, "p": [0.0, math.nan, 0.0]}).encode()],
        "schema": [json.dumps({**valid, "p": [1.0, 2.0]}).encode()],
        "spoofed": [encode_state(state_of("d", 10**6))],  # d's message on c's digest key
        "stale_seq": [encode_state(state_of("c", 1, stamp_s=0.0)), encode_state(kept_c)],
    }
    for payloads in hostile.values():
        for payload in payloads:
            on_c.put(payload)
    on_w.put(encode_state(state_of("w", 10**6)))  # someone else claims to be us
    on_bad_key.put(encode_state(state_of("c", 10**6)))

    expected = {reason: len(payloads) for reason, payloads in hostile.items()}
    expected.update(own_id=1, bad_key=1)
    wait_until(lambda: all(w.dropped[r] >= n for r, n in expected.items()), TIMEOUT_S,
               what=f"drop counters reach {expected}; now {w.dropped}")
    dropped = w.dropped
    assert {r: n for r, n in dropped.items() if n} == expected
    if colocated is not None:
        wait_until(lambda: colocated.dropped["bad_key"] >= 1, TIMEOUT_S, what="v takes in the bad key too")
        assert {r: n for r, n in colocated.dropped.items() if n} == {
            r: n for r, n in expected.items() if r != "own_id"}
    assert w.snapshot()["b"].state == kept_b, "b's digest key is not where w hears b"
    assert w.snapshot()["c"].state == kept_c, "nothing hostile replaced c's real digest"
    assert set(w.snapshot()) == {"b", "c"}

    # The bus keeps working: both kinds of news still come in, and nothing more is dropped.
    wait_until(lambda: send_c(digest=True) and w.snapshot()["c"].state.seq > kept_c.seq, TIMEOUT_S,
               what="c's real digests still arrive")
    wait_until(lambda: send_b() and w.snapshot()["b"].state.seq > kept_b.seq, TIMEOUT_S,
               what="b's full-rate states still arrive")
    assert w.dropped == dropped


def test_a_digest_from_a_sender_outside_peers_is_dropped_as_unknown_sender(net: Net):
    w = net.hub("w", watch=["b"], peers={"b", "c"})
    c, stranger = net.bus("c", subscribe=False), net.bus("zz", subscribe=False)
    send_c, send_stranger = Sender(c), Sender(stranger)
    wait_until(lambda: send_c(digest=True) and send_stranger(digest=True) and "c" in w.snapshot()
               and w.dropped["unknown_sender"] > 0, TIMEOUT_S, what="c's digest kept, the stranger's dropped")
    assert set(w.snapshot()) == {"c"}
    assert {r for r, n in w.dropped.items() if n} == {"unknown_sender"}


def test_a_monitor_takes_every_full_rate_state_and_does_not_subscribe_to_digests(net: Net):
    monitor = net.hub(None)
    b, c = net.bus("b", subscribe=False), net.bus("c", subscribe=False)
    send_b, send_c = Sender(b), Sender(c)
    wait_until(lambda: send_b() and send_c() and set(monitor.snapshot()) == {"b", "c"}, TIMEOUT_S,
               what="the monitor gets b's and c's full-rate states")
    # Publishing the digest too changes nothing for a monitor: one state, nothing counted.
    latest_state_arrived(monitor, send_b, digest=True)
    latest_state_arrived(monitor, send_b)  # every digest copy b sent is past the monitor

    raw = net.raw_session()
    block = zenoh.CongestionControl.BLOCK
    on_digest = raw.declare_publisher(digest_key(SWARM, "d"), congestion_control=block)
    on_state = raw.declare_publisher(state_key(SWARM, "e"), congestion_control=block)
    wait_until(lambda: on_state.matching_status.matching, TIMEOUT_S, what="the raw state publisher reaches the monitor")
    assert not on_digest.matching_status.matching, "nobody subscribes to digests: the monitor does not"

    x = net.bus("x", watch=[])  # the control: hears the raw digests
    wait_until(lambda: on_digest.matching_status.matching, TIMEOUT_S, what="the raw digest publisher reaches x")
    seqs = iter(range(1, 10**6))
    wait_until(lambda: on_digest.put(encode_state(state_of("d", next(seqs)))) or "d" in x.snapshot(), TIMEOUT_S,
               what="x keeps d's digest")
    on_digest.put(b"{not json")
    wait_until(lambda: x.dropped["decode"] == 1, TIMEOUT_S, what="x counts the garbage digest")
    # Then a state: on the raw session's link to the monitor, it comes after every digest.
    wait_until(lambda: on_state.put(encode_state(state_of("e", next(seqs))))
               or "e" in monitor.snapshot(), TIMEOUT_S, what="the monitor keeps e's full-rate state")

    assert set(monitor.snapshot()) == {"b", "c", "e"}, "d sent only digests"
    assert no_drops(monitor), monitor.dropped


def test_states_returns_the_newest_state_of_just_the_requested_senders_that_have_one(net: Net):
    w = net.hub("w", watch=["b"])
    b, c = net.bus("b", subscribe=False), net.bus("c", subscribe=False)
    net.bus("d", subscribe=False)  # alive, but publishes nothing
    send_b, send_c = Sender(b), Sender(c)
    wait_until(lambda: send_b() and send_c(digest=True) and set(w.snapshot()) == {"b", "c"}
               and "d" in w.alive_ids(), TIMEOUT_S, what="w has b's and c's states and d's token")
    last_b = latest_state_arrived(w, send_b)
    last_c = latest_state_arrived(w, send_c, digest=True)

    got = w.states(["c", "d", "nobody", "b", "w"])
    assert set(got) == {"b", "c"}
    assert got["b"].state == last_b and got["c"].state == last_c
    assert got == w.snapshot()
    assert w.states(["c"]) == {"c": got["c"]}
    assert w.states(("c", "c")) == {"c": got["c"]}
    assert w.states([]) == {}
    assert w.states(["d", "nobody"]) == {}
    got.clear()  # a copy: the bus's table is not touched
    assert set(w.states(["b", "c"])) == {"b", "c"}


def test_a_watch_list_with_an_invalid_id_is_refused_before_any_session_opens():
    config = zenoh_config([], [LOOPBACK_ANY_PORT], None)
    with pytest.raises(BusConfigError, match=r"agent id must match .*; got 'not an id'"):
        PeerBus(SWARM, "w", config=config, clock=MonotonicClock(), watch=["b", "not an id"])
    for flag in ("watch", "peers"):
        with pytest.raises(TypeError, match=f"{flag} must be a collection of agent ids; got the string 'b'"):
            PeerBus(SWARM, "w", config=config, clock=MonotonicClock(), **{flag: "b"})


def test_queued_samples_are_taken_in_at_a_read_and_a_monitor_cannot_wake(net: Net):
    # An agent hears non-neighbours' digests, and a monitor everyone, only when it reads:
    # a flood of them between two reads costs one pass, the newest state per sender wins.
    monitor = net.hub(None)
    with pytest.raises(RuntimeError, match="cannot wake"):
        monitor.wake_on({"b"})
    x = net.bus("x", watch=[])
    b = net.bus("b", subscribe=False)
    wait_until(lambda: "b" in x.alive_ids() and "b" in monitor.alive_ids(), TIMEOUT_S, what="b's token seen")
    for seq in range(1, 201):
        b.publish(state_of("b", seq), digest=True)
    seqs = iter(range(201, 10**6))
    last = [200]

    def both_hold_the_last() -> bool:
        got = (monitor.snapshot().get("b"), x.snapshot().get("b"))
        if all(r is not None and r.state.seq == last[0] for r in got):
            return True
        last[0] = next(seqs)  # the publishers may DROP under a burst: send one more
        b.publish(state_of("b", last[0]), digest=True)
        return False

    wait_until(both_hold_the_last, TIMEOUT_S, what="x and the monitor hold b's last state")
    assert no_drops(x) and no_drops(monitor), (x.dropped, monitor.dropped)


# --- several buses on one SharedSession (an agent process flying several vehicles) ----------


def test_buses_on_a_shared_session_hear_each_other_as_separate_sessions_would(net: Net):
    monitor = net.hub(None)
    shared = net.shared()
    a = net.on(shared, "a", watch=["b"])
    b = net.on(shared, "b", watch=["a"])
    c = net.on(shared, "c", watch=[])  # hears a and b only by digest
    b.wake_on(["a"])
    send_a, send_b = Sender(a), Sender(b)

    b.wake.clear()
    state = send_a()
    # In-process: no network in between, so b has it when publish returns, and is woken.
    assert b.snapshot()["a"].state == state
    assert b.wake.is_set()
    assert "a" not in c.snapshot(), "c watches nobody: a's full-rate states are not for it"
    digest = send_a(digest=True)
    assert c.snapshot()["a"].state == digest
    assert b.snapshot()["a"].state == digest, "b takes a's states at the full rate"
    send_b()
    assert "b" not in b.snapshot() and "a" not in a.snapshot(), "our own states never come back"

    # The rest of the swarm hears every bus of the process through the one session.
    wait_until(lambda: send_a() and send_b() and {"a", "b"} <= set(monitor.snapshot()), TIMEOUT_S,
               what="the monitor hears a and b")
    wait_until(lambda: monitor.alive_ids() >= {"a", "b", "c"}, TIMEOUT_S, what="the monitor sees three tokens")
    wait_until(lambda: a.alive_ids() >= {"a", "b", "c"}, TIMEOUT_S, what="a sees its co-located buses' tokens")
    kept = monitor.snapshot()["a"].state
    assert kept == send_a.sent[kept.seq]
    for bus in (a, b, c, monitor):
        assert no_drops(bus), bus.dropped


def test_a_remote_agent_reaches_every_bus_of_a_shared_session_and_hears_them(net: Net):
    shared_hub = net.hub("r", watch=["a"])  # a remote agent that watches a
    shared = net.shared()
    a = net.on(shared, "a", watch=["r"])
    c = net.on(shared, "c", watch=[])
    send_r, send_a = Sender(shared_hub), Sender(a)
    wait_until(lambda: send_r(digest=True) and "r" in a.snapshot() and "r" in c.snapshot(), TIMEOUT_S,
               what="both buses of the shared session get r's states")
    assert c.snapshot()["r"].state.seq in send_r.digest_seqs
    wait_until(lambda: send_a() and "a" in shared_hub.snapshot(), TIMEOUT_S, what="r gets a's full-rate states")
    for bus in (a, c, shared_hub):
        assert no_drops(bus), bus.dropped


def test_closing_one_bus_of_a_shared_session_ends_its_token_and_leaves_the_others_working(net: Net):
    monitor = net.hub(None)
    shared = net.shared()
    a = net.on(shared, "a", watch=["b"])
    b = net.on(shared, "b", watch=["a"])
    a.wake_on(["b"])
    wait_until(lambda: monitor.alive_ids() >= {"a", "b"}, TIMEOUT_S, what="the monitor sees a and b")
    a.wake.clear()

    b.close()
    wait_until(lambda: "b" not in a.alive_ids(), TIMEOUT_S, what="a sees its co-located neighbour leave")
    assert a.wake.is_set(), "a neighbour's token going is news"
    wait_until(lambda: "b" not in monitor.alive_ids(), TIMEOUT_S, what="the monitor sees b leave")
    send_a = Sender(a)
    wait_until(lambda: send_a() and "a" in monitor.snapshot(), TIMEOUT_S, what="a still publishes")
    assert not shared.session.is_closed(), "the session is the SharedSession's, not b's, to close"


def test_a_bus_takes_exactly_one_of_a_config_and_a_shared_session(net: Net):
    net.hub(None)
    shared = net.shared()
    config = zenoh_config([net.endpoint], [LOOPBACK_ANY_PORT], None)
    with pytest.raises(TypeError, match="exactly one"):
        PeerBus(SWARM, "a", config=config, shared=shared, clock=MonotonicClock())
    with pytest.raises(TypeError, match="exactly one"):
        PeerBus(SWARM, "a", clock=MonotonicClock())


# --- acting on news on Zenoh's callback thread (PeerBus.act_on_news) --------------------------


def test_act_on_news_runs_on_zenohs_thread_after_the_state_is_kept_and_wake_stays_clear(net: Net):
    a = net.hub("a", watch=["b"])
    a.wake_on({"b"})
    b = net.bus("b", subscribe=False)
    joined_and_woken(a, "b")
    seen: list[tuple[int, str]] = []

    def handler() -> bool:
        seen.append((a.states(["b"])["b"].state.seq, threading.current_thread().name))
        return True

    a.act_on_news(handler)
    a.wake.clear()
    send_b = Sender(b)
    wait_until(lambda: send_b() and len(seen) >= 3, TIMEOUT_S, what="the handler acts on b's states")
    assert not a.wake.is_set(), "news the handler acted on wakes nobody"
    assert all(seq in send_b.sent for seq, _ in seen), "each call finds the state it was called for kept"
    assert [seq for seq, _ in seen] == sorted(seq for seq, _ in seen)
    assert threading.main_thread().name not in {name for _, name in seen}

    a.act_on_news(lambda: False)  # busy: the news falls back to wake
    wait_until(lambda: send_b() and a.wake.wait(0.05), TIMEOUT_S, what="wake set when the handler declines")
    a.act_on_news(None)
    a.wake.clear()
    wait_until(lambda: send_b() and a.wake.wait(0.05), TIMEOUT_S, what="wake set again without a handler")


def test_act_on_news_is_not_called_for_states_handed_over_in_process(net: Net):
    net.hub(None, subscribe=False)
    shared = net.shared()
    a = net.on(shared, "a", watch=["b"])
    b = net.on(shared, "b", watch=["a"])
    a.wake_on({"b"})
    calls: list[int] = []
    a.act_on_news(lambda: calls.append(1) is None)
    a.wake.clear()
    Sender(b)()
    assert a.wake.is_set() and not calls, "b's own thread must not run a's reaction"
