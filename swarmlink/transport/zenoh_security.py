"""The secure swarm bus: mutual TLS on every Zenoh link, and who may publish which keys.

This module turns a swarm's credentials (``security/credentials.py``) and one identity into
Zenoh session settings; ``secure_config`` applies them to a ``zenoh.Config``. It must not open
sessions or read the mission; ``bus_keys.py`` owns the key expressions it authorises.

What the settings do (measured with eclipse-zenoh 1.10 on loopback, sessions in peer, client
and router mode):

- **Mutual TLS only.** ``transport/link/protocols: ["tls"]`` refuses every other link in both
  directions (without it a TLS-only listener still dialled out over TCP to a plain peer it
  heard of) and makes a forgotten ``tcp/`` listen endpoint an error at open time;
  ``enable_mtls`` makes each side present its certificate, and ``root_ca_certificate`` is the
  swarm's own CA. A session without a certificate, with another swarm's, or with an expired one
  gets no link (a peer's ``zenoh.open`` returns with nobody connected; a client's raises).
  ``verify_name_on_connect`` is off: the identity is the certificate's common name, checked
  below on every message, not the address a vehicle happens to have on the radio network
  (a member that took another's address would still speak only as itself).
- **Access control on every session** (Zenoh's ``access_control``, default deny, subjects by
  certificate common name). Zenoh checks a message on the link it arrives by, against the
  common name at the other end of that link, so each agent enforces it for itself (agents talk
  to each other directly, not only through a router). Vehicle ``<id>`` may put on
  ``agent/<id>/**`` and hold the token ``alive/<id>``, nothing else; every member (vehicles,
  router, monitor) may subscribe and query on the swarm's keys; the monitor publishes nothing.
  A router relays other vehicles' messages under its own name, so a session trusts a router
  (``@router``) with every vehicle's keys; every router applies the same rules at its own
  ingress, so what it relays was checked where it came in.
- A sample's ``source_info`` and a session's zid are chosen by the sender and can be forged
  (measured), so authorisation rests on the link's certificate, never on the message.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import zenoh

from swarmlink.errors import MissionError
from swarmlink.transport.bus_keys import agent_keys, alive_key, swarm_keys
from swarmlink.security.credentials import (
    MONITOR_IDENTITY,
    ROUTER_IDENTITY,
    CredentialError,
    CredentialLayout,
    check_credentials,
    group_vehicles,
)

__all__ = ["SECURE_SCHEMES", "BusSecurity", "access_control", "check_secure_endpoints",
           "process_group", "resolve_security", "secure_config", "tls_settings"]

SECURE_SCHEMES = ("tls/",)
"""Endpoint schemes a secure session may use (``transport/link/protocols`` below)."""


@dataclass(frozen=True)
class BusSecurity:
    """Who a session is on a secure bus, and the swarm whose rules it applies."""

    layout: CredentialLayout
    """The credentials folder (checked by ``security/credentials.check_credentials``)."""
    identity: str
    """The common name this session presents: a vehicle id, ``@router``, ``@monitor`` or a
    process group's ``@group-<k>``."""
    swarm: str
    vehicle_ids: tuple[str, ...]
    groups: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    """Process groups this session accepts, and the vehicles each may speak for."""

    @classmethod
    def of(cls, layout: CredentialLayout, identity: str, swarm: str,
           vehicle_ids: Sequence[str]) -> BusSecurity:
        """The security of ``identity``, with the process groups found in ``layout``."""
        groups = {g: group_vehicles(layout, g) for g in layout.group_identities()}
        return cls(layout, identity, swarm, tuple(vehicle_ids), groups)

    def apply(self, config: zenoh.Config) -> zenoh.Config:
        """``config`` with mutual TLS as ``identity`` and the swarm's access control."""
        return secure_config(config, self.layout, self.identity, self.swarm, self.vehicle_ids,
                             self.groups)

_READ = ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query", "query")
_DELIVER = ("put", "delete", "declare_subscriber", "liveliness_token",
            "declare_liveliness_subscriber", "liveliness_query", "query", "reply")


def tls_settings(layout: CredentialLayout, identity: str) -> dict[str, Any]:
    """``transport/link`` settings: mutual TLS with ``identity``'s certificate, TLS links only."""
    cert, key = str(layout.cert(identity).resolve()), str(layout.key(identity).resolve())
    return {
        "protocols": ["tls"],
        "tls": {
            "root_ca_certificate": str(layout.ca_cert.resolve()),
            # A session is a TLS server on the links it accepts and a client on those it opens.
            "listen_certificate": cert, "listen_private_key": key,
            "connect_certificate": cert, "connect_private_key": key,
            "enable_mtls": True,
            "verify_name_on_connect": False,
            "close_link_on_expiration": True,
        },
    }


def access_control(swarm: str, vehicle_ids: Sequence[str],
                   groups: Mapping[str, Sequence[str]] | None = None) -> dict[str, Any]:
    """The ``access_control`` block every session of swarm ``swarm`` applies (module docstring).

    ``groups`` maps a process group's common name to the vehicles it may speak for (each of
    them must be one of ``vehicle_ids``; others are ignored)."""
    groups = groups or {}
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for vid in vehicle_ids:
        rules += [
            {"id": f"own-{vid}", "messages": ["put", "delete"], "flows": ["ingress"],
             "permission": "allow", "key_exprs": [agent_keys(swarm, vid)]},
            {"id": f"alive-{vid}", "messages": ["liveliness_token"], "flows": ["ingress"],
             "permission": "allow", "key_exprs": [alive_key(swarm, vid)]},
        ]
        subjects.append({"id": f"vehicle-{vid}", "cert_common_names": [vid]})
        policies.append({"id": f"speak-{vid}", "rules": [f"own-{vid}", f"alive-{vid}"],
                         "subjects": [f"vehicle-{vid}"]})
    known = set(vehicle_ids)
    for k, (group, members) in enumerate(sorted(groups.items())):
        own = [vid for vid in members if vid in known]
        if not own:
            continue
        subjects.append({"id": f"group-{k}", "cert_common_names": [group]})
        policies.append({"id": f"group-{k}-speaks",
                         "rules": [r for vid in own for r in (f"own-{vid}", f"alive-{vid}")],
                         "subjects": [f"group-{k}"]})
    rules += [
        {"id": "read", "messages": list(_READ), "flows": ["ingress"], "permission": "allow",
         "key_exprs": [swarm_keys(swarm)]},
        {"id": "deliver", "messages": list(_DELIVER), "flows": ["egress"], "permission": "allow",
         "key_exprs": [swarm_keys(swarm)]},
        {"id": "relay", "messages": ["put", "delete"], "flows": ["ingress"], "permission": "allow",
         "key_exprs": [swarm_keys(swarm, "agent")]},
        {"id": "relay-alive", "messages": ["liveliness_token"], "flows": ["ingress"],
         "permission": "allow", "key_exprs": [swarm_keys(swarm, "alive")]},
    ]
    subjects += [
        {"id": "members", "cert_common_names": [*vehicle_ids, *sorted(groups), ROUTER_IDENTITY,
                                                MONITOR_IDENTITY]},
        {"id": "routers", "cert_common_names": [ROUTER_IDENTITY]},
    ]
    policies += [
        {"id": "members-read", "rules": ["read", "deliver"], "subjects": ["members"]},
        {"id": "routers-relay", "rules": ["relay", "relay-alive"], "subjects": ["routers"]},
    ]
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def secure_config(config: zenoh.Config, layout: CredentialLayout, identity: str, swarm: str,
                  vehicle_ids: Sequence[str],
                  groups: Mapping[str, Sequence[str]] | None = None) -> zenoh.Config:
    """``config`` with mutual TLS as ``identity`` and the swarm's access control (in place)."""
    for key, value in tls_settings(layout, identity).items():
        config.insert_json5(f"transport/link/{key}", json.dumps(value))
    config.insert_json5("access_control", json.dumps(access_control(swarm, vehicle_ids, groups)))
    return config


def resolve_security(folder: str | None, required: bool, identity: str, swarm: str,
                     vehicle_ids: Sequence[str], *, source: str) -> BusSecurity | None:
    """The security of a session of ``identity``, checked before anything starts.

    Args:
        folder: the credentials folder (a flag's, else the mission's ``security.credentials``),
            or None.
        required: the mission's ``security.required``.
        source: where ``folder`` and ``required`` came from, for the message (the mission
            file, or a flag).

    Returns:
        None when no folder is named and security is not required (a plain bus).

    Raises:
        MissionError: security is required and no folder is named.
        CredentialError: a file of ``identity`` or the CA is missing or breaks a rule.
    """
    if folder is None:
        if required:
            raise MissionError(
                f"{source}: security.required is true, so every session needs the swarm's "
                "credentials: pass --credentials DIR (made by 'swarmlink credentials MISSION "
                "--out DIR'), or set security.credentials")
        return None
    layout = check_credentials(folder, [identity])
    return BusSecurity.of(layout, identity, swarm, vehicle_ids)


def process_group(security: BusSecurity, vehicles: Sequence[str]) -> BusSecurity:
    """The security of one session that flies ``vehicles``: the process group's certificate
    that speaks for exactly them (``security/credentials.py``).

    Raises:
        CredentialError: the folder has no such group, or its files break a rule.
    """
    wanted = set(vehicles)
    for group, members in security.groups.items():
        if set(members) == wanted:
            check_credentials(security.layout.root, [group])
            return dataclasses.replace(security, identity=group)
    raise CredentialError(
        f"{security.layout.root / 'groups'}: no process-group certificate speaks for exactly "
        f"{', '.join(vehicles)}; one agent process flies several vehicles on a secure bus only "
        "with one ('swarmlink run --vehicles-per-process K' makes them for its own run): fly "
        "one vehicle per process")


def check_secure_endpoints(endpoints: Sequence[str], flag: str, folder: str) -> None:
    """Refuse a plain endpoint on a secure session, naming the flag (a usage error).

    Raises:
        MissionError: an endpoint that is not ``tls/...``.
    """
    for endpoint in endpoints:
        if not endpoint.startswith(SECURE_SCHEMES):
            scheme, _, rest = endpoint.partition("/")
            raise MissionError(
                f"{flag} {endpoint}: the swarm's bus is secure (credentials in {folder}), so "
                f"every link is mutual TLS: use tls/{rest or 'HOST:PORT'}")
