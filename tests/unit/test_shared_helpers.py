"""The shared test helpers every folder imports: ``waiting.wait_until`` and ``ports``."""

from __future__ import annotations

import socket
import time

import pytest

import ports  # tests/ is on sys.path (tests/conftest.py)
from ports import PX4_SITL_DEFAULT_PORTS, free_tcp_port, free_udp_port_block
from waiting import wait_until

# -- wait_until --


def test_wait_until_returns_the_first_truthy_value_and_pumps_before_every_try():
    calls: list[str] = []
    values = iter([0, None, [], "ready", "later"])

    def predicate():
        calls.append("try")
        return next(values)

    assert wait_until(predicate, 2.0, "ready", pump=lambda: calls.append("pump"), poll_s=0.001) == "ready"
    assert calls == ["pump", "try"] * 4


def test_wait_until_raises_an_assertion_error_naming_what_was_still_false():
    start_s = time.monotonic()
    with pytest.raises(AssertionError, match=r"timed out after 0\.1 s waiting for: the moon"):
        wait_until(lambda: False, 0.1, "the moon")
    assert 0.1 <= time.monotonic() - start_s < 2.0


def test_wait_until_tries_once_more_after_the_deadline():
    # true only from the deadline on: an implementation that gives up when the deadline
    # passes during a sleep, without a last try, fails here
    start_s = time.monotonic()
    assert wait_until(lambda: time.monotonic() - start_s >= 0.05, 0.05, "the deadline", poll_s=0.02)


# -- ports --


def test_udp_blocks_are_free_below_the_ephemeral_range_and_never_handed_out_twice():
    blocks = [range(base, base + 6) for base in (free_udp_port_block(6) for _ in range(20))]
    ports_seen = [p for block in blocks for p in block]
    assert len(set(ports_seen)) == len(ports_seen), "two blocks overlap"
    for port in ports_seen:
        assert ports._PORT_LOW <= port < min(ports._PORT_HIGH, 32_768)
        assert port not in PX4_SITL_DEFAULT_PORTS
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.bind(("127.0.0.1", port))  # raises when the port is taken


def test_tcp_ports_are_free_and_distinct():
    got = [free_tcp_port() for _ in range(20)]
    assert len(set(got)) == len(got)
    for port in got:
        assert ports._PORT_LOW <= port < ports._PORT_HIGH
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
            sock.bind(("127.0.0.1", port))
            sock.listen(1)


def test_a_taken_port_and_the_avoided_ones_are_never_returned():
    first = free_udp_port_block(1)
    window = range(first, min(first + 200, ports._PORT_HIGH))
    avoid = set(range(ports._PORT_LOW, ports._PORT_HIGH)) - set(window)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as squatter:
        squatter.bind(("127.0.0.1", first))  # handed out above, and now taken as well
        for _ in range(5):
            base = free_udp_port_block(3, avoid=avoid)
            assert first < base and base + 3 <= window[-1] + 1
        assert free_tcp_port(avoid=avoid) in window
