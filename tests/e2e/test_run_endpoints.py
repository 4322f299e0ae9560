"""Where ``swarmlink run`` points each agent: PX4 SITL multi-vehicle ports and system ids.

Fast checks of the launcher's address plan (no processes); the flights are in test_run.py.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from swarmlink.cli import main
from swarmlink.launcher import RunOptions, vehicle_endpoints
from swarmlink.mission import parse_mission

FIG3 = str(Path(__file__).resolve().parents[2] / "missions" / "paper-fig3.yaml")
MISSION = """\
swarmlink: 1
name: ports
control: {{task: consensus, max_speed: 1.0}}
graph: complete
vehicles:
  - {{id: a, start: [0.0, 0.0, -2.0]{a}}}
  - {{id: b, start: [0.0, 4.0, -2.0]}}
  - {{id: c, start: [0.0, 8.0, -2.0]}}
"""


def test_mock_vehicles_get_sitl_ports_on_loopback_and_sysid_k_plus_1():
    mission = parse_mission(MISSION.format(a=""), "ports.yaml")
    assert vehicle_endpoints(mission, RunOptions()) == [
        ("udpin://127.0.0.1:14540", 1), ("udpin://127.0.0.1:14541", 2),
        ("udpin://127.0.0.1:14542", 3)]
    assert vehicle_endpoints(mission, RunOptions(onboard_port_base=20000))[2] == (
        "udpin://127.0.0.1:20002", 3)


def test_real_vehicles_use_the_mission_values_else_the_sitl_defaults():
    mission = parse_mission(
        MISSION.format(a=", mavlink: 'udpout://10.0.0.7:14580', sysid: 42"), "ports.yaml")
    assert vehicle_endpoints(mission, RunOptions(mock=False)) == [
        ("udpout://10.0.0.7:14580", 42), ("udpin://0.0.0.0:14541", 2),
        ("udpin://0.0.0.0:14542", 3)]


def test_the_mock_mission_values_do_not_override_the_mock_plan():
    # The mock hosts sysids 1..n on the launcher's ports, whatever the mission names.
    mission = parse_mission(
        MISSION.format(a=", mavlink: 'udpout://10.0.0.7:14580', sysid: 42"), "ports.yaml")
    assert vehicle_endpoints(mission, RunOptions())[0] == ("udpin://127.0.0.1:14540", 1)


@pytest.mark.parametrize("flag", ["--mavlink-port-base", "--mock-bind-port-base", "--gcs-port"])
def test_run_refuses_a_port_out_of_range(flag, capsys, tmp_path):
    assert main(["run", FIG3, flag, "70000"]) == 2
    assert "must be a port number 1..65535; got 70000" in capsys.readouterr().err


def test_run_refuses_overlapping_onboard_and_bind_ports(capsys, tmp_path):
    code = main(["run", FIG3, "--run-dir", str(tmp_path / "run"),
                 "--mavlink-port-base", "20000", "--mock-bind-port-base", "20002"])
    assert code == 2
    assert "overlap" in capsys.readouterr().err
    assert not (tmp_path / "run" / "pids.json").exists()


def test_run_refuses_an_unwritable_truth_file_before_flying(capsys, tmp_path):
    code = main(["run", FIG3, "--run-dir", str(tmp_path / "run"),
                 "--truth", str(tmp_path / "missing" / "truth.jsonl")])
    assert code == 2
    assert "cannot write the truth file" in capsys.readouterr().err
    assert not (tmp_path / "run" / "pids.json").exists()
