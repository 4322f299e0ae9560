"""Free loopback UDP ports for tests and benchmarks: single ports and consecutive blocks.

The mock's CLI and ``swarmlink run`` take a first port and add the vehicle index, so tests need
blocks of consecutive free ports; the OS only hands out single ones. Nothing returned here
overlaps PX4's and QGroundControl's default ports, which something else may be using.
"""

from __future__ import annotations

import random
import socket
from collections.abc import Iterable

PX4_SITL_DEFAULT_PORTS = frozenset({14540, 14550, 14580, 18570})
"""Never bound by a test: PX4 SITL's onboard and GCS ports, QGroundControl's, the simulator's."""


def _udp_port_is_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        try:
            sock.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_udp_port_block(count: int, avoid: Iterable[int] = ()) -> int:
    """Return a base port such that base .. base+count-1 are free loopback UDP ports.

    The mock's CLI takes a first port and adds the vehicle index, so a block of
    consecutive ports is needed; the OS only hands out single ports. The candidate base
    comes from the OS (bind port 0) and the rest of the block is probed. Never returns a
    block overlapping the PX4/QGC default ports or ``avoid``.

    Raises:
        RuntimeError: if no free block was found after many attempts.
    """
    rng = random.Random()
    avoid = frozenset(avoid)
    for _ in range(200):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.bind(("127.0.0.1", 0))
            base = sock.getsockname()[1]
        if rng.random() < 0.5:
            # Ephemeral ports are handed out near each other; also try a random
            # region so that two blocks asked for in a row do not collide.
            base = rng.randrange(20000, 60000 - count)
        block = range(base, base + count)
        if base + count > 65535:
            continue
        if any(p in PX4_SITL_DEFAULT_PORTS or p in avoid for p in block):
            continue
        if all(_udp_port_is_free(p) for p in block):
            return base
    raise RuntimeError(f"no block of {count} free UDP ports found on 127.0.0.1")
