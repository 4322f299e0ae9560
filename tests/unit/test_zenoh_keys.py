"""Zenoh key expressions and session configuration, built without opening a session."""

from __future__ import annotations

import json

import pytest
import zenoh

from swarmlink.errors import SwarmlinkError
from swarmlink.transport.zenoh_bus import (
    BusConfigError,
    alive_key,
    alive_selector,
    digest_key,
    digest_selector,
    sender_from_alive_key,
    sender_from_state_key,
    state_key,
    state_selector,
    zenoh_config,
)


def test_keys_follow_the_documented_layout():
    assert state_key("demo", "uav-1") == "swarmlink/demo/agent/uav-1/state"
    assert state_selector("demo") == "swarmlink/demo/agent/*/state"
    assert alive_key("demo", "uav_1") == "swarmlink/demo/alive/uav_1"
    assert alive_selector("demo") == "swarmlink/demo/alive/*"


def test_every_built_key_is_a_valid_zenoh_key_expression_and_the_selectors_match_them():
    assert zenoh.KeyExpr(state_selector("demo")).includes(state_key("demo", "a"))
    assert zenoh.KeyExpr(alive_selector("demo")).includes(alive_key("demo", "a"))
    assert not zenoh.KeyExpr(state_selector("demo")).intersects(state_key("other", "a"))


def test_sender_is_read_back_from_the_key():
    assert sender_from_state_key(state_key("demo", "uav-1")) == "uav-1"
    assert sender_from_alive_key(alive_key("demo", "uav-1")) == "uav-1"
    for bad in ("swarmlink/demo/agent/uav-1", "swarmlink/demo/agent/uav-1/state/x",
                "other/demo/agent/a/state", "swarmlink/demo/alive/a", "swarmlink/demo/agent/a.b/state",
                "swarmlink/demo/agent/" + "x" * 65 + "/state"):
        assert sender_from_state_key(bad) is None, bad
    assert sender_from_alive_key("swarmlink/demo/agent/a/state") is None
    assert sender_from_alive_key("swarmlink/demo/alive/a b") is None


@pytest.mark.parametrize("swarm", ["", "a/b", "a*", "$x", "a#", "why?"])
def test_a_swarm_name_that_is_not_one_literal_segment_is_refused(swarm):
    with pytest.raises(BusConfigError, match=r"swarm must be a non-empty Zenoh key segment"):
        state_selector(swarm)


@pytest.mark.parametrize("agent_id", ["", "a/b", "*", "a b", "x" * 65])
def test_an_agent_id_that_peers_would_refuse_is_refused_when_building_keys(agent_id):
    with pytest.raises(BusConfigError, match=r"agent id must match \[A-Za-z0-9_-\]\{1,64\}"):
        state_key("demo", agent_id)
    with pytest.raises(BusConfigError):
        alive_key("demo", agent_id)


def test_bus_config_error_is_a_swarmlink_error_and_a_value_error():
    assert issubclass(BusConfigError, SwarmlinkError)
    assert issubclass(BusConfigError, ValueError)


def test_explicit_endpoints_are_applied_and_turn_multicast_scouting_off():
    config = zenoh_config(["tcp/127.0.0.1:7447"], ["tcp/127.0.0.1:0"], None)
    assert json.loads(config.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(zenoh_config([], ["tcp/127.0.0.1:0"], None).get_json(
        "scouting/multicast/enabled")) is False


def test_without_endpoints_zenoh_defaults_are_kept():
    config = zenoh_config([], [], None)
    assert json.loads(config.get_json("connect/endpoints")) == []
    assert json.loads(config.get_json("scouting/multicast/enabled")) is None  # Zenoh's default


def test_the_file_is_loaded_first_and_flags_replace_its_endpoints(tmp_path):
    path = tmp_path / "zenoh.json5"
    path.write_text(
        "// a Zenoh config, as zenohd reads it\n"
        "{ mode: 'client', connect: { endpoints: ['tcp/10.0.0.1:7447'] },\n"
        "  transport: { unicast: { max_links: 2 } } }\n"
    )
    from_file = zenoh_config([], [], str(path))
    assert json.loads(from_file.get_json("mode")) == "client"
    assert json.loads(from_file.get_json("connect/endpoints")) == ["tcp/10.0.0.1:7447"]

    overridden = zenoh_config(["tcp/127.0.0.1:9000"], [], str(path), mode="peer")
    assert json.loads(overridden.get_json("mode")) == "peer"
    assert json.loads(overridden.get_json("connect/endpoints")) == ["tcp/127.0.0.1:9000"]
    assert json.loads(overridden.get_json("transport/unicast/max_links")) == 2


def test_mode_router_and_client_are_accepted_and_others_refused():
    assert json.loads(zenoh_config([], [], None, mode="router").get_json("mode")) == "router"
    assert json.loads(zenoh_config([], [], None, mode="client").get_json("mode")) == "client"
    with pytest.raises(BusConfigError, match=r"zenoh mode must be one of peer, client, router; got 'hub'"):
        zenoh_config([], [], None, mode="hub")


def test_a_malformed_endpoint_is_a_bus_config_error_naming_the_flag_and_value():
    with pytest.raises(BusConfigError, match=r"--zenoh-connect endpoint \['localhost:7447'\]: "
                                             r"Endpoints must be of the form"):
        zenoh_config(["localhost:7447"], [], None)
    with pytest.raises(BusConfigError, match=r"--zenoh-listen endpoint \['nope'\]"):
        zenoh_config([], ["nope"], None)


@pytest.mark.parametrize(
    ("name", "text", "match"),
    [
        ("missing.json5", None, r"No such file or directory"),
        ("broken.json5", "{ mode: 'peer', ", r"expected identifier or string"),
        ("typo.json5", "{ modez: 'peer' }", r"unknown field `modez`"),
        ("bad-mode.json5", "{ mode: 'hub' }", r"unknown variant `hub`"),
        ("wrong.conf", "{}", r"Unsupported file type '\.conf'"),
    ],
)
def test_a_bad_config_file_is_a_bus_config_error_naming_the_file(tmp_path, name, text, match):
    path = tmp_path / name
    if text is not None:
        path.write_text(text)
    with pytest.raises(BusConfigError, match=match) as info:
        zenoh_config([], [], str(path))
    message = str(info.value)
    assert message.startswith(f"zenoh config {path}: ")
    assert ".rs:" not in message, "Rust source locations are noise for a user"


def test_digest_keys_follow_the_documented_layout():
    assert digest_key("demo", "uav-1") == "swarmlink/demo/agent/uav-1/digest"
    assert digest_key("demo", "UAV_2") == "swarmlink/demo/agent/UAV_2/digest"
    assert digest_key("demo", "x" * 64) == f"swarmlink/demo/agent/{'x' * 64}/digest"
    assert digest_selector("demo") == "swarmlink/demo/agent/*/digest"


def test_the_digest_selector_matches_digests_only_and_the_state_selector_no_digest():
    digests, states = zenoh.KeyExpr(digest_selector("demo")), zenoh.KeyExpr(state_selector("demo"))
    assert digests.includes(digest_key("demo", "a"))
    assert not digests.intersects(state_key("demo", "a"))
    assert not digests.intersects(digest_key("other", "a"))
    assert not states.intersects(digest_key("demo", "a")), "a monitor must not take digests"
    assert not zenoh.KeyExpr(state_key("demo", "a")).intersects(digest_key("demo", "a"))
    assert sender_from_state_key(digest_key("demo", "a")) is None


@pytest.mark.parametrize("swarm", ["", "a/b", "a*", "$x", "a#", "why?"])
def test_a_swarm_name_that_is_not_one_literal_segment_is_refused_in_digest_keys(swarm):
    with pytest.raises(BusConfigError, match=r"swarm must be a non-empty Zenoh key segment"):
        digest_selector(swarm)
    with pytest.raises(BusConfigError, match=r"swarm must be a non-empty Zenoh key segment"):
        digest_key(swarm, "a")


@pytest.mark.parametrize("agent_id", ["", "a/b", "*", "a b", "a.b", "x" * 65])
def test_an_agent_id_that_peers_would_refuse_is_refused_in_digest_keys(agent_id):
    with pytest.raises(BusConfigError, match=r"agent id must match \[A-Za-z0-9_-\]\{1,64\}"):
        digest_key("demo", agent_id)


def test_the_access_control_grants_exactly_the_keys_the_bus_publishes_on():
    from swarmlink.transport.bus_keys import agent_keys, swarm_keys
    from swarmlink.transport.zenoh_security import access_control

    acl = access_control("demo", ["a", "b"])
    grants = {rule["id"]: rule["key_exprs"] for rule in acl["rules"]}
    own = zenoh.KeyExpr(agent_keys("demo", "a"))
    assert grants["own-a"] == [str(own)] and grants["alive-a"] == [alive_key("demo", "a")]
    assert own.includes(state_key("demo", "a")) and own.includes(digest_key("demo", "a"))
    assert not own.intersects(state_key("demo", "b")), "a vehicle may speak only for itself"
    assert not own.intersects(state_key("other", "a"))
    relay = zenoh.KeyExpr(swarm_keys("demo", "agent"))
    assert relay.includes(state_key("demo", "b")) and not relay.intersects(alive_key("demo", "b"))
    assert zenoh.KeyExpr(swarm_keys("demo", "alive")).includes(alive_key("demo", "b"))
    assert zenoh.KeyExpr(swarm_keys("demo")).includes(digest_key("demo", "b"))
    with pytest.raises(ValueError):
        swarm_keys("demo", "state")
