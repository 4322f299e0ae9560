"""No lock-out of a real sender by a forged or replayed message (issue 13, item 4): the rules
by which ``PeerBus`` keeps a sender's state (its class docstring, swarmlink/transport/peer_bus.py).

First over real Zenoh sessions on loopback, with the ``net`` fixture and helpers of
test_zenoh_bus.py: a forged r2 state with seq 2**52, before r2's stream and amid it; a stamp an
hour ahead; a capture of r2 replayed after r2 restarted; a restart recognised by r2's
liveliness token; reordering; a 60 s partition. Then ``PeerBus._keep`` called directly on a
``ManualClock``, where real time would be slow or loose: the bounds of each rule and of the
resynchronisation. Every wait is bounded.
"""

from __future__ import annotations

import itertools
import logging
import time

import pytest
import zenoh

from swarmlink.clock import ManualClock
from swarmlink.messages import AgentState, encode_state
from swarmlink.transport.zenoh_bus import (
    MAX_SEQ_RATE_HZ,
    MAX_STAMP_AHEAD_S,
    MAX_STAMP_BACK_S,
    RESYNC_AFTER_S,
    RESYNC_MIN_STATES,
    PeerBus,
    state_key,
)
from test_zenoh_bus import (  # pytest puts tests/integration on sys.path (no __init__.py)
    SWARM,
    TIMEOUT_S,
    Net,
    Sender,
    latest_state_arrived,
    net,  # noqa: F401  # the fixture
    state_of,
)
from waiting import wait_until  # tests/ is on sys.path (tests/conftest.py)

FORGED_SEQ = 2**52
FORGED_POS = (99.0, 99.0, -5.0)
PERIOD_S = 0.05
"""r2 publishes at 20 Hz, an agent's default rate."""
LOCKOUT_MARGIN_S = 2.0
"""Allowed on top of ``RESYNC_AFTER_S`` for a loaded CI machine's scheduling [s]."""
LOGGER = "swarmlink.transport.zenoh_bus"


def forger(net: Net) -> zenoh.Publisher:
    """A raw session's publisher on r2's state key, once it reaches the hub. BLOCK, not DROP:
    every forgery arrives, so the drop counters account for each one exactly."""
    publisher = net.raw_session().declare_publisher(
        state_key(SWARM, "r2"), congestion_control=zenoh.CongestionControl.BLOCK)
    wait_until(lambda: publisher.matching_status.matching, TIMEOUT_S,
               what="the forger's publisher reaches the hub")
    return publisher


def forged(seq: int = FORGED_SEQ, **changes: object) -> bytes:
    """A valid r2 state at ``FORGED_POS`` (stamped now unless ``changes`` say otherwise)."""
    return encode_state(state_of("r2", seq, pos_ned_m=FORGED_POS, **changes))


def resyncs(caplog: pytest.LogCaptureFixture) -> list[str]:
    return [r.getMessage() for r in caplog.records if "resynchronised" in r.getMessage()]


def counted(bus: PeerBus) -> dict[str, int]:
    """The drop counters that are not zero."""
    return {reason: n for reason, n in bus.dropped.items() if n}


# --- over real Zenoh sessions ---------------------------------------------------------------


@pytest.mark.parametrize("receiver", ["agent", "monitor"])
def test_a_forged_first_state_with_seq_2_52_holds_the_real_sender_off_for_about_resync_after_s(
    net: Net, receiver: str, caplog: pytest.LogCaptureFixture,
):
    caplog.set_level(logging.WARNING, logger=LOGGER)
    a = net.hub("a" if receiver == "agent" else None)  # an agent's callbacks, a monitor's queue
    forge = forger(net)
    forgery = forged()
    wait_until(lambda: forge.put(forgery) or "r2" in a.snapshot(), TIMEOUT_S,
               what="a keeps the forgery, the first r2 state it hears")
    assert a.snapshot()["r2"].state.seq == FORGED_SEQ

    r2 = net.bus("r2", subscribe=False)
    wait_until(lambda: "r2" in a.alive_ids(), TIMEOUT_S, what="r2's token reaches a (its link is up)")
    send_r2 = Sender(r2)
    started = time.monotonic()

    def real_one_kept() -> bool:
        forge.put(forgery)  # the forger goes on repeating its message, as in issue 13
        send_r2()
        return a.snapshot()["r2"].state.seq < FORGED_SEQ

    wait_until(real_one_kept, RESYNC_AFTER_S + LOCKOUT_MARGIN_S,
               what="a follows the real r2 again within RESYNC_AFTER_S and a margin")
    held_s = time.monotonic() - started
    assert held_s >= RESYNC_AFTER_S, "the real r2 was taken before its dropped run was long enough"

    # From then on the real r2 is followed and the forgery, still repeated, never kept again.
    deadline = time.monotonic() + RESYNC_AFTER_S + 0.5
    seqs = []
    while time.monotonic() < deadline:
        forge.put(forgery)
        send_r2()
        kept = a.snapshot()["r2"].state
        assert kept.pos_ned_m != FORGED_POS and kept == send_r2.sent[kept.seq]
        seqs.append(kept.seq)
        time.sleep(PERIOD_S)
    assert seqs[-1] > seqs[0], "the kept r2 state advances with the real r2"
    (warning,) = resyncs(caplog)  # a forged state could come back only through another one
    assert "'r2'" in warning and f"in place of seq {FORGED_SEQ}" in warning
    assert set(counted(a)) <= {"stale_seq", "seq_jump"}, a.dropped


@pytest.mark.parametrize("forgeries", ["one message repeated", "a consistent stream of its own"])
def test_forgeries_amid_the_real_stream_are_never_kept_and_the_real_sender_stays_followed(
    net: Net, forgeries: str, caplog: pytest.LogCaptureFixture,
):
    caplog.set_level(logging.WARNING, logger=LOGGER)
    a = net.hub("a")
    send_r2 = Sender(net.bus("r2", subscribe=False))
    before = latest_state_arrived(a, send_r2)
    forge = forger(net)
    one = forged()
    stream = itertools.count(FORGED_SEQ)
    sent = 0
    kept_seqs = [before.seq]
    changed_at = time.monotonic()
    longest_hold_s = 0.0
    # Twice r2's rate, for longer than a resynchronisation takes.
    deadline = time.monotonic() + 2.0 * RESYNC_AFTER_S
    while time.monotonic() < deadline:
        for _ in range(2):
            forge.put(one if forgeries == "one message repeated" else forged(next(stream)))
            sent += 1
        send_r2()
        kept = a.snapshot()["r2"].state
        assert kept.pos_ned_m != FORGED_POS and kept == send_r2.sent[kept.seq]
        now = time.monotonic()
        if kept.seq != kept_seqs[-1]:
            kept_seqs.append(kept.seq)
            changed_at = now
        longest_hold_s = max(longest_hold_s, now - changed_at)
        time.sleep(PERIOD_S)

    wait_until(lambda: a.dropped["seq_jump"] >= sent, TIMEOUT_S, what=f"all {sent} forgeries counted")
    # Each forgery was counted as dropped, so none was kept; no real state was dropped.
    assert counted(a) == {"seq_jump": sent}
    assert len(kept_seqs) > 10, kept_seqs
    assert longest_hold_s < RESYNC_AFTER_S + LOCKOUT_MARGIN_S, "the real r2 was not followed"
    latest_state_arrived(a, send_r2)
    assert resyncs(caplog) == []


def test_a_state_stamped_an_hour_ahead_is_dropped_as_future_stamp_and_never_kept(net: Net):
    a = net.hub("a")
    forge = forger(net)
    forge.put(forged(1, stamp_s=time.time() + 3600.0))  # it would be r2's first state
    wait_until(lambda: a.dropped["future_stamp"] == 1, TIMEOUT_S, what="the first future stamp counted")
    assert "r2" not in a.snapshot()

    send_r2 = Sender(net.bus("r2", subscribe=False))
    kept = latest_state_arrived(a, send_r2)
    # Amid the stream: the next seq (plausible but for its stamp), and a huge one.
    forge.put(forged(kept.seq + 1, stamp_s=time.time() + 3600.0))
    forge.put(forged(FORGED_SEQ, stamp_s=time.time() + 3600.0))
    wait_until(lambda: a.dropped["future_stamp"] == 3, TIMEOUT_S, what="all three future stamps counted")
    last = latest_state_arrived(a, send_r2)
    assert a.snapshot()["r2"].state == last
    assert counted(a) == {"future_stamp": 3}


def test_a_capture_replayed_after_the_sender_restarted_is_dropped_and_the_new_one_followed(
    net: Net, caplog: pytest.LogCaptureFixture,
):
    caplog.set_level(logging.WARNING, logger=LOGGER)
    a = net.hub("a")
    first = Sender(net.bus("r2", subscribe=False))
    first.seq = 100  # it has been running a while
    eavesdropper = net.raw_session()
    captured: list[bytes] = []
    tap = eavesdropper.declare_subscriber(
        state_key(SWARM, "r2"), lambda sample: captured.append(sample.payload.to_bytes()))

    def enough_captured() -> bool:
        first()
        time.sleep(PERIOD_S)
        return len(captured) >= 30  # 1.5 s of r2's states: longer than a resynchronisation

    wait_until(enough_captured, TIMEOUT_S, what="the eavesdropper captures 30 of r2's states")
    replay = list(captured)
    tap.undeclare()
    first.bus.close()
    wait_until(lambda: "r2" not in a.alive_ids(), TIMEOUT_S, what="the first r2 left")
    # A restart takes seconds; the replay rule judges stamps more than MAX_STAMP_BACK_S old.
    last_stamp_s = max(first.sent[seq].stamp_s for seq in first.sent)
    time.sleep(max(0.0, last_stamp_s + MAX_STAMP_BACK_S + 0.2 - time.time()))

    second = net.bus("r2", subscribe=False)
    wait_until(lambda: "r2" in a.alive_ids(), TIMEOUT_S, what="the restarted r2's token reaches a")
    restarted = Sender(second)  # seq from 1 again
    latest_state_arrived(a, restarted)
    assert counted(a) == {}

    replayer = eavesdropper.declare_publisher(
        state_key(SWARM, "r2"), congestion_control=zenoh.CongestionControl.BLOCK)
    wait_until(lambda: replayer.matching_status.matching, TIMEOUT_S, what="the replayer reaches a")
    for payload in replay:  # played back at r2's own pace, interleaved with the new r2
        replayer.put(payload)
        restarted()
        kept = a.snapshot()["r2"].state
        assert kept == restarted.sent[kept.seq], "only the restarted r2's states are kept"
        time.sleep(PERIOD_S)
    wait_until(lambda: a.dropped["replayed"] >= len(replay), TIMEOUT_S, what="every replayed state counted")
    assert counted(a) == {"replayed": len(replay)}
    last = latest_state_arrived(a, restarted)
    assert a.snapshot()["r2"].state == last
    assert resyncs(caplog) == []


class SteppedSender(Sender):
    """A ``Sender`` whose wall clock runs ``step_s`` behind ours."""

    def __init__(self, bus: PeerBus, step_s: float) -> None:
        super().__init__(bus)
        self.step_s = step_s

    def __call__(self, *, digest: bool = False, **changes: object) -> AgentState:
        changes.setdefault("stamp_s", time.time() - self.step_s)
        return super().__call__(digest=digest, **changes)


def test_a_restarted_sender_is_followed_at_once_by_its_new_token_though_its_clock_stepped_back(
    net: Net, caplog: pytest.LogCaptureFixture,
):
    caplog.set_level(logging.INFO, logger=LOGGER)
    a = net.hub("a")
    first = Sender(net.bus("r2", subscribe=False))
    first.seq = 500
    old = latest_state_arrived(a, first)
    first.bus.close()
    wait_until(lambda: "r2" not in a.alive_ids(), TIMEOUT_S, what="the first r2's token went")

    second = net.bus("r2", subscribe=False)
    wait_until(lambda: "r2" in a.alive_ids(), TIMEOUT_S, what="the restarted r2's token reaches a")
    # Its seq starts over and its stamps are 100 s before the last one a kept: by seq and
    # stamp alone it looks like a replay; its token coming back says it is a new r2.
    restarted = SteppedSender(second, step_s=time.time() - old.stamp_s + 100.0)
    latest_state_arrived(a, restarted)
    kept = a.snapshot()["r2"].state
    assert kept.seq < old.seq and kept.stamp_s < old.stamp_s - 99.0
    assert counted(a) == {}, "a state of the restarted r2 was dropped: it was not followed at once"
    assert a.is_fresh("r2", time.monotonic(), 60.0)
    assert any("'r2' restarted (its liveliness token came back)" in r.getMessage()
               for r in caplog.records if r.levelno == logging.INFO)
    assert resyncs(caplog) == []


def test_ordinary_reordering_never_resynchronises(net: Net, caplog: pytest.LogCaptureFixture):
    caplog.set_level(logging.WARNING, logger=LOGGER)
    a = net.hub("a")
    send = forger(net)  # r2 itself here, on a raw session so that the order is ours
    # Of every five states the newest comes first and the other four late, in order (a run of
    # four agreeing drops), every other time with two of them swapped: 5, 1, 2, 3, 4, 10, 6, 8,
    # 7, 9, 15, 11, ...
    order: list[int] = []
    for n, base in enumerate(range(0, 60, 5)):
        others = [base + 1, base + 2, base + 3, base + 4]
        if n % 2:
            others[1], others[2] = others[2], others[1]
        order += [base + 5, *others]
    assert order[:12] == [5, 1, 2, 3, 4, 10, 6, 8, 7, 9, 15, 11]
    kept_max = 0
    late = 0
    for seq in order:  # three seconds at 20 Hz
        send.put(encode_state(state_of("r2", seq)))
        late += seq < kept_max
        kept_max = max(kept_max, seq)
        time.sleep(PERIOD_S)
    wait_until(lambda: a.dropped["stale_seq"] >= late, TIMEOUT_S, what=f"the {late} late states counted")
    assert a.snapshot()["r2"].state.seq == kept_max == 60 and late == 48
    assert counted(a) == {"stale_seq": late}
    assert resyncs(caplog) == []


def test_a_sender_heard_again_after_a_60_s_partition_is_followed_though_its_seq_jumped_1200(
    net: Net,
):
    # The wall clock stands ahead of r2's real stamps (never "from the future" while frozen).
    clock = ManualClock(start_monotonic_s=100.0, start_wall_s=time.time() + 60.0)
    a = net.hub("a", clock=clock)
    send_r2 = Sender(net.bus("r2", subscribe=False))
    kept = latest_state_arrived(a, send_r2)

    # The control: with no time passed, 1200 is more than r2 could have counted (sent once, by
    # a BLOCK publisher, so that nothing of it is still in flight when the clock moves).
    forger(net).put(encode_state(state_of("r2", kept.seq + 1200)))
    wait_until(lambda: a.dropped["seq_jump"] == 1, TIMEOUT_S, what="a jump of 1200 dropped at once")
    assert a.snapshot()["r2"].state == kept
    clock.advance(60.0)
    send_r2.seq += 1200  # r2's next state is 1201 ahead: 60 s at 20 Hz
    last = latest_state_arrived(a, send_r2)
    assert a.snapshot()["r2"].state == last and last.seq > kept.seq + 1200
    assert counted(a) == {"seq_jump": 1}


# --- PeerBus._keep on a manual clock ----------------------------------------------------------

TICK_S = 1 / 16
"""The fed sender's period on the manual clock: exact in binary, so times add up exactly."""


class Feed:
    """Hands r2's states to a bus's ``_keep`` as its sample callback would, on a ``ManualClock``
    (the bus itself hears nothing over Zenoh: it does not subscribe)."""

    def __init__(self, net: Net) -> None:
        self.clock = ManualClock(start_monotonic_s=0.0, start_wall_s=1.75e9)
        self.bus = net.hub("a", clock=self.clock, subscribe=False)

    def __call__(self, seq: int, *, stamp_s: float | None = None, ahead_s: float = 0.0,
                 pos: tuple[float, float, float] = (1.0, 1.0, -5.0)) -> AgentState:
        """r2's state ``seq`` arrives now, stamped ``stamp_s`` or else our wall clock plus
        ``ahead_s`` (a sender in sync, or whose clock is off by that much)."""
        if stamp_s is None:
            stamp_s = self.clock.wall_s() + ahead_s
        state = state_of("r2", seq, stamp_s=stamp_s, pos_ned_m=pos)
        self.bus._keep(state)
        return state

    @property
    def kept(self) -> AgentState:
        return self.bus.snapshot()["r2"].state

    def until_kept(self, seqs: range, *, ahead_s: float = 0.0, between: AgentState | None = None,
                   for_s: float | None = None) -> float | None:
        """Feed ``seqs`` one a tick (each after a copy of ``between``, if given) until one of them
        is kept, or for ``for_s``; return when it was kept after the first [s], or None."""
        start_s = self.clock.monotonic_s()
        for seq in seqs:
            if for_s is not None and self.clock.monotonic_s() - start_s >= for_s:
                return None
            if between is not None:
                self.bus._keep(between)
            state = self(seq, ahead_s=ahead_s)
            if self.kept == state:
                return self.clock.monotonic_s() - start_s
            self.clock.advance(TICK_S)
        return None

    def run_for(self, seqs: range, for_s: float) -> None:
        """A sender in sync, kept state by state, for ``for_s``; then one tick passes."""
        start_s = self.clock.monotonic_s()
        for seq in seqs:
            state = self(seq)
            assert self.kept == state
            self.clock.advance(TICK_S)
            if self.clock.monotonic_s() - start_s >= for_s:
                return


def test_a_forged_first_state_is_replaced_exactly_when_the_dropped_run_spans_resync_after_s(
    net: Net, caplog: pytest.LogCaptureFixture,
):
    caplog.set_level(logging.WARNING, logger=LOGGER)
    feed = Feed(net)
    feed(FORGED_SEQ, pos=FORGED_POS)
    assert feed.kept.seq == FORGED_SEQ
    assert feed.until_kept(range(1, 1000)) == RESYNC_AFTER_S
    ticks = round(RESYNC_AFTER_S / TICK_S)
    assert feed.kept.seq == 1 + ticks
    assert feed.bus.dropped["stale_seq"] == ticks
    (warning,) = resyncs(caplog)
    assert f"'r2' resynchronised: kept its seq {1 + ticks} " in warning
    assert f"in place of seq {FORGED_SEQ} " in warning
    # From then on the real stream is kept state by state, and the forgery is a seq jump.
    feed.clock.advance(TICK_S)
    feed(feed.kept.seq + 1)
    feed(FORGED_SEQ, pos=FORGED_POS)
    assert feed.kept.seq == 2 + ticks and feed.bus.dropped["seq_jump"] == 1


def test_a_resynchronisation_needs_a_few_states_not_only_time(net: Net):
    feed = Feed(net)
    feed(FORGED_SEQ)
    for seq in range(1, RESYNC_MIN_STATES):  # a second apart: long enough, but too few
        feed(seq)
        assert feed.kept.seq == FORGED_SEQ
        feed.clock.advance(RESYNC_AFTER_S)
    feed(RESYNC_MIN_STATES)
    assert feed.kept.seq == RESYNC_MIN_STATES


@pytest.mark.parametrize("stray", ["a low seq", "a huge seq", "a stamp ahead"])
@pytest.mark.parametrize("when", ["half-way", "as the run completes"])
def test_one_stray_message_in_the_run_is_never_kept_and_puts_it_off_by_at_most_resync_after_s(
    net: Net, stray: str, when: str,
):
    stray_pos = (-7.0, -7.0, -7.0)
    feed = Feed(net)
    feed(FORGED_SEQ, pos=FORGED_POS)
    before_s = RESYNC_AFTER_S / 2 if when == "half-way" else RESYNC_AFTER_S
    assert feed.until_kept(range(100, 1000), for_s=before_s) is None
    # The last two would continue the run but for rules 4 and 5 between the run's states.
    if stray == "a low seq":
        feed(1, pos=stray_pos)
    elif stray == "a huge seq":
        feed(FORGED_SEQ - 1, pos=stray_pos)
    else:
        feed(150, ahead_s=MAX_STAMP_AHEAD_S - 0.5, pos=stray_pos)
    assert feed.kept.pos_ned_m == FORGED_POS
    feed.clock.advance(TICK_S)
    taken_s = feed.until_kept(range(200, 1000))
    assert taken_s is not None and taken_s <= RESYNC_AFTER_S
    assert feed.kept.seq >= 200


def test_copies_of_a_kept_forgery_do_not_hold_the_resynchronisation_back(net: Net):
    feed = Feed(net)
    forgery = feed(FORGED_SEQ, pos=FORGED_POS)
    # The forger repeats its one message before each of r2's states.
    assert feed.until_kept(range(1, 1000), between=forgery) == RESYNC_AFTER_S
    assert feed.kept.pos_ned_m != FORGED_POS


def test_reordering_however_long_it_goes_on_never_resynchronises(
    net: Net, caplog: pytest.LogCaptureFixture,
):
    caplog.set_level(logging.WARNING, logger=LOGGER)
    feed = Feed(net)
    late = top = 0
    # 125 s: of every ten states the newest comes first and the other nine late, in order (a
    # run of nine agreeing drops, 0.56 s long), half the time with two of them swapped.
    for n, base in enumerate(range(0, 2000, 10)):
        others = list(range(base + 1, base + 10))
        if n % 2:
            others[3], others[4] = others[4], others[3]
        for seq in (base + 10, *others):
            feed(seq)
            late += seq < top
            top = max(top, seq)
            assert feed.kept.seq == top
            feed.clock.advance(TICK_S)
    assert feed.bus.dropped["stale_seq"] == late == 1800
    assert resyncs(caplog) == []


@pytest.mark.parametrize("clock_step_s", [0.0, -100.0])
def test_a_restart_whose_token_never_went_is_followed_after_resync_after_s(
    net: Net, clock_step_s: float,
):
    # A new session took r2's token over before the old one's lapsed: Zenoh reports no DELETE
    # nor PUT, so only the resynchronisation recognises it, whichever way its clock went.
    feed = Feed(net)
    feed.run_for(range(4000, 5000), 2.0)
    old = feed.kept
    assert feed.until_kept(range(1, 1000), ahead_s=clock_step_s) == RESYNC_AFTER_S
    assert feed.kept.seq < old.seq
    assert feed.bus.dropped["stale_seq"] == round(RESYNC_AFTER_S / TICK_S)


def test_a_sender_whose_clock_steps_back_is_dropped_as_replayed_then_resynchronised(net: Net):
    feed = Feed(net)
    feed.run_for(range(1, 1000), 1.0)
    # Its seq goes on from 17; its stamps are 100 s back from now on.
    assert feed.until_kept(range(17, 1000), ahead_s=-100.0) == RESYNC_AFTER_S
    assert feed.bus.dropped["replayed"] == round(RESYNC_AFTER_S / TICK_S)
    feed.clock.advance(TICK_S)
    next_seq = feed.kept.seq + 1
    assert feed(next_seq, ahead_s=-100.0) == feed.kept


def test_the_bounds_of_each_rule(net: Net):
    feed = Feed(net)
    feed(100)
    # Rule 4: up to MAX_SEQ_RATE_HZ * (t + 1 s) past the kept seq, t after it arrived.
    allowed = round(MAX_SEQ_RATE_HZ * 1.0)
    feed(100 + allowed + 1)
    assert feed.kept.seq == 100 and feed.bus.dropped["seq_jump"] == 1
    feed(100 + allowed)
    assert feed.kept.seq == 100 + allowed
    feed.clock.advance(60.0)  # a partition: 60 s at 20 Hz is 1200 seqs, far inside 61 000
    feed(feed.kept.seq + 1200)
    assert feed.kept.seq == 100 + allowed + 1200
    feed.clock.advance(60.0)
    feed(FORGED_SEQ)
    assert feed.kept.seq == 100 + allowed + 1200 and feed.bus.dropped["seq_jump"] == 2
    # Rule 1: up to MAX_STAMP_AHEAD_S ahead is kept, beyond it never.
    top = feed.kept.seq
    feed(top + 1, ahead_s=MAX_STAMP_AHEAD_S)
    assert feed.kept.seq == top + 1
    feed(top + 2, ahead_s=MAX_STAMP_AHEAD_S + 0.01)
    assert feed.kept.seq == top + 1 and feed.bus.dropped["future_stamp"] == 1
    # Rule 5: up to MAX_STAMP_BACK_S older than the kept stamp is kept, beyond it a replay.
    kept_stamp_s = feed.kept.stamp_s
    feed(top + 3, stamp_s=kept_stamp_s - MAX_STAMP_BACK_S - 0.01)
    assert feed.kept.seq == top + 1 and feed.bus.dropped["replayed"] == 1
    feed(top + 4, stamp_s=kept_stamp_s - MAX_STAMP_BACK_S)
    assert feed.kept.seq == top + 4
    # Rule 3: a duplicate.
    feed(top + 4)
    assert feed.bus.dropped["stale_seq"] == 1
    assert sum(feed.bus.dropped.values()) == 5


def test_future_stamps_never_resynchronise(net: Net):
    feed = Feed(net)
    feed(FORGED_SEQ)
    for seq in range(1, 100):  # six seconds of otherwise good states, an hour ahead
        feed(seq, ahead_s=3600.0)
        feed.clock.advance(TICK_S)
    assert feed.kept.seq == FORGED_SEQ and feed.bus.dropped["future_stamp"] == 99
