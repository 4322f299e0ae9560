"""The e2e harness: ``swarmlink run`` as a real process tree on loopback (fixtures in conftest).

``launch(argv)`` starts ``python -m swarmlink ...`` in its own session (so a stray signal in
the test cannot reach the pytest process, and teardown can kill the whole group), records it,
and at teardown SIGINTs, waits, then SIGKILLs whatever is left, including the launcher's own
children listed in its ``pids.json`` (zenoh ``tests/examples_check.py`` pattern, STYLE.md §7).

Ports: every test takes fresh ``port_bases(n)`` below Linux's ephemeral range (32768..), where
Zenoh's port-0 listeners live, and never PX4's defaults (14540.., 14580.., 14550, 18570..).
"""

from __future__ import annotations

import json
import os
import random
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[2]
_PORT_LOW, _PORT_HIGH = 20000, 32000


def wait_until(predicate: Callable[[], object], timeout_s: float, what: str,
               interval_s: float = 0.05) -> Any:
    """Poll ``predicate`` until it returns something truthy; fail saying what was still false."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            pytest.fail(f"still false after {timeout_s:g} s: {what}")
        time.sleep(interval_s)


def _udp_range_free(base: int, count: int) -> bool:
    socks = []
    try:
        for port in range(base, base + count):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            socks.append(s)
            s.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        for s in socks:
            s.close()


@pytest.fixture
def port_bases() -> Callable[[int], tuple[int, int]]:
    """``port_bases(n)`` -> (onboard base, mock bind base), each n consecutive free UDP ports."""

    # Ranges handed out earlier in the same test are not bound yet (their processes start
    # later), so probing alone could give two runs of one test overlapping ports.
    taken: set[int] = set()

    def pick(count: int) -> tuple[int, int]:
        rng = random.Random()
        for _ in range(200):
            base = rng.randrange(_PORT_LOW, _PORT_HIGH - 2 * count - 10)
            bind = base + count + rng.randrange(1, 8)
            wanted = set(range(base, base + count)) | set(range(bind, bind + count))
            if wanted & taken:
                continue
            if _udp_range_free(base, count) and _udp_range_free(bind, count):
                taken.update(wanted)
                return base, bind
        pytest.fail("no free UDP port range found for the onboard and bind ports")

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
