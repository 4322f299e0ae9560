"""``swarmlink run --px4-sitl`` when PX4 does not come up: it says which instance, stops
everything it started and exits 1. The "PX4" here is a stand-in build whose binary dies at once
or never becomes ready, so these run without a real PX4 (they do use PX4 SITL's truth ports
19410.. and onboard ports 14540.., as every --px4-sitl run must)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from swarmlink import px4_sitl
from swarmlink.launcher import LaunchError, RunOptions, run_mission
from swarmlink.mission import load_mission

REPO = Path(__file__).resolve().parents[2]
FIG3 = REPO / "missions" / "paper-fig3.yaml"

pytestmark = pytest.mark.e2e


def stand_in_build(root: Path, script: str) -> Path:
    (root / "bin").mkdir(parents=True)
    (root / "etc" / "init.d-posix").mkdir(parents=True)
    (root / "etc" / "init.d-posix" / "rcS").write_text("#!/bin/sh\n")
    px4 = root / "bin" / "px4"
    px4.write_text("#!/bin/sh\n" + script)
    px4.chmod(0o755)
    return root


@pytest.fixture(autouse=True)
def px4_ports_free():
    for k in range(3):
        if px4_sitl.instance_running(k) or px4_sitl.taken_ports(k):
            pytest.skip(f"PX4 SITL instance {k} or its ports are in use on this machine")


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"


def test_an_instance_that_dies_at_boot_is_named_and_the_run_exits_1(tmp_path):
    # Instance 1 dies; the others would boot forever.
    build = stand_in_build(tmp_path / "b", 'case "$2" in 1) echo "ERROR [px4] boom"; exit 7;; '
                                           '*) exec sleep 300;; esac\n')
    run_dir = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "swarmlink", "run", str(FIG3), "--px4-sitl",
                           str(build), "--run-dir", str(run_dir), "-q"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1, proc.stderr
    assert "PX4 instance 1 (vehicle r2) exited with 7 before it was ready" in proc.stderr
    assert "boom" in proc.stderr  # the tail of its console
    assert "Traceback" not in proc.stderr
    children = json.loads((run_dir / "pids.json").read_text())["children"]
    assert sorted(children) == ["px4-0", "px4-1", "px4-2"]  # no agent was started
    assert not [name for name, pid in children.items() if alive(pid)]
    # Each instance ran in its own folder with its own home.
    cmd = (run_dir / "px4-0.cmd").read_text().split()
    assert cmd[1:3] == ["-i", "0"] and cmd[0] == str(run_dir / "px4-bin" / "px4")


def test_px4_params_are_in_every_instances_environment_at_boot(tmp_path):
    # PX4's rcS sets every PX4_PARAM_NAME of its environment: the stand-in shows its own.
    # Each prints its own at once; instance 0 then exits (which ends the run) 2 s later, so the
    # others are not stopped before they have printed.
    build = stand_in_build(tmp_path / "b", 'env | grep "^PX4_PARAM_" | sort\n'
                                           'case "$2" in 0) sleep 2; exit 7;; *) exec sleep 300;; esac\n')
    run_dir = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "swarmlink", "run", str(FIG3), "--px4-sitl",
                           str(build), "--run-dir", str(run_dir), "-q", "--px4-param",
                           "MPC_LAND_SPEED=1.5", "COM_DISARM_LAND=0.5"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1, proc.stderr
    for k in range(3):
        console = (run_dir / f"px4-{k}.out").read_text()
        assert "PX4_PARAM_COM_DISARM_LAND=0.5\nPX4_PARAM_MPC_LAND_SPEED=1.5" in console, console


def test_instances_not_ready_in_time_are_named_and_stopped(tmp_path):
    build = stand_in_build(tmp_path / "b", "exec sleep 300\n")
    mission = load_mission(str(FIG3))
    run_dir = tmp_path / "run"
    with pytest.raises(LaunchError, match=r"PX4 instances not ready to arm within 2 s: "
                       r"0 \(r1, not heard\), 1 \(r2, not heard\), 2 \(r3, not heard\)"):
        run_mission(mission, RunOptions(px4_sitl=str(build), run_dir=str(run_dir),
                                        px4_ready_timeout_s=2.0))
    children = json.loads((run_dir / "pids.json").read_text())["children"]
    assert not [name for name, pid in children.items() if alive(pid)]


def test_a_taken_port_of_an_instance_is_named_before_anything_starts(tmp_path):
    import socket

    build = stand_in_build(tmp_path / "b", "exec sleep 300\n")
    run_dir = tmp_path / "run"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 18572))  # instance 2's GCS link port
        with pytest.raises(LaunchError, match=r"PX4 instance 2 \(vehicle r3\) needs UDP ports "
                           r"that are taken: PX4 GCS link 18572"):
            run_mission(load_mission(str(FIG3)),
                        RunOptions(px4_sitl=str(build), run_dir=str(run_dir)))
    assert not (run_dir / "pids.json").exists()
