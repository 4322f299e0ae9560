"""``swarmlink router``: a standalone Zenoh router agents on other machines meet through."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import threading
import time

from swarmlink.clock import MonotonicClock
from swarmlink.messages import AgentState
from swarmlink.transport.zenoh_bus import PeerBus, zenoh_config
from ports import free_tcp_port  # tests/ is on sys.path (tests/conftest.py)
from waiting import wait_until


def _router(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "swarmlink", "router", *args],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def _state(sender: str, seq: int) -> AgentState:
    return AgentState(sender=sender, seq=seq, stamp_s=time.time(), phase="formation",
                      pos_ned_m=(1.0, 2.0, -5.0), vel_ned_m_s=(0.0, 0.0, 0.0), yaw_rad=0.0,
                      v_share=0.5, degraded=False)


def test_agents_meet_through_the_router_and_ctrl_c_stops_it() -> None:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = _router("--listen", endpoint, "--status-every", "0.2")
    said: list[str] = []
    reader = threading.Thread(target=lambda: said.extend(iter(router.stderr.readline, "")),
                              daemon=True)
    reader.start()
    try:
        wait_until(lambda: any("listening on" in line for line in said) or router.poll() is not None,
                   15.0, "the router to listen")  # clients fail at once if it is not up yet
        clock = MonotonicClock()
        # Clients: everything they say goes through the router, so nothing else can carry it.
        config = lambda: zenoh_config([endpoint], [], None, mode="client")  # noqa: E731
        with PeerBus("field", "a", config=config(), clock=clock, peers=("a", "b")) as a, \
                PeerBus("field", "b", config=config(), clock=clock, peers=("a", "b"),
                        watch=("a",)) as b:
            seq = [0]

            def publish() -> None:
                seq[0] += 1
                a.publish(_state("a", seq[0]))

            got = wait_until(lambda: b.snapshot().get("a"), 10.0, "b to hear a through the router",
                             pump=publish, poll_s=0.05)
            assert got.state.pos_ned_m == (1.0, 2.0, -5.0)
            wait_until(lambda: any("2 sessions (2 clients)" in line for line in said), 10.0,
                       "the router to report both clients")
        router.send_signal(signal.SIGINT)
        router.wait(timeout=15)
    finally:
        if router.poll() is None:
            router.kill()
            router.wait(timeout=10)
        reader.join(timeout=5)
        router.stderr.close()
    err = "".join(said)
    assert router.returncode == 0, err
    assert f"swarmlink router: listening on {endpoint}" in err
    assert err.rstrip().endswith("swarmlink router: stopped")


def test_a_malformed_endpoint_exits_2_naming_the_flag() -> None:
    proc = _router("--listen", "nonsense")
    _, err = proc.communicate(timeout=15)
    assert proc.returncode == 2
    assert "--listen endpoint ['nonsense']" in err


def test_a_taken_port_exits_1_and_says_what_to_do() -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        proc = _router("--listen", f"tcp/127.0.0.1:{taken.getsockname()[1]}")
        _, err = proc.communicate(timeout=15)
    assert proc.returncode == 1
    assert "Address already in use" in err and "Choose another --listen" in err
