"""The secure bus (swarmlink/transport/zenoh_security.py) between real Zenoh sessions over TLS on
loopback: who gets a link, and whose states get through.

The sessions are PeerBuses (agents and a monitor) and raw Zenoh sessions (a rogue with some
credentials or none), all of one swarm whose credentials ``make_credentials`` made. Every wait
is bounded; refusals are judged after the good path has delivered, so "nothing arrived" means
refused, not slow.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from swarmlink.clock import MonotonicClock
from swarmlink.messages import AgentState, encode_state
from swarmlink.security.credentials import (
    MONITOR_IDENTITY,
    ROUTER_IDENTITY,
    CredentialLayout,
    make_credentials,
)
from swarmlink.transport.zenoh_bus import PeerBus, Router, state_key, zenoh_config
from swarmlink.transport.zenoh_security import secure_config
from ports import free_tcp_port  # tests/ is on sys.path (tests/conftest.py)
from waiting import wait_until

SWARM = "sectest"
IDS = ("r1", "r2", "r3")
TIMEOUT_S = 15.0


def state_of(sender: str, seq: int, **changes: object) -> AgentState:
    base = AgentState(sender=sender, seq=seq, stamp_s=time.time(), phase="formation",
                      pos_ned_m=(float(seq), 1.0, -5.0), vel_ned_m_s=(0.0, 0.0, 0.0),
                      yaw_rad=0.0, v_share=0.5, degraded=False)
    return dataclasses.replace(base, **changes)


class Swarm:
    """Sessions of one secure swarm around a hub agent that listens on a fixed TLS port."""

    def __init__(self, creds: CredentialLayout) -> None:
        self.creds = creds
        self.closers: list = []
        self.endpoint = ""

    def config(self, identity: str, *, layout: CredentialLayout | None = None,
               listen: bool = True, mode: str | None = None, secure: bool = True) -> zenoh.Config:
        listen_on = [f"tls/127.0.0.1:{free_tcp_port()}"] if listen else []
        config = zenoh_config([self.endpoint] if self.endpoint else [], listen_on, None, mode=mode)
        if secure:
            secure_config(config, layout or self.creds, identity, SWARM, IDS)
        return config

    def hub(self, agent_id: str) -> PeerBus:
        port = free_tcp_port()
        config = zenoh_config([], [f"tls/127.0.0.1:{port}"], None)
        secure_config(config, self.creds, agent_id, SWARM, IDS)
        bus = self._bus(agent_id, config)
        self.endpoint = f"tls/127.0.0.1:{port}"
        return bus

    def bus(self, agent_id: str | None, **kwargs: object) -> PeerBus:
        identity = agent_id if agent_id is not None else MONITOR_IDENTITY
        return self._bus(agent_id, self.config(identity, **kwargs))

    def _bus(self, agent_id: str | None, config: zenoh.Config) -> PeerBus:
        bus = PeerBus(SWARM, agent_id, config=config, clock=MonotonicClock(), peers=set(IDS))
        self.closers.append(bus.close)
        return bus

    def raw(self, config: zenoh.Config) -> zenoh.Session:
        session = zenoh.open(config)
        self.closers.append(session.close)
        return session

    def close_all(self) -> None:
        for close in reversed(self.closers):
            close()


@pytest.fixture(scope="module")
def creds(tmp_path_factory) -> CredentialLayout:
    return make_credentials(tmp_path_factory.mktemp("creds"), SWARM, IDS)


@pytest.fixture()
def swarm(creds) -> Iterator[Swarm]:
    s = Swarm(creds)
    try:
        yield s
    finally:
        s.close_all()


def links_of(session: zenoh.Session) -> list[str | None]:
    """The common names at the other end of each of the session's links."""
    return [link.auth_identifier for link in session.info.links()]


def test_members_talk_over_mutual_tls_and_see_each_others_common_names(swarm):
    r1 = swarm.hub("r1")
    r2 = swarm.bus("r2")
    monitor = swarm.bus(None)
    seq = iter(range(1, 10_000))

    def delivered() -> bool:
        r1.publish(state_of("r1", next(seq)))
        r2.publish(state_of("r2", next(seq)))
        return {"r2"} <= set(r1.snapshot()) and {"r1"} <= set(r2.snapshot()) \
            and {"r1", "r2"} <= set(monitor.snapshot())

    wait_until(delivered, TIMEOUT_S, "r1, r2 and the monitor hear each other over TLS")
    assert "r2" in links_of(r1.session) and MONITOR_IDENTITY in links_of(r1.session)
    assert {"r1", "r2"} <= alive_ids(monitor)


def alive_ids(bus: PeerBus) -> set[str]:
    return set(bus.alive_ids())


def rogue_put_until_good_delivered(swarm: Swarm, victim: PeerBus, rogue: zenoh.Session,
                                   forged_sender: str, good: PeerBus) -> None:
    """The rogue puts a forged state for ``forged_sender`` (seq 2**52, a future stamp) while
    ``good`` publishes; returns once ``victim`` has ``good``'s state, so the rogue had time."""
    forged = encode_state(state_of(forged_sender, 2**52, stamp_s=time.time() + 3600.0,
                                   pos_ned_m=(99.0, 99.0, -5.0)))
    seq = iter(range(1, 10_000))

    def good_arrived() -> bool:
        rogue.put(state_key(SWARM, forged_sender), forged)
        good.publish(state_of(good.agent_id or "", next(seq)))
        return good.agent_id in victim.snapshot()

    wait_until(good_arrived, TIMEOUT_S, f"{good.agent_id}'s state reaches {victim.agent_id}")
    for _ in range(20):  # and a last burst of forgeries after the link is surely up
        rogue.put(state_key(SWARM, forged_sender), forged)
        time.sleep(0.01)
    time.sleep(0.3)


def test_r1s_credentials_cannot_speak_for_r2_at_a_peer(swarm):
    victim = swarm.hub("r3")
    r2 = swarm.bus("r2")
    rogue = swarm.raw(swarm.config("r1"))  # holds r1's certificate, puts as r2
    rogue_put_until_good_delivered(swarm, victim, rogue, "r2", r2)
    got = victim.snapshot()["r2"].state
    assert got.pos_ned_m != (99.0, 99.0, -5.0) and got.seq < 2**52
    dropped = victim.dropped  # the forgery never reached the bus, under any rule of its own
    assert all(dropped[r] == 0 for r in ("stale_seq", "future_stamp", "seq_jump", "replayed"))
    assert "r1" in links_of(victim.session)  # it had a link: refused by the rules, not TLS


def test_the_monitors_credentials_publish_nothing(swarm):
    victim = swarm.hub("r1")
    r2 = swarm.bus("r2")
    rogue = swarm.raw(swarm.config(MONITOR_IDENTITY))
    rogue_put_until_good_delivered(swarm, victim, rogue, "r2", r2)
    assert victim.snapshot()["r2"].state.seq < 2**52


def test_a_router_relays_only_what_the_sender_may_say(swarm, creds):
    router_port = free_tcp_port()
    router_config = zenoh_config([], [f"tls/127.0.0.1:{router_port}"], None, mode="router")
    secure_config(router_config, creds, ROUTER_IDENTITY, SWARM, IDS)
    router = swarm.raw(router_config)
    swarm.endpoint = f"tls/127.0.0.1:{router_port}"
    victim = swarm.bus("r3", mode="client", listen=False)
    r2 = swarm.bus("r2", mode="client", listen=False)
    rogue = swarm.raw(swarm.config("r1", mode="client", listen=False))
    rogue_put_until_good_delivered(swarm, victim, rogue, "r2", r2)
    assert victim.snapshot()["r2"].state.seq < 2**52
    assert links_of(victim.session) == [ROUTER_IDENTITY]  # everything came through the router
    del router


@pytest.mark.parametrize("credentials", ["none", "another swarm's", "expired", "plain tcp"])
def test_a_session_without_valid_credentials_for_this_swarm_gets_no_link(swarm, tmp_path, credentials):
    victim = swarm.hub("r1")
    r2 = swarm.bus("r2")
    seq = iter(range(1, 10_000))
    wait_until(lambda: r2.publish(state_of("r2", next(seq))) or "r2" in victim.snapshot(),
               TIMEOUT_S, "the good path works first")
    if credentials == "none":
        # A TLS client that trusts this swarm's CA but has no certificate of its own (a peer
        # cannot even listen on TLS without one): refused at once.
        config = swarm.config("r1", secure=False, listen=False, mode="client")
        config.insert_json5("transport/link/protocols", json.dumps(["tls"]))
        config.insert_json5("transport/link/tls/root_ca_certificate",
                            json.dumps(str(swarm.creds.ca_cert)))
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            zenoh.open(config)
        return
    elif credentials == "another swarm's":
        other = make_credentials(tmp_path / "other", SWARM, IDS)  # same names, another CA
        config = swarm.config("r2", layout=other)
    elif credentials == "expired":
        old = make_credentials(tmp_path / "old", SWARM, IDS, valid_days=1,
                               now=dt.datetime.now(dt.timezone.utc) - dt.timedelta(days=3))
        # Trust this swarm's CA, present an expired certificate of a CA the hub does not know
        # either way: the hub refuses it for being expired or foreign, never accepts it.
        config = swarm.config("r2", layout=old)
    else:
        config = zenoh_config([swarm.endpoint.replace("tls/", "tcp/")], [], None)
    intruder = swarm.raw(config)
    forged = encode_state(state_of("r2", 2**52, pos_ned_m=(99.0, 99.0, -5.0)))
    for _ in range(100):
        intruder.put(state_key(SWARM, "r2"), forged)
        time.sleep(0.01)
    assert links_of(intruder) == []
    assert victim.snapshot()["r2"].state.seq < 2**52
