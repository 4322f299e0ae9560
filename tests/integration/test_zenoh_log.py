"""Refused peers reported once per source (swarmlink/transport/zenoh_log.py), between real Zenoh
sessions over mutual TLS on loopback.

The bridge takes over the process's file descriptor 1 and Zenoh's logger, both once per
process, so each scenario runs in a subprocess (a script written to ``tmp_path``) that installs
it, logs to stderr the way the CLI does (``swarmlink`` at INFO, libraries at WARNING) and prints
a JSON line on stdout last; the test then reads that process's stdout and stderr. The parser
and the limiter are also checked in-process on Zenoh 1.10's measured texts. Every wait is
bounded and every subprocess is reaped (``subprocess.run`` kills it at its timeout).
"""

from __future__ import annotations

import json
import logging
import os
import re
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from swarmlink.clock import ManualClock
from swarmlink.security.credentials import CredentialLayout, make_credentials
from swarmlink.transport.zenoh_log import (
    Refusal,
    RefusalLimiter,
    ZenohLine,
    classify,
    parse_line,
)
from swarmlink.transport.zenoh_security import secure_config
from ports import free_tcp_port  # tests/ is on sys.path (tests/conftest.py)

SWARM = "logtest"
IDS = ("r1", "r2")
RUN_TIMEOUT_S = 40.0
REFUSALS = "swarmlink.transport.zenoh_log"
INBOUND = "refused a link from a peer (Zenoh does not say which address)"


@pytest.fixture(scope="module")
def creds(tmp_path_factory) -> dict[str, CredentialLayout]:
    """This swarm's credentials, and another swarm's (its own CA, the same vehicle ids)."""
    return {"ours": make_credentials(tmp_path_factory.mktemp("ours"), SWARM, IDS),
            "theirs": make_credentials(tmp_path_factory.mktemp("theirs"), "other", IDS)}


# Shared by the scripts: plain configs, and the connecting side of each kind of stranger.
COMMON = r'''
import json, logging, os, socket, subprocess, sys, time
from pathlib import Path
import zenoh
from swarmlink.security.credentials import CredentialLayout
from swarmlink.transport.zenoh_security import secure_config

CFG = json.loads(sys.argv[1])
OURS, THEIRS = CredentialLayout(Path(CFG["ours"])), CredentialLayout(Path(CFG["theirs"]))
SWARM, IDS = CFG["swarm"], CFG["ids"]


def base(mode, listen=(), connect=()):
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return config


def stranger(kind, mode, port):
    """A session config that must get no link with our listener on ``port``."""
    if kind == "tcp":
        return base(mode, connect=[f"tcp/127.0.0.1:{port}"])
    config = base(mode, connect=[f"tls/127.0.0.1:{port}"])
    if kind == "other-swarm":  # another swarm's member: its certificate and its CA
        return secure_config(config, THEIRS, "r1", SWARM, IDS)
    tls = {"root_ca_certificate": str(OURS.ca_cert), "verify_name_on_connect": False}
    if kind == "no-certificate":
        tls["enable_mtls"] = False
    elif kind == "foreign-certificate":  # trusts our CA (it is public), shows its own certificate
        tls.update(enable_mtls=True, connect_certificate=str(THEIRS.cert("r1")),
                   connect_private_key=str(THEIRS.key("r1")))
    config.insert_json5("transport/link/protocols", '["tls"]')
    config.insert_json5("transport/link/tls", json.dumps(tls))
    return config


def log_like_the_cli():
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr,
                        format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("swarmlink").setLevel(logging.INFO)
'''

LISTENER = COMMON + r'''
log_like_the_cli()
from swarmlink.transport.zenoh_log import install_zenoh_log_bridge
bridge = install_zenoh_log_bridge(window_s=60.0)
print(json.dumps({"started": True}))
port = CFG["listen_port"]
listener = zenoh.open(secure_config(base("peer", listen=[f"tls/127.0.0.1:{port}"]), OURS, "r1",
                                    SWARM, IDS))
os.write(1, b"not zenoh: a raw line on fd 1\n")  # someone else's: passes through unchanged
attacks = subprocess.run([sys.executable, CFG["attacker"], json.dumps({**CFG, "port": port})],
                         capture_output=True, text=True, timeout=25)
# The listener still serves: a member gets a link, and each end sees the other's common name.
member = zenoh.open(secure_config(base("client", connect=[f"tls/127.0.0.1:{port}"]), OURS, "r2",
                                  SWARM, IDS))
def names(session):
    return [link.auth_identifier for link in session.info.links()]
deadline = time.monotonic() + 10.0
while time.monotonic() < deadline and "r2" not in names(listener):
    time.sleep(0.05)
good_link = "r2" in names(listener) and "r1" in names(member)
member.close()
listener.close()
print(json.dumps({"same_bridge": install_zenoh_log_bridge() is bridge,
                  "bridged": bridge is not None, "good_link": good_link,
                  "attacks": json.loads(attacks.stdout or "{}"), "attacker_rc": attacks.returncode,
                  "attacker_err": attacks.stderr[-2000:], "pad": "x" * 20000}))
'''

# No bridge and no Zenoh log here: the listener's stderr is the only report.
ATTACKER = COMMON + r'''
kinds = ["no-certificate", "foreign-certificate", "other-swarm", "tcp"]
refused = {kind: 0 for kind in kinds}
for _ in range(CFG["rounds"]):
    for kind in kinds:
        try:
            zenoh.open(stranger(kind, "client", CFG["port"])).close()  # a link: the test fails
        except zenoh.ZError:
            refused[kind] += 1
        time.sleep(0.12)  # Zenoh pauses accepting for 100 ms after a refused link
print(json.dumps(refused))
'''

DIALLER = COMMON + r'''
log_like_the_cli()
from swarmlink.transport.zenoh_log import install_zenoh_log_bridge
bridge = install_zenoh_log_bridge()
opens_raised = 0
for _ in range(3):  # a client gives up at once: zenoh.open raises, reason not in the message
    try:
        zenoh.open(secure_config(base("client", connect=[CFG["client_to"]]), THEIRS, "r2", SWARM,
                                 IDS)).close()
    except zenoh.ZError:
        opens_raised += 1
# A peer keeps dialling (1 s, 2 s, 4 s ...) and its open returns with nobody connected.
config = base("peer", connect=[CFG["peer_to"]])
tls = {"root_ca_certificate": str(OURS.ca_cert), "verify_name_on_connect": False,
       "enable_mtls": True, "connect_certificate": str(THEIRS.cert("r1")),
       "connect_private_key": str(THEIRS.key("r1"))}
config.insert_json5("transport/link/protocols", '["tls"]')
config.insert_json5("transport/link/tls", json.dumps(tls))
peer = zenoh.open(config)
time.sleep(1.5)  # its second attempt, one second after the first
links = len(peer.info.links())
peer.close()
print(json.dumps({"bridged": bridge is not None, "opens_raised": opens_raised,
                  "peer_links": links}))
'''


def run_script(tmp_path: Path, name: str, text: str, cfg: dict[str, object],
               stdout: int | object = subprocess.PIPE) -> subprocess.CompletedProcess[str]:
    script = tmp_path / f"{name}.py"
    script.write_text(text)
    env = {k: v for k, v in os.environ.items() if k not in ("RUST_LOG", "NO_COLOR")}
    return subprocess.run([sys.executable, str(script), json.dumps(cfg)], stdout=stdout,
                          stderr=subprocess.PIPE, text=True, timeout=RUN_TIMEOUT_S, env=env,
                          cwd=tmp_path)


def script_cfg(tmp_path: Path, creds: dict[str, CredentialLayout],
               **more: object) -> dict[str, object]:
    return {"ours": str(creds["ours"].root), "theirs": str(creds["theirs"].root),
            "swarm": SWARM, "ids": list(IDS), **more}


def refusal_lines(stderr: str, level: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.startswith(f"{level} {REFUSALS}: ")]


def test_inbound_refusals_are_logged_once_per_reason_and_the_listener_keeps_serving(
        tmp_path, creds):
    rounds = 3
    attacker = tmp_path / "attacker.py"
    attacker.write_text(ATTACKER)
    done = run_script(tmp_path, "listener", LISTENER,
                      script_cfg(tmp_path, creds, attacker=str(attacker), rounds=rounds,
                                 listen_port=free_tcp_port()))
    report = f"stdout:\n{done.stdout[:3000]}\nstderr:\n{done.stderr}"
    assert done.returncode == 0, report

    # stdout: Python's lines in order and intact, the raw fd-1 line unchanged, no Zenoh text.
    lines = done.stdout.splitlines()
    assert json.loads(lines[0]) == {"started": True}, report
    assert "not zenoh: a raw line on fd 1" in lines, report
    result = json.loads(lines[-1])
    assert result["pad"] == "x" * 20000
    assert "Hint:" not in done.stdout and "zenoh_link_tls" not in done.stdout, report
    assert result["bridged"] and result["same_bridge"], report
    assert result["attacker_rc"] == 0, result["attacker_err"]
    assert result["attacks"] == {kind: rounds for kind in
                                 ("no-certificate", "foreign-certificate", "other-swarm", "tcp")}
    assert result["good_link"], report

    # stderr: one WARNING per reason for all those attempts, in our words, with what to do.
    warnings = refusal_lines(done.stderr, "WARNING")
    expected = {
        "it presented no certificate": "peer sent no certificates",
        # rustls' words depend on the CAs' names: UnknownIssuer or BadSignature, UnknownCA or
        # DecryptError
        "its certificate is not signed by this swarm's CA": "invalid peer certificate: ",
        "it refused this session's certificate: it trusts another CA":
            "received fatal alert: ",
        "it does not speak TLS": "InvalidContentType",
    }
    assert len(warnings) == len(expected), report
    for words, zenoh_text in expected.items():
        [line] = [w for w in warnings if words in w]
        assert INBOUND in line and zenoh_text in line, line
        assert "swarmlink validate MISSION" in line or "tls/HOST:PORT" in line, line
        assert "more like this" not in line, line
    # ... and the ones held back are counted, and said at exit.
    held = refusal_lines(done.stderr, "INFO")
    assert len(held) == len(expected), report
    assert all(f"{rounds - 1} more like this since the last report, until exit" in h
               for h in held), held


@pytest.fixture()
def our_listeners(creds) -> Iterator[list[str]]:
    """Two of this swarm's peers listening on TLS, in the test process (they log nothing)."""
    sessions: list[zenoh.Session] = []
    endpoints = []
    try:
        for identity in IDS:
            endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
            config = zenoh.Config()
            config.insert_json5("scouting/multicast/enabled", "false")
            config.insert_json5("listen/endpoints", json.dumps([endpoint]))
            sessions.append(zenoh.open(secure_config(config, creds["ours"], identity, SWARM, IDS)))
            endpoints.append(endpoint)
        yield endpoints
    finally:
        for session in sessions:
            session.close()


def test_outbound_refusals_are_reported_once_by_the_dialler_naming_the_endpoint(
        tmp_path, creds, our_listeners):
    client_to, peer_to = our_listeners
    out = tmp_path / "dialler.out"
    with out.open("w") as stdout:  # as the launcher captures an agent's stdout
        done = run_script(tmp_path, "dialler", DIALLER,
                          script_cfg(tmp_path, creds, client_to=client_to, peer_to=peer_to),
                          stdout=stdout)
    text = out.read_text()
    report = f"stdout:\n{text}\nstderr:\n{done.stderr}"
    assert done.returncode == 0, report
    assert json.loads(text.splitlines()[-1]) == {"bridged": True, "opens_raised": 3,
                                                 "peer_links": 0}, report
    assert "Unable to connect" not in text, report

    warnings = refusal_lines(done.stderr, "WARNING")
    assert len(warnings) == 2, report
    [client] = [w for w in warnings if f"no link with {client_to}: " in w]
    assert "its certificate is not signed by this swarm's CA" in client, client
    # rustls says BadSignature or UnknownIssuer, depending on the two CAs' names
    assert re.search(r"\(zenoh: invalid peer certificate: (BadSignature|UnknownIssuer)\)$",
                     client), client
    [peer] = [w for w in warnings if f"no link with {peer_to}: " in w]
    assert "it refused this session's certificate: it trusts another CA" in peer, peer
    assert "swarmlink validate MISSION on its machine" in peer, peer
    held = [h for h in refusal_lines(done.stderr, "INFO") if client_to in h]
    assert len(held) == 1 and "2 more like this" in held[0], report


def test_a_closed_stdout_means_no_bridge_and_no_harm(tmp_path):
    script = tmp_path / "closed.py"
    script.write_text(r'''
import json, logging, os, sys
logging.basicConfig(level=logging.DEBUG, stream=sys.stderr,
                    format="%(levelname)s %(name)s: %(message)s")
os.close(1)
from swarmlink.transport.zenoh_log import install_zenoh_log_bridge
import zenoh
bridge = install_zenoh_log_bridge()
config = zenoh.Config()
config.insert_json5("scouting/multicast/enabled", "false")
config.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
zenoh.open(config).close()
print(json.dumps({"bridge_is_none": bridge is None}), file=sys.stderr)
''')
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                          timeout=RUN_TIMEOUT_S, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert '{"bridge_is_none": true}' in done.stderr, done.stderr
    assert re.search(rf"DEBUG {REFUSALS}: Zenoh's log is not bridged: cannot redirect file "
                     "descriptor 1", done.stderr), done.stderr


# In-process: Zenoh 1.10.2's texts, as measured (no fd or logger of Zenoh is touched).

HINT = ". Hint: increase the system open file limit."
AT = " at /root/.cargo/git/checkouts/zenoh-9c599d5ef3e0480e/cc83980/io/zenoh-links/" \
     "zenoh-link-tls/src/unicast.rs:226."


@pytest.mark.parametrize(("text", "source", "reason"), [
    ("2026-12-17T13:34:09.754253Z  WARN acc-0 ThreadId(05) zenoh_link_tls::unicast: "
     "peer sent no certificates" + HINT, None, "no-certificate"),
    ("2026-12-17T13:34:09.796615Z  WARN acc-0 ThreadId(05) zenoh_link_tls::unicast: "
     "invalid peer certificate: certificate expired: verification time 1797514449 (UNIX), but "
     "certificate is not valid after 1797428006 (86443 seconds ago)" + HINT, None, "expired"),
    ("\x1b[2m2026-12-17T13:34:09.626865Z\x1b[0m \x1b[33m WARN\x1b[0m acc-0 ThreadId(05) "
     "\x1b[2mzenoh_link_tls::unicast\x1b[0m: invalid peer certificate: BadSignature" + HINT,
     None, "foreign-certificate"),
    ("2026-12-17T13:34:09.663127Z DEBUG net-0 ThreadId(03) zenoh::net::runtime::orchestrator: "
     "Unable to connect to configured peer tls/127.0.0.1:17502! received fatal alert: "
     "DecryptError" + AT + ". Retry in 1s.", "tls/127.0.0.1:17502", "rejected-us"),
    ("2026-12-17T13:34:09.584693Z  WARN ThreadId(01) zenoh::net::runtime::orchestrator: "
     "Unable to connect to tls/127.0.0.1:17519! received fatal alert: CertificateRequired" + AT,
     "tls/127.0.0.1:17519", "no-certificate"),
    ("2026-12-17T13:34:09.687838Z  WARN ThreadId(01) zenoh::net::runtime::orchestrator: "
     "Unable to connect to tls/127.0.0.1:17521! Can not create a new TLS link bound to "
     "IpAddress(V4(Ipv4Addr([127, 0, 0, 1]))): invalid peer certificate: BadSignature" + AT,
     "tls/127.0.0.1:17521", "foreign-certificate"),
    ("2026-12-17T13:34:09.618827Z  WARN ThreadId(01) zenoh::net::runtime::orchestrator: "
     "Unable to connect to tls/127.0.0.1:17522! received fatal alert: CertificateExpired" + AT,
     "tls/127.0.0.1:17522", "we-expired"),
])
def test_measured_refusal_texts_are_classified(text, source, reason):
    line = parse_line(text)
    assert line is not None
    refusal = classify(line)
    assert refusal is not None and (refusal.source, refusal.reason) == (source, reason)
    assert "/root/.cargo" not in refusal.detail and "Hint" not in refusal.detail
    assert "Can not create" not in refusal.detail


@pytest.mark.parametrize("text", [
    "2026-12-17T13:34:09.774558Z  WARN ThreadId(01) zenoh_link_tls::utils: Skipping name "
    "verification of TLS server",
    "2026-12-17T13:36:02.040322Z  WARN ThreadId(01) zenoh::net::runtime::orchestrator: Unable to "
    "connect to tcp/127.0.0.1:1! Can not create a new TCP link bound to tcp/127.0.0.1:1: "
    "[127.0.0.1:1: Connection refused (os error 111)]",
    "2026-12-17T13:34:08.438940Z DEBUG ThreadId(01) sess{zid=b7a22c74}:interest{id=10 "
    "mode=Future opts={K T} expr=\"s/**\"}:make_resource{from= suffix=\"s/**\"}: "
    "zenoh::net::routing::dispatcher::resource: Register resource s/**",
])
def test_other_zenoh_lines_are_parsed_but_are_no_refusal(text):
    line = parse_line(text)
    assert line is not None and "::" in line.target and classify(line) is None


def test_a_line_that_is_not_zenohs_is_not_parsed():
    assert parse_line('{"exit": 0, "agent": "r1"}') is None
    assert parse_line("WARNING swarmlink.agent: something") is None


def test_parsing_stays_linear_on_long_lines():
    # The pump parses every line Zenoh writes; a backtracking parse would stall Zenoh with it.
    head = "2026-12-17T13:34:09.796615Z  WARN ThreadId(01) "
    started = time.perf_counter()
    assert parse_line(head + "a{" + "b}:c{" * 50_000) is None
    assert parse_line(head + "x" * 200_000) is None
    line = parse_line(head + "s{" + "k=v " * 50_000 + "}: zenoh::x: done")
    assert line is not None and (line.target, line.message) == ("zenoh::x", "done")
    assert time.perf_counter() - started < 1.0


def refusal(source: str | None, reason: str) -> Refusal:
    return Refusal(source, reason, "words", "advice", "detail")


def test_the_limiter_reports_once_per_source_and_reason_per_window(caplog):
    clock = ManualClock()
    limiter = RefusalLimiter(logging.getLogger(REFUSALS), 60.0, clock=clock)
    with caplog.at_level(logging.INFO, logger=REFUSALS):
        assert limiter.report(refusal(None, "no-certificate"))
        assert limiter.report(refusal("tls/h:1", "no-certificate"))  # another source
        for _ in range(5):
            clock.sleep_s(10.0)
            assert not limiter.report(refusal(None, "no-certificate"))
        assert limiter.report(refusal(None, "not-tls"))  # another reason
        clock.sleep_s(10.0)  # 60 s after the first report
        assert limiter.report(refusal(None, "no-certificate"))
        assert limiter.report_held() == 0
        assert not limiter.report(refusal(None, "not-tls"))
        assert limiter.report_held() == 1
    messages = [r.getMessage() for r in caplog.records]
    assert len(messages) == 5
    assert messages[3].endswith("; 5 more like this since the last report 60 s ago)")
    assert messages[4].startswith(INBOUND + ": 1 more like this since the last report")
    assert [r.levelname for r in caplog.records] == ["WARNING"] * 4 + ["INFO"]


def test_the_limiter_forgets_the_oldest_pair_beyond_its_bound(caplog):
    limiter = RefusalLimiter(logging.getLogger(REFUSALS), 60.0, clock=ManualClock(),
                             max_sources=2)
    with caplog.at_level(logging.WARNING, logger=REFUSALS):
        for port in (1, 2, 3):
            assert limiter.report(refusal(f"tls/h:{port}", "not-tls"))
        assert not limiter.report(refusal("tls/h:3", "not-tls"))
        assert limiter.report(refusal("tls/h:1", "not-tls"))  # forgotten: reported afresh
    assert len(caplog.records) == 4


def test_unknown_inbound_failures_are_still_refusals_in_zenohs_words():
    refusal_ = classify(ZenohLine(logging.WARNING, "zenoh_link_tls::unicast",
                                  "handshake timed out after 10 s" + HINT))
    assert refusal_ is not None and refusal_.source is None
    assert refusal_.reason == "other: handshake timed out after # s"
    assert "handshake timed out after 10 s" in refusal_.words
