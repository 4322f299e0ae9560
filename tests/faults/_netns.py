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

import argparse
import itertools
import os
import shutil
import subprocess
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from swarmlink.transport.tcp_tuning import LOSSY_LINK_SYSCTLS

__all__ = ["Namespace", "parse_bench_args", "unavailable"]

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


def parse_bench_args(parser: argparse.ArgumentParser, prog: str) -> argparse.Namespace | None:
    """A fault bench's command line: ``parser``'s own flags plus ``--tcp-tuned``; None (after
    saying why on stderr, for exit code 2) where ``unavailable()`` says namespaces cannot be made."""
    parser.add_argument("--tcp-tuned", action="store_true",
                        help="run with the TCP re-send timers docs/swarm-bus.md gives a lossy link "
                             "(transport/tcp_tuning.py), set in the run's namespaces only")
    args = parser.parse_args()
    why_not = unavailable()
    if why_not is not None:
        print(f"{prog}: {why_not}", file=sys.stderr)
        return None
    return args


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

    def tune_tcp_for_loss(self) -> list[str]:
        """Set the TCP re-send timers docs/swarm-bus.md tells a machine on a lossy link to run with
        (``tcp_tuning.LOSSY_LINK_SYSCTLS``; per namespace, so the host's own stay as they are),
        those this kernel has (Linux 6.15+); returns their names."""
        have = [k for k in LOSSY_LINK_SYSCTLS if (Path("/proc/sys") / k.replace(".", "/")).exists()]
        if have:
            self.exec(["sysctl", "-q", "-w", *(f"{k}={LOSSY_LINK_SYSCTLS[k]}" for k in have)])
        return have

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


class Lan:
    """Hosts on one Ethernet segment, each a ``Namespace`` with ``eth0`` at 198.18.0.<10+k>/24
    (k in the order given), joined by veth links to a bridge in a switch namespace of its own.

    ``partition(host)`` silences a host in both directions at the switch (nftables' bridge
    family: the host's frames and the frames to it are dropped, and nobody is told), ``heal``
    undoes it. 198.18.0.0/15 is reserved for benchmarking networks (RFC 2544): it never clashes
    with a real one.
    """

    def __init__(self, hosts: Sequence[str], *, tune_tcp_for_loss: bool = False) -> None:
        self.names = tuple(hosts)
        self.tune_tcp = tune_tcp_for_loss
        """Every host runs with docs/swarm-bus.md's TCP timers for a lossy link (``Namespace``'s)."""
        self.hosts: dict[str, Namespace] = {}
        self.address = {h: f"198.18.0.{10 + k}" for k, h in enumerate(self.names)}
        self._switch = Namespace()

    def __enter__(self) -> Lan:
        try:
            self._switch.__enter__()
            sw = self._switch
            sw.exec(["ip", "link", "add", "br0", "type", "bridge"])
            sw.exec(["ip", "link", "set", "br0", "up"])
            sw.exec(["nft", "add", "table", "bridge", _TABLE])
            sw.exec(["nft", f"add chain bridge {_TABLE} forward {{ type filter hook forward priority 0; }}"])
            tag = f"{os.getpid() % 100000}"
            for k, name in enumerate(self.names):
                host = Namespace().__enter__()
                self.hosts[name] = host
                inner, outer = f"h{tag}x{k}", f"s{tag}x{k}"
                _run(["ip", "link", "add", inner, "type", "veth", "peer", "name", outer])
                _run(["ip", "link", "set", inner, "netns", host.name])
                _run(["ip", "link", "set", outer, "netns", sw.name])
                host.exec(["ip", "link", "set", inner, "name", "eth0"])
                host.exec(["ip", "addr", "add", f"{self.address[name]}/24", "dev", "eth0"])
                host.exec(["ip", "link", "set", "eth0", "up"])
                if self.tune_tcp:
                    host.tune_tcp_for_loss()
                sw.exec(["ip", "link", "set", outer, "name", f"p{k}"])
                sw.exec(["ip", "link", "set", f"p{k}", "master", "br0", "up"])
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def close(self) -> None:
        """Delete every namespace (the veth links go with them)."""
        for host in self.hosts.values():
            host.close()
        self._switch.close()

    def partition(self, name: str) -> None:
        """Cut ``name`` off from every other host, both ways, silently."""
        port = f"p{self.names.index(name)}"
        self._switch.exec(["nft", f"add rule bridge {_TABLE} forward iifname {port} drop"])
        self._switch.exec(["nft", f"add rule bridge {_TABLE} forward oifname {port} drop"])

    def heal(self) -> None:
        """End every partition."""
        self._switch.exec(["nft", "flush", "chain", "bridge", _TABLE, "forward"])
