"""The secure swarm bus: mutual TLS on every Zenoh link, and who may publish which keys.

This module turns a swarm's credentials (``security/credentials.py``) and one identity into
Zenoh session settings; ``secure_config`` applies them to a ``zenoh.Config``. It must not open
sessions or read the mission; ``zenoh_bus.py`` owns the key expressions it authorises.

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

import json
from collections.abc import Sequence
from typing import Any

import zenoh

from swarmlink.security.credentials import (
    MONITOR_IDENTITY,
    ROUTER_IDENTITY,
    CredentialLayout,
)

__all__ = ["access_control", "secure_config", "tls_settings"]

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


def access_control(swarm: str, vehicle_ids: Sequence[str]) -> dict[str, Any]:
    """The ``access_control`` block every session of swarm ``swarm`` applies (module docstring)."""
    root = f"swarmlink/{swarm}"
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for vid in vehicle_ids:
        rules += [
            {"id": f"own-{vid}", "messages": ["put", "delete"], "flows": ["ingress"],
             "permission": "allow", "key_exprs": [f"{root}/agent/{vid}/**"]},
            {"id": f"alive-{vid}", "messages": ["liveliness_token"], "flows": ["ingress"],
             "permission": "allow", "key_exprs": [f"{root}/alive/{vid}"]},
        ]
        subjects.append({"id": f"vehicle-{vid}", "cert_common_names": [vid]})
        policies.append({"id": f"speak-{vid}", "rules": [f"own-{vid}", f"alive-{vid}"],
                         "subjects": [f"vehicle-{vid}"]})
    rules += [
        {"id": "read", "messages": list(_READ), "flows": ["ingress"], "permission": "allow",
         "key_exprs": [f"{root}/**"]},
        {"id": "deliver", "messages": list(_DELIVER), "flows": ["egress"], "permission": "allow",
         "key_exprs": [f"{root}/**"]},
        {"id": "relay", "messages": ["put", "delete"], "flows": ["ingress"], "permission": "allow",
         "key_exprs": [f"{root}/agent/**"]},
        {"id": "relay-alive", "messages": ["liveliness_token"], "flows": ["ingress"],
         "permission": "allow", "key_exprs": [f"{root}/alive/**"]},
    ]
    subjects += [
        {"id": "members", "cert_common_names": [*vehicle_ids, ROUTER_IDENTITY, MONITOR_IDENTITY]},
        {"id": "routers", "cert_common_names": [ROUTER_IDENTITY]},
    ]
    policies += [
        {"id": "members-read", "rules": ["read", "deliver"], "subjects": ["members"]},
        {"id": "routers-relay", "rules": ["relay", "relay-alive"], "subjects": ["routers"]},
    ]
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def secure_config(config: zenoh.Config, layout: CredentialLayout, identity: str, swarm: str,
                  vehicle_ids: Sequence[str]) -> zenoh.Config:
    """``config`` with mutual TLS as ``identity`` and the swarm's access control (in place)."""
    for key, value in tls_settings(layout, identity).items():
        config.insert_json5(f"transport/link/{key}", json.dumps(value))
    config.insert_json5("access_control", json.dumps(access_control(swarm, vehicle_ids)))
    return config
