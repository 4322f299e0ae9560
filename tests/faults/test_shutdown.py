"""Shutdown never fails a good flight: closing the bus on a cut network logs, never raises."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from _netns import Namespace

pytestmark = pytest.mark.faults

# Inside the namespace: a router and two agents' buses. Once the test has cut the network, the
# publisher's close times out in Zenoh (measured: ZError "close operation timed out!" after
# 10 s); the listener's is closed before the cut, so the test waits for one timeout only.
_SCRIPT = textwrap.dedent("""
    import logging, os, sys, time
    from swarmlink.clock import MonotonicClock
    from swarmlink.messages import AgentState
    from swarmlink.transport.zenoh_bus import PeerBus, Router, zenoh_config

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
    os._exit(0)  # the router would wait out its own close on the cut network: not under test
""")


def test_closing_on_a_cut_network_logs_and_returns() -> None:
    with Namespace() as ns:
        proc = ns.popen([sys.executable, "-c", _SCRIPT], stdin=subprocess.PIPE,
                        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            assert proc.stdout is not None and proc.stdin is not None
            assert proc.stdout.readline().strip() == "heard"
            ns.cut()
            proc.stdin.write("go\n")
            proc.stdin.flush()
            out, err = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10)
    assert proc.returncode == 0, err
    assert out.strip() == "closed"
    assert "Traceback" not in err
    assert "the network is lossy or cut; nothing was lost" in err
