"""The mission's ``security:`` section and what the commands do with it before anything starts:
bad, missing or mismatched credentials and plain endpoints on a secure bus exit 2, naming the
file or flag and the rule (swarmlink/mission.py, swarmlink/cli.py, transport/zenoh_security.py).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from swarmlink.cli import main
from swarmlink.errors import MissionError
from swarmlink.mission import load_mission
from swarmlink.security.credentials import (
    MONITOR_IDENTITY,
    ROUTER_IDENTITY,
    CredentialError,
    group_vehicles,
    make_credentials,
)
from swarmlink.transport.zenoh_security import (
    BusSecurity,
    access_control,
    process_group,
    resolve_security,
)

ROOT = Path(__file__).resolve().parents[2]
FIG3 = ROOT / "missions" / "paper-fig3.yaml"
ORIGIN = ["--origin", "47.397742,8.545594,488.0"]


def fig3_with_security(tmp_path: Path, section: str) -> Path:
    path = tmp_path / "fig3.yaml"
    path.write_text(FIG3.read_text() + "\n" + section + "\n")
    return path


def test_no_section_means_no_credentials_named_and_none_required():
    security = load_mission(FIG3).security
    assert security.credentials is None and security.required is False


def test_credentials_are_found_beside_the_mission_and_then_required(tmp_path):
    path = fig3_with_security(tmp_path, "security:\n  credentials: creds")
    security = load_mission(path).security
    assert security.credentials == str(tmp_path / "creds") and security.required is True
    path = fig3_with_security(tmp_path, "security:\n  credentials: /abs/creds\n  required: false")
    assert load_mission(path).security.credentials == "/abs/creds"
    assert load_mission(path).security.required is False


@pytest.mark.parametrize(("section", "message"), [
    ("security:\n  credentials: 5", r"security\.credentials: must be a string; got 5"),
    ("security:\n  required: maybe", r"security\.required: must be true or false; got 'maybe'"),
    ("security:\n  credential: creds", r"security: unknown key 'credential'"),
    ("security:\n  credentials: ' '", r"security\.credentials: must name a folder"),
])
def test_a_bad_security_section_is_named_with_its_line(tmp_path, section, message):
    path = fig3_with_security(tmp_path, section)
    line = len(path.read_text().splitlines())  # the line after "security:", the last
    with pytest.raises(MissionError, match=rf"{path}:{line}: {message}"):
        load_mission(path)


def test_validate_checks_the_credentials_and_says_which_are_here(tmp_path, capsys):
    path = fig3_with_security(tmp_path, "security:\n  credentials: creds")
    mission = load_mission(path)
    layout = make_credentials(tmp_path / "creds", mission.name, mission.ids)
    for path_ in (layout.cert("r2"), layout.key("r2")):  # r1's computer holds no r2 files
        path_.unlink()
    assert main(["validate", str(path)]) == 0
    out = capsys.readouterr().out
    assert "CA and 4 of 5 identities checked" in out
    assert "not in this folder: r2 (fine on a vehicle's computer" in out
    os.chmod(layout.key("r1"), 0o644)
    assert main(["validate", str(path)]) == 2
    err = capsys.readouterr().err
    assert f"{path}: security.credentials: {layout.key('r1')}: a private key must be readable" in err


def test_validate_names_a_missing_credentials_folder(tmp_path, capsys):
    path = fig3_with_security(tmp_path, "security:\n  credentials: nowhere")
    assert main(["validate", str(path)]) == 2
    err = capsys.readouterr().err
    assert f"security.credentials: {tmp_path / 'nowhere'}: the credentials folder does not exist" in err
    assert "swarmlink credentials MISSION --out DIR" in err


def test_an_agent_of_a_swarm_that_requires_credentials_refuses_to_start_without(tmp_path, capsys):
    path = fig3_with_security(tmp_path, "security:\n  required: true")
    assert main(["agent", "--mission", str(path), "--vehicle", "r1", *ORIGIN]) == 2
    assert "security.required is true" in capsys.readouterr().err


def test_a_secure_agent_refuses_a_plain_endpoint_naming_the_flag(tmp_path, capsys):
    layout = make_credentials(tmp_path / "creds", "paper-fig3", load_mission(FIG3).ids)
    assert main(["agent", "--mission", str(FIG3), "--vehicle", "r1", *ORIGIN,
                 "--credentials", str(layout.root), "--zenoh-connect", "tcp/127.0.0.1:7447"]) == 2
    err = capsys.readouterr().err
    assert "--zenoh-connect tcp/127.0.0.1:7447: the swarm's bus is secure" in err
    assert "use tls/127.0.0.1:7447" in err


def test_an_agent_with_another_swarms_files_exits_2_naming_the_file(tmp_path, capsys):
    ids = load_mission(FIG3).ids
    ours = make_credentials(tmp_path / "ours", "paper-fig3", ids)
    theirs = make_credentials(tmp_path / "theirs", "paper-fig3", ids)
    ours.cert("r1").write_bytes(theirs.cert("r1").read_bytes())
    ours.key("r1").write_bytes(theirs.key("r1").read_bytes())
    assert main(["agent", "--mission", str(FIG3), "--vehicle", "r1", *ORIGIN,
                 "--credentials", str(ours.root)]) == 2
    err = capsys.readouterr().err
    assert f"{ours.cert('r1')}: the certificate is not signed by this swarm's CA" in err


def test_one_process_flies_several_secure_vehicles_only_with_their_group_certificate(tmp_path, capsys):
    ids = load_mission(FIG3).ids
    layout = make_credentials(tmp_path / "creds", "paper-fig3", ids)
    assert main(["agent", "--mission", str(FIG3), "--vehicle", "r1", "--vehicle", "r2", *ORIGIN,
                 "--credentials", str(layout.root)]) == 2
    assert "no process-group certificate speaks for exactly r1, r2" in capsys.readouterr().err


def test_a_group_certificate_speaks_for_exactly_the_vehicles_in_it(tmp_path):
    ids = ("r1", "r2", "r3", "r4")
    layout = make_credentials(tmp_path / "creds", "demo", ids, groups=[("r1", "r2"), ("r3", "r4")])
    assert layout.group_identities() == ("@group-1", "@group-2")
    assert group_vehicles(layout, "@group-2") == ("r3", "r4")
    security = BusSecurity.of(layout, "r1", "demo", ids)
    assert process_group(security, ["r2", "r1"]).identity == "@group-1"
    with pytest.raises(CredentialError, match="no process-group certificate speaks for exactly r2, r3"):
        process_group(security, ["r2", "r3"])
    acl = access_control("demo", ids, security.groups)
    policy = next(p for p in acl["policies"] if p["id"] == "group-1-speaks")
    assert policy["rules"] == ["own-r3", "alive-r3", "own-r4", "alive-r4"]
    subject = next(s for s in acl["subjects"] if s["id"] == "group-1")
    assert subject["cert_common_names"] == ["@group-2"]


def test_resolve_security_is_plain_only_when_allowed(tmp_path):
    assert resolve_security(None, False, "r1", "demo", ("r1",), source="m.yaml") is None
    with pytest.raises(MissionError, match="m.yaml: security.required is true"):
        resolve_security(None, True, "r1", "demo", ("r1",), source="m.yaml")
    layout = make_credentials(tmp_path / "creds", "demo", ("r1",))
    security = resolve_security(str(layout.root), False, ROUTER_IDENTITY, "demo", ("r1",),
                                source="m.yaml")
    assert security is not None and security.identity == ROUTER_IDENTITY


def test_run_refuses_insecure_when_the_mission_requires_security(tmp_path, capsys):
    path = fig3_with_security(tmp_path, "security:\n  required: true")
    assert main(["run", str(path), "--insecure", "--run-dir", str(tmp_path / "run")]) == 2
    assert "--insecure:" in capsys.readouterr().err


def test_run_refuses_shared_processes_with_credentials_of_your_own(tmp_path, capsys):
    layout = make_credentials(tmp_path / "creds", "paper-fig3", load_mission(FIG3).ids)
    assert main(["run", str(FIG3), "--credentials", str(layout.root), "--vehicles-per-process",
                 "3", "--run-dir", str(tmp_path / "run")]) == 2
    assert "process-group certificate" in capsys.readouterr().err


def test_a_secure_router_needs_its_mission_and_tls_endpoints(tmp_path, capsys):
    layout = make_credentials(tmp_path / "creds", "paper-fig3", load_mission(FIG3).ids)
    assert main(["router", "--credentials", str(layout.root)]) == 2
    assert "--credentials needs --mission FILE" in capsys.readouterr().err
    assert main(["router", "--mission", str(FIG3), "--credentials", str(layout.root),
                 "--listen", "tcp/127.0.0.1:7447"]) == 2
    assert "--listen tcp/127.0.0.1:7447: the swarm's bus is secure" in capsys.readouterr().err
    os.chmod(layout.key(ROUTER_IDENTITY), 0o640)
    assert main(["router", "--mission", str(FIG3), "--credentials", str(layout.root)]) == 2
    assert f"{layout.key(ROUTER_IDENTITY)}: a private key must be readable" in capsys.readouterr().err


def test_run_checks_named_credentials_before_anything_starts(tmp_path, capsys):
    layout = make_credentials(tmp_path / "creds", "paper-fig3", load_mission(FIG3).ids)
    layout.key(MONITOR_IDENTITY).unlink()
    run_dir = tmp_path / "run"
    assert main(["run", str(FIG3), "--credentials", str(layout.root), "--run-dir", str(run_dir)]) == 2
    assert f"{layout.key(MONITOR_IDENTITY)}: @monitor's private key is missing" in capsys.readouterr().err
    assert list(run_dir.iterdir()) == []  # no router, no vehicle, no agent


def test_an_agent_may_fly_insecure_only_where_the_mission_allows(tmp_path, capsys):
    path = fig3_with_security(tmp_path, "security:\n  credentials: creds")  # required by default
    assert main(["agent", "--mission", str(path), "--vehicle", "r1", *ORIGIN, "--insecure"]) == 2
    err = capsys.readouterr().err
    assert "--insecure: " in err and "sets security.required" in err
    assert main(["agent", "--mission", str(FIG3), "--vehicle", "r1", *ORIGIN, "--insecure",
                 "--credentials", str(tmp_path)]) == 2
    assert "--insecure and --credentials: choose one" in capsys.readouterr().err
