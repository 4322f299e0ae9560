"""Network namespaces with nftables faults, for tests and benches that need a real bad network.

Each ``Namespace`` is a fresh network namespace (its own loopback, nothing else) whose INPUT
hook can drop a share of the packets, or all of them, on command. Loss is made in the INPUT
hook on purpose: an OUTPUT-hook drop returns EPERM to the sender, and TCP then re-sends at once,
which hides the loss. ``tc netem`` is not in every kernel (not in this project's CI machine's);
nftables' ``numgen random mod 100 < N drop`` is.

Processes run inside with ``Namespace.popen`` (``ip netns exec``). Root is needed; ``unavailable()``
says in one line why these tests cannot run here, for ``pytest.skip``.
"""

from __future__ import annotations

import itertools
import os
import shutil
import subprocess
from collections.abc import Iterable, Sequence
from typing import Any

__all__ = ["Namespace", "unavailable"]

_TABLE = "swarmlink_faults"
_counter = itertools.count()


def unavailable() -> str | None:
    """None if namespaces with nftables can be made here, else why not (one line)."""
    if os.geteuid() != 0:
        return "needs root (network namespaces and nftables)"
    for tool in ("ip", "nft"):
        if shutil.which(tool) is None:
            return f"needs the '{tool}' command (apt-get install {'iproute2' if tool == 'ip' else 'nftables'})"
    probe = Namespace()
    try:
        probe.__enter__()
    except (OSError, subprocess.CalledProcessError) as exc:
        return f"cannot create a network namespace with nftables here: {exc}"
    finally:
        probe.close()
    return None


def _run(argv: Sequence[str]) -> None:
    subprocess.run(list(argv), check=True, capture_output=True, text=True, timeout=10)


class Namespace:
    """A fresh network namespace with loopback up and an empty nftables INPUT chain."""

    def __init__(self) -> None:
        self.name = f"swl-{os.getpid()}-{next(_counter)}"
        self._made = False

    def __enter__(self) -> Namespace:
        _run(["ip", "netns", "add", self.name])
        self._made = True
        self.exec(["ip", "link", "set", "lo", "up"])
        self.exec(["nft", "add", "table", "inet", _TABLE])
        self.exec(["nft", f"add chain inet {_TABLE} input {{ type filter hook input priority 0; }}"])
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def close(self) -> None:
        """Delete the namespace (its processes should be gone: they lose their network)."""
        if self._made:
            self._made = False
            subprocess.run(["ip", "netns", "del", self.name], capture_output=True, timeout=10)

    def exec(self, argv: Sequence[str]) -> None:
        """Run a command inside to completion; CalledProcessError if it fails."""
        _run(["ip", "netns", "exec", self.name, *argv])

    def popen(self, argv: Sequence[str], **kwargs: Any) -> subprocess.Popen[Any]:
        """Start a process inside the namespace."""
        return subprocess.Popen(["ip", "netns", "exec", self.name, *argv], **kwargs)

    def lose(self, percent: int, *, spare_udp_ports: Iterable[tuple[int, int]] = ()) -> None:
        """Drop ``percent`` % of the packets arriving on every socket (both directions, since
        both ends are inside), except UDP to or from the port ranges in ``spare_udp_ports``
        (inclusive; e.g. the MAVLink ports, to fault only the swarm bus). Replaces any rule."""
        self.heal()
        spare = ", ".join(f"{lo}-{hi}" for lo, hi in spare_udp_ports)
        if spare:
            # udp packets touching a spared port are accepted before the loss rule sees them
            self.exec(["nft", f"add rule inet {_TABLE} input udp dport {{ {spare} }} accept"])
            self.exec(["nft", f"add rule inet {_TABLE} input udp sport {{ {spare} }} accept"])
        if percent >= 100:
            self.exec(["nft", f"add rule inet {_TABLE} input drop"])
        elif percent > 0:
            self.exec(["nft", f"add rule inet {_TABLE} input numgen random mod 100 < {int(percent)} drop"])

    def cut(self) -> None:
        """Drop everything (a partition of everything inside from everything inside)."""
        self.lose(100)

    def heal(self) -> None:
        """Remove every fault rule."""
        self.exec(["nft", "flush", "chain", "inet", _TABLE, "input"])
