"""Shutdown never fails a good flight: closing the bus on a cut network logs, never raises."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import time

import pytest

from _netns import Namespace

pytestmark = pytest.mark.faults

# Inside the namespace: a router and two agents' buses. Once the test has cut the network, the
# publisher's close and the router's wait on Zenoh (measured: ZError "close operation timed
# out!" after 10 s): each is left after 3 s, and the process must still exit 0 (Python's own
# shutdown would abort it inside Zenoh's native code, -6).
_SCRIPT = textwrap.dedent("""
    import logging, sys, time
    from swarmlink.clock import MonotonicClock
    from swarmlink.messages import AgentState
    from swarmlink.transport.zenoh_bus import (PeerBus, Router, exit_if_a_close_was_abandoned,
                                               zenoh_config)

    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    clock = MonotonicClock()
    router = Router("tcp/127.0.0.1:0")
    config = lambda: zenoh_config([router.endpoints[0]], ["tcp/127.0.0.1:0"], None)
    a = PeerBus("cut", "a", config=config(), clock=clock, peers=("a", "b"))
    b = PeerBus("cut", "b", config=config(), clock=clock, peers=("a", "b"))
    deadline = time.monotonic() + 10
    seq = 0
    while "a" not in b.snapshot() and time.monotonic() < deadline:
        seq += 1
        a.publish(AgentState(sender="a", seq=seq, stamp_s=clock.wall_s(), phase="formation",
                             pos_ned_m=(0.0, 0.0, -5.0), vel_ned_m_s=(0.0, 0.0, 0.0),
                             yaw_rad=0.0, v_share=0.0, degraded=False))
        time.sleep(0.05)
    print("heard" if "a" in b.snapshot() else "not heard", flush=True)
    b.close()
    sys.stdin.readline()  # the test cuts the network, then says go
    for _ in range(50):  # data in flight, so closing has something to wait for
        seq += 1
        a.publish(AgentState(sender="a", seq=seq, stamp_s=clock.wall_s(), phase="landed",
                             pos_ned_m=(0.0, 0.0, 0.0), vel_ned_m_s=(0.0, 0.0, 0.0),
                             yaw_rad=0.0, v_share=0.0, degraded=False))
    a.close()
    print("closed", flush=True)
    router.close()
    exit_if_a_close_was_abandoned(0)  # what swarmlink's commands do last
    sys.exit(0)
""")


def test_closing_on_a_cut_network_logs_returns_and_the_process_exits_0() -> None:
    with Namespace() as ns:
        proc = ns.popen([sys.executable, "-c", _SCRIPT], stdin=subprocess.PIPE,
                        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            assert proc.stdout is not None and proc.stdin is not None
            assert proc.stdout.readline().strip() == "heard"
            ns.cut()
            proc.stdin.write("go\n")
            proc.stdin.flush()
            started = time.monotonic()
            out, err = proc.communicate(timeout=60)
            took_s = time.monotonic() - started
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10)
    assert proc.returncode == 0, err
    assert out.strip() == "closed"
    assert "Traceback" not in err
    assert "the network is lossy or cut; nothing was lost" in err
    assert took_s < 10.0, f"closing took {took_s:.1f} s"
