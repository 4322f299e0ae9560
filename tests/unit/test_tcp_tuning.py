"""When swarmlink tells an operator to tune the machine's TCP re-send timers
(swarmlink/transport/tcp_tuning.py): only for a bus that leaves the machine, and only for
timers above the values measured best."""

from __future__ import annotations

from pathlib import Path

import pytest

from swarmlink.transport.tcp_tuning import (
    LOSSY_LINK_SYSCTLS,
    all_loopback,
    retransmit_advice,
    untuned_timers,
)


def proc_sys(tmp_path: Path, **values: int) -> Path:
    """A /proc/sys with the given net.ipv4 timers (name without the prefix)."""
    folder = tmp_path / "net" / "ipv4"
    folder.mkdir(parents=True)
    for name, value in values.items():
        (folder / name).write_text(f"{value}\n")
    return tmp_path


def test_the_kernel_defaults_are_named_with_what_to_set(tmp_path):
    root = proc_sys(tmp_path, tcp_rto_min_us=200_000, tcp_rto_max_ms=120_000)
    assert untuned_timers(root) == {"net.ipv4.tcp_rto_min_us": 200_000,
                                    "net.ipv4.tcp_rto_max_ms": 120_000}
    advice = retransmit_advice(root)
    assert advice is not None
    assert "net.ipv4.tcp_rto_max_ms = 120000" in advice
    assert "sysctl -w net.ipv4.tcp_rto_min_us=20000 net.ipv4.tcp_rto_max_ms=1000" in advice


def test_tuned_or_absent_timers_give_no_advice(tmp_path):
    tuned = proc_sys(tmp_path / "tuned", **{k.rsplit(".", 1)[1]: v for k, v in LOSSY_LINK_SYSCTLS.items()})
    assert untuned_timers(tuned) == {} and retransmit_advice(tuned) is None
    # An older kernel without tcp_rto_max_ms: only what it has is judged.
    old = proc_sys(tmp_path / "old", tcp_rto_min_us=200_000)
    assert untuned_timers(old) == {"net.ipv4.tcp_rto_min_us": 200_000}
    # Not Linux (nothing to read): nothing to say.
    assert retransmit_advice(tmp_path / "nothing") is None


@pytest.mark.parametrize("endpoints, loopback", [
    (["tcp/127.0.0.1:7447"], True),
    (["tcp/[::1]:7447", "udp/localhost:7447", "tcp/127.0.0.5:0?rel=0"], True),
    (["tcp/127.0.0.1:7447", "tcp/198.18.0.10:7447"], False),
    (["tcp/[::]:7447"], False),  # every interface
    (["tcp/ground.local:7447"], False),  # a name may be anywhere
])
def test_only_a_bus_on_loopback_counts_as_never_crossing_a_link(endpoints, loopback):
    assert all_loopback(endpoints) is loopback
