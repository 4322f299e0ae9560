"""Free loopback ports for tests and benchmarks: blocks of consecutive UDP ports, single TCP ports.

The mock's CLI and ``swarmlink run`` take a first port and add the vehicle index, so tests need
blocks of consecutive free ports; the OS only hands out single ones. Every port returned here:

* was free on 127.0.0.1 when probed (UDP or TCP, as asked);
* lies below Linux's ephemeral range, where the OS picks ports for ``bind(port 0)`` (Zenoh's
  ``tcp/127.0.0.1:0`` listeners) and for outgoing sockets, so the OS cannot hand it to someone
  else between the probe and the caller's bind;
* is never one of PX4's and QGroundControl's default ports, which something else may be using;
* is never handed out twice in one process: ports handed out earlier may not be bound yet (their
  processes start later), so probing alone could give two callers overlapping ports.
"""

from __future__ import annotations

import random
import socket
from collections.abc import Iterable
from pathlib import Path

__all__ = ["PX4_SITL_DEFAULT_PORTS", "free_tcp_port", "free_udp_port_block"]

PX4_SITL_DEFAULT_PORTS = frozenset({14540, 14550, 14580, 18570})
"""Never bound by a test: PX4 SITL's onboard and GCS ports, QGroundControl's, the simulator's."""

_PORT_LOW = 20_000


def _ephemeral_low() -> int:
    """The first port of the OS's ephemeral range (Linux's default, 32768, if unreadable)."""
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32_768


_PORT_HIGH = max(_PORT_LOW + 4_096, min(32_768, _ephemeral_low()))
"""Ports handed out are in ``_PORT_LOW .. _PORT_HIGH - 1``."""

_handed_out: set[int] = set()


def _is_free(kind: socket.SocketKind, port: int) -> bool:
    with socket.socket(socket.AF_INET, kind) as sock:
        try:
            sock.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _free_block(kind: socket.SocketKind, count: int, avoid: Iterable[int]) -> int:
    if count < 1:
        raise ValueError(f"count must be >= 1; got {count}")
    avoid = frozenset(avoid)
    rng = random.Random()
    for _ in range(500):
        base = rng.randrange(_PORT_LOW, _PORT_HIGH - count + 1)
        block = range(base, base + count)
        if any(p in PX4_SITL_DEFAULT_PORTS or p in avoid or p in _handed_out for p in block):
            continue
        if all(_is_free(kind, p) for p in block):
            _handed_out.update(block)
            return base
    protocol = "UDP" if kind == socket.SOCK_DGRAM else "TCP"
    raise RuntimeError(f"no block of {count} free {protocol} ports found on 127.0.0.1 in "
                       f"{_PORT_LOW}..{_PORT_HIGH - 1}")


def free_udp_port_block(count: int, avoid: Iterable[int] = ()) -> int:
    """Return a base port such that base .. base+count-1 are free loopback UDP ports.

    ``count=1`` gives a single port. Never returns a port in ``avoid`` (see the module for the
    rest of what the ports satisfy).

    Raises:
        RuntimeError: if no free block was found after many attempts.
    """
    return _free_block(socket.SOCK_DGRAM, count, avoid)


def free_tcp_port(avoid: Iterable[int] = ()) -> int:
    """Return a free loopback TCP port (for a Zenoh ``tcp/`` or ``tls/`` listener), not in ``avoid``.

    Raises:
        RuntimeError: if no free port was found after many attempts.
    """
    return _free_block(socket.SOCK_STREAM, 1, avoid)
