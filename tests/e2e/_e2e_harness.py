"""The e2e harness: ``swarmlink run`` as a real process tree on loopback (fixtures in conftest).

``launch(argv)`` starts ``python -m swarmlink ...`` in its own session (so a stray signal in
the test cannot reach the pytest process, and teardown can kill the whole group), records it,
and at teardown SIGINTs, waits, then SIGKILLs whatever is left, including the launcher's own
children listed in its ``pids.json`` (the pattern of zenoh-python's ``tests/examples_check.py``).

Ports: every test takes fresh ``port_bases(n)`` from ``tests/ports.py``: below Linux's ephemeral
range (32768..), where Zenoh's port-0 listeners live, and never PX4's defaults (14540.., 14580..,
14550, 18570..).
"""

from __future__ import annotations

import functools
import json
import os
import signal
import subprocess
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

import waiting  # tests/ is on sys.path (tests/conftest.py)
from ports import free_udp_port_block

REPO = Path(__file__).resolve().parents[2]

wait_until = functools.partial(waiting.wait_until, poll_s=0.05)
"""``waiting.wait_until`` polling every 50 ms: the e2e predicates read growing files (truth
logs, ``bus.json``) while the flight runs, and should not compete with it for the CPU."""


@pytest.fixture
def port_bases() -> Callable[[int], tuple[int, int]]:
    """``port_bases(n)`` -> (onboard base, mock bind base), each n consecutive free UDP ports.

    ``ports.free_udp_port_block`` never hands a port out twice, so the two blocks, and those of
    earlier calls in the same test (not bound yet: their processes start later), do not overlap.
    """

    def pick(count: int) -> tuple[int, int]:
        return free_udp_port_block(count), free_udp_port_block(count)

    return pick


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def recorded_pids(run_dir: Path) -> dict[str, int]:
    """The launcher's children as recorded in ``run_dir/pids.json`` ({} before it exists)."""
    try:
        data = json.loads((run_dir / "pids.json").read_text())
    except (OSError, ValueError):
        return {}
    return {str(k): int(v) for k, v in data.get("children", {}).items()}


@dataclass
class Launched:
    """One ``python -m swarmlink ...`` process of a test."""

    popen: subprocess.Popen[str]
    run_dir: Path | None

    def finish(self, timeout_s: float) -> tuple[int, str, str]:
        """Wait for the exit; returns (code, stdout, stderr)."""
        try:
            out, err = self.popen.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(self.popen.pid, signal.SIGINT)
            out, err = self.popen.communicate(timeout=60)
            pytest.fail(f"swarmlink did not exit within {timeout_s:g} s; stderr:\n{err[-4000:]}")
        return self.popen.returncode, out, err


@pytest.fixture
def launch() -> Iterator[Callable[..., Launched]]:
    """Factory: ``launch(argv, run_dir=None, module="swarmlink")`` starts ``python -m MODULE *argv``
    (``module="mock_vehicle"`` for a stand-alone fleet)."""
    started: list[Launched] = []

    def start(argv: list[str], run_dir: Path | None = None, module: str = "swarmlink") -> Launched:
        popen = subprocess.Popen(
            [sys.executable, "-m", module, *argv], cwd=REPO, text=True,
            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            start_new_session=True,
        )
        item = Launched(popen, run_dir)
        started.append(item)
        return item

    yield start
    for item in started:
        if item.popen.poll() is None:
            os.killpg(item.popen.pid, signal.SIGINT)
            try:
                item.popen.communicate(timeout=60)
            except subprocess.TimeoutExpired:
                os.killpg(item.popen.pid, signal.SIGKILL)
                item.popen.communicate()
        # A process that exited but was never finished (its test failed first) still holds its
        # pipes; left to the garbage collector they fail whichever test runs then.
        for stream in (item.popen.stdout, item.popen.stderr):
            if stream is not None and not stream.closed:
                stream.close()
        # The launcher's children are in sessions of their own: kill any it left behind.
        if item.run_dir is not None:
            for pid in recorded_pids(item.run_dir).values():
                if pid_alive(pid):
                    try:
                        os.killpg(pid, signal.SIGKILL)
                    except (ProcessLookupError, PermissionError):
                        pass
