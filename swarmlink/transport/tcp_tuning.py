"""The kernel's TCP re-send timers, which decide how long one lost segment stalls the swarm bus.

Zenoh carries the agents' states over TCP links. When a segment is lost, every message behind it
waits for the re-send (head-of-line blocking), and Linux re-sends after its retransmission
timeout: at least ``tcp_rto_min`` (200 ms by default), doubled at each loss of the same segment,
up to ``tcp_rto_max`` (120 s). At 30 % random loss a segment is lost four times in a row about
once in a hundred, and the stall is then 3.2 s; a link cut for 10 s is heard again only at the
next re-send, seconds after it healed. Both timers are per machine (per network namespace)
sysctls on Linux 6.15 and later: ``LOSSY_LINK_SYSCTLS`` are the values measured best
(``bench/bench_faults.py --tcp-tuned``, docs/swarm-bus.md#the-swarm-bus-under-loss); 1000 ms is the
lowest ``tcp_rto_max_ms`` the kernel accepts.

This module only reads the timers and says what to set: changing a machine's TCP stack is the
operator's decision (``sysctl -w``, or ``/etc/sysctl.d``), never a side effect of starting an
agent.
"""

from __future__ import annotations

import ipaddress
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Final

__all__ = ["LOSSY_LINK_SYSCTLS", "all_loopback", "retransmit_advice", "untuned_timers"]

LOSSY_LINK_SYSCTLS: Final[Mapping[str, int]] = {
    "net.ipv4.tcp_rto_min_us": 20_000,
    "net.ipv4.tcp_rto_max_ms": 1_000,
}
"""What a machine on a lossy link should run with: re-send a lost segment after 20 ms at
least (instead of 200), and never wait more than 1 s for one (instead of 120)."""


def untuned_timers(proc_sys: Path = Path("/proc/sys")) -> dict[str, int]:
    """The timers of ``LOSSY_LINK_SYSCTLS`` that this machine sets higher, with their values.

    A timer the kernel does not have (not Linux, or older than 6.15) is left out: there is
    nothing to read, and docs/swarm-bus.md says what to do on such a kernel (``ip route ... rto_min``).
    """
    higher: dict[str, int] = {}
    for name, wanted in LOSSY_LINK_SYSCTLS.items():
        try:
            value = int((proc_sys / name.replace(".", "/")).read_text().split()[0])
        except (OSError, ValueError, IndexError):
            continue
        if value > wanted:
            higher[name] = value
    return higher


def retransmit_advice(proc_sys: Path = Path("/proc/sys")) -> str | None:
    """One line for the log when this machine's TCP timers would stall a lossy link, else None."""
    higher = untuned_timers(proc_sys)
    if not higher:
        return None
    now = ", ".join(f"{name} = {value}" for name, value in higher.items())
    settings = " ".join(f"{name}={value}" for name, value in LOSSY_LINK_SYSCTLS.items())
    return (f"this machine's TCP re-send timers ({now}) let one lost segment stall the swarm "
            f"bus for seconds over a lossy radio; on a lossy link run 'sysctl -w {settings}' "
            "(docs/swarm-bus.md, The swarm bus under loss)")


def all_loopback(endpoints: Iterable[str]) -> bool:
    """Every Zenoh endpoint (``proto/host:port[?...]``) is on this machine's loopback: the
    bus never crosses a real link, so its TCP timers do not matter."""
    for endpoint in endpoints:
        address = endpoint.split("/", 1)[-1].split("?", 1)[0].split("#", 1)[0]
        host = address.rsplit(":", 1)[0].strip("[]")
        if host == "localhost":
            continue
        try:
            if not ipaddress.ip_address(host).is_loopback:
                return False
        except ValueError:
            return False  # a name or a wildcard: it may well be a real link
    return True
