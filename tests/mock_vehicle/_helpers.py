"""Shared helpers for the black-box tests of the mock vehicle.

These tests treat ``python -m mock_vehicle`` as a peer: they start it as a subprocess on
free loopback UDP ports and talk to it only over MAVLink, through its documented command
line and its ``--truth`` JSON-lines output. Nothing here imports ``mock_vehicle``.

What this module must not do: sleep to "let things settle". Every wait is a
``wait_until`` with a deadline and a message saying what was still false.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from ports import PX4_SITL_DEFAULT_PORTS, free_udp_port_block
from waiting import wait_until  # tests/ is on sys.path (tests/conftest.py)

__all__ = [
    "PX4_SITL_DEFAULT_PORTS",
    "MockProcess",
    "free_udp_port_block",
    "read_truth",
    "horizontal_distance_m",
    "start_mock",
    "truth_for",
    "wait_until",
]


@dataclass
class MockProcess:
    """A running ``python -m mock_vehicle`` and what it was started with."""

    proc: subprocess.Popen[bytes]
    argv: list[str]
    count: int
    first_sysid: int
    onboard_port: int
    bind_port: int
    truth_path: Path | None
    stdout_path: Path
    stderr_path: Path
    stopped: bool = field(default=False)

    def sysid(self, k: int) -> int:
        return self.first_sysid + k

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stderr_text(self) -> str:
        try:
            return self.stderr_path.read_text(errors="replace")
        except FileNotFoundError:
            return ""

    def describe(self) -> str:
        """The command line and the tail of stderr, for failure messages."""
        tail = self.stderr_text()[-3000:]
        return f"command: {' '.join(self.argv)}\nreturncode: {self.proc.poll()}\nstderr tail:\n{tail}"

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """SIGINT the process group, then SIGKILL it if it has not exited in ``timeout_s``.

        Returns the exit code after SIGINT, or None if it had to be killed.
        """
        if self.stopped:
            return self.proc.returncode
        self.stopped = True
        if self.proc.poll() is not None:
            return self.proc.returncode
        try:
            os.killpg(self.proc.pid, signal.SIGINT)
        except ProcessLookupError:
            return self.proc.wait()
        try:
            return self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            try:
                os.killpg(self.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self.proc.wait(timeout=timeout_s)
            return None


def start_mock(
    tmp_dir: Path,
    count: int,
    first_sysid: int,
    params: dict[str, float] | None = None,
    truth: bool = True,
    extra_args: Sequence[str] = (),
    log_level: str = "INFO",
    onboard_port: int | None = None,
) -> MockProcess:
    """Start ``python -m mock_vehicle`` on free loopback ports with ``--no-gcs``.

    The vehicle's onboard/API ports (where it sends, where the test client listens)
    and its bind ports (where it listens) are two free blocks of ``count`` ports; pass
    ``onboard_port`` to make several processes send to one client port.
    """
    if onboard_port is None:
        onboard_port = free_udp_port_block(count)
    bind_port = free_udp_port_block(count, avoid=range(onboard_port, onboard_port + count))
    truth_path = tmp_dir / "truth.jsonl" if truth else None
    argv = [
        sys.executable,
        "-m",
        "mock_vehicle",
        "--count",
        str(count),
        "--sysid",
        str(first_sysid),
        "--onboard-port",
        str(onboard_port),
        "--bind-port",
        str(bind_port),
        "--no-gcs",
        "--log-level",
        log_level,
    ]
    for name, value in (params or {}).items():
        argv += ["--param", f"{name}={value}"]
    if truth_path is not None:
        argv += ["--truth", str(truth_path)]
    argv += list(extra_args)
    stdout_path = tmp_dir / "mock_stdout.txt"
    stderr_path = tmp_dir / "mock_stderr.txt"
    with open(stdout_path, "wb") as out, open(stderr_path, "wb") as err:
        proc = subprocess.Popen(
            argv,
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=err,
            # Own process group, so teardown can signal the mock and anything it spawns.
            start_new_session=True,
            cwd=Path(__file__).resolve().parents[2],
        )
    return MockProcess(
        proc=proc,
        argv=argv,
        count=count,
        first_sysid=first_sysid,
        onboard_port=onboard_port,
        bind_port=bind_port,
        truth_path=truth_path,
        stdout_path=stdout_path,
        stderr_path=stderr_path,
    )


def read_truth(path: Path) -> list[dict[str, object]]:
    """Parse the mock's ``--truth`` JSON lines; a partly written last line is skipped."""
    records: list[dict[str, object]] = []
    try:
        text = path.read_text()
    except FileNotFoundError:
        return records
    for line in text.splitlines():
        line = line.strip()
        if not line:
            continue
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            continue  # the writer may be mid-line
    return records


def truth_for(records: list[dict[str, object]], sysid: int) -> list[dict[str, object]]:
    """The records of one vehicle, in file order."""
    return [r for r in records if r.get("sysid") == sysid]


def horizontal_distance_m(a: tuple[float, float], b: tuple[float, float]) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])
