"""The launcher's children: a niced child runs niced, and so does its session's scheduling
group, without which its niceness counts only against its own threads (Linux autogroups)."""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

from swarmlink.processes import ProcessRegistry

# The group's niceness is set just after the child starts: the probe reads it a moment later.
PROBE = ("import json, os, time; time.sleep(0.3); g = '/proc/self/autogroup'; "
         "print(json.dumps({'nice': os.nice(0), 'group': open(g).read() if os.path.exists(g) else None}))")


def _run(tmp_path: Path, name: str, nice: int) -> dict:
    registry = ProcessRegistry(tmp_path, time.monotonic())
    child = registry.start(name, [sys.executable, "-c", PROBE], capture_stdout=True, nice=nice)
    assert child.popen.wait(timeout=30) == 0
    registry.poll(child)
    return json.loads((tmp_path / f"{name}.out").read_text())


def test_a_niced_child_and_its_session_group_run_at_that_niceness(tmp_path: Path):
    base = os.nice(0)
    plain = _run(tmp_path, "plain", 0)
    niced = _run(tmp_path, "niced", 7)
    assert plain["nice"] == base
    assert niced["nice"] == min(base + 7, 19)
    assert (tmp_path / "niced.cmd").read_text().startswith("nice -n 7 ")
    if niced["group"] is not None:  # a kernel with autogroups: each session is its own group
        assert niced["group"].split()[-2:] == ["nice", "7"], niced["group"]
        assert plain["group"].split()[-2:] == ["nice", "0"], plain["group"]
        assert niced["group"].split()[0] != plain["group"].split()[0]
