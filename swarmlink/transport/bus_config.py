"""Zenoh session configuration for the swarm bus: ``zenoh_config`` and the settings it applies.

This module owns turning the ``--zenoh-*`` flags, a Zenoh config file and an optional
``zenoh_security.BusSecurity`` into one ``zenoh.Config``: the modes, the endpoints (checked by
Zenoh as they are inserted, each bad value a ``BusConfigError`` naming it), multicast scouting
off with explicit endpoints, and ``LOSSY_LINK_SETTINGS``; and the wording of Zenoh's errors
(``zerror_text``) for every bus module. It must not open sessions, declare anything or know
the key expressions: a config is data until ``session_lifetime.open_session`` opens it.

Facts about zenoh-python 1.10 this module relies on:

- ``Config.insert_json5(path, json_text)`` with paths ``mode``, ``connect/endpoints``,
  ``listen/endpoints``, ``scouting/multicast/enabled``, ``adminspace/enabled``. Bad values
  raise ``zenoh.ZError`` at insert time; ``Config.from_file`` accepts only ``.json``,
  ``.json5`` and ``.yaml`` files.
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Final

import zenoh

from swarmlink.errors import BusConfigError

if TYPE_CHECKING:  # a plain bus does not load the certificate code
    from swarmlink.transport.zenoh_security import BusSecurity

__all__ = ["MODES", "LOSSY_LINK_SETTINGS", "zenoh_config"]

MODES: Final = ("peer", "client", "router")

LOSSY_LINK_SETTINGS: Final[dict[str, Any]] = {
    "transport/link/tx/lease": 30_000,
    "transport/link/tx/keep_alive": 10,
    "connect/retry": {"period_init_ms": 250, "period_max_ms": 1_000, "period_increase_factor": 2},
}
"""Zenoh settings for radio links, applied wherever a config file leaves Zenoh's default.

Measured with nftables loss in network namespaces (docs/swarm-bus.md#the-swarm-bus-under-loss): with
Zenoh's 10 s lease and 4 keep-alives per lease, 30 % random loss let links expire and
liveliness tokens vanish (a neighbour "left" and everyone hovered); a 30 s lease with 10
keep-alives (one every 3 s) kept every token. Shorter open/accept timeouts and a 0.25-1 s
reconnect period bring a link back soon after a cut heals instead of up to 10 s later. A
crashed agent's token then lingers up to 30 s, which costs nothing: its neighbours go by the
age of its last state (``network.stale_after_s``) and hover at once."""

_RUST_LOCATION: Final = re.compile(r"\s+at \S+\.rs:\d+\.?")
_RUST_MESSAGE: Final = re.compile(
    r'Message \{ msg: "(?P<msg>.*)", location: '
    r"(?:Some\(Location \{ line: (?P<line>\d+), column: (?P<column>\d+) \}\)|None) \}",
    re.DOTALL,
)


def zenoh_config(
    connect: Sequence[str],
    listen: Sequence[str],
    config_file: str | None,
    mode: str | None = None,
    *,
    flags: tuple[str, str] = ("--zenoh-connect", "--zenoh-listen"),
    security: BusSecurity | None = None,
) -> zenoh.Config:
    """Build a session configuration from the ``--zenoh-*`` flags.

    The JSON5 file (``--zenoh-config``) is loaded first, so TLS, authentication and access
    control are configured the way Zenoh documents them; the flags then replace the file's
    values (flags win, as in zenohd). Whenever ``connect`` or ``listen`` is given, multicast scouting is
    turned off: explicit endpoints mean the operator chose the topology, and tests and CI must
    never depend on multicast.

    Args:
        connect: endpoints to connect to, e.g. ``["tcp/127.0.0.1:7447"]``; replace the file's.
        listen: endpoints to listen on; replace the file's (empty: keep the file's or Zenoh's
            default, which for a peer is ``tcp/[::]:0``).
        config_file: path of a Zenoh config (``.json5``, ``.json`` or ``.yaml``), or None.
        mode: ``"peer"``, ``"client"`` or ``"router"``; None keeps the file's mode, or Zenoh's
            default (peer) without a file.
        flags: the command-line names of ``connect`` and ``listen``, for error messages.
        security: who this session is on a secure bus (``zenoh_security.BusSecurity``): mutual
            TLS links only and the swarm's access control, over the file's settings; its
            endpoints must then be ``tls/``. None: the file's settings (or plain TCP).

    Returns:
        A config for ``PeerBus`` or ``zenoh.open``.

    Raises:
        BusConfigError: the file cannot be read or is invalid, an endpoint is malformed, or the
            mode is unknown; the message names the file or the value.
    """
    if mode is not None and mode not in MODES:
        raise BusConfigError(f"zenoh mode must be one of {', '.join(MODES)}; got {mode!r}")
    if config_file is not None:
        try:
            config = zenoh.Config.from_file(config_file)
        except zenoh.ZError as exc:
            raise BusConfigError(f"zenoh config {config_file}: {zerror_text(exc)}") from exc
    else:
        config = zenoh.Config()
    if mode is not None:
        insert_setting(config, "mode", mode, "zenoh mode")
    if connect:
        insert_setting(config, "connect/endpoints", list(connect), f"{flags[0]} endpoint")
    if listen:
        insert_setting(config, "listen/endpoints", list(listen), f"{flags[1]} endpoint")
    if connect or listen:
        insert_setting(config, "scouting/multicast/enabled", False, "scouting")
    plain = zenoh.Config()
    for path, value in LOSSY_LINK_SETTINGS.items():
        if config.get_json(path) == plain.get_json(path):  # a value the file chose is kept
            insert_setting(config, path, value, path)
    if security is not None:
        try:
            security.apply(config)
        except zenoh.ZError as exc:
            raise BusConfigError(f"secure bus settings: {zerror_text(exc)}") from exc
    return config


def insert_setting(config: zenoh.Config, path: str, value: Any, what: str) -> None:
    """``config[path] = value`` (as JSON), turning Zenoh's error into a BusConfigError
    (package-internal: also ``zenoh_router.py``'s admin-space switch)."""
    try:
        config.insert_json5(path, json.dumps(value))
    except zenoh.ZError as exc:
        raise BusConfigError(f"{what} {value!r}: {zerror_text(exc, location=False)}") from exc


def zerror_text(exc: BaseException, *, location: bool = True) -> str:
    """Zenoh's message without the Rust debug wrapping and source locations (noise for a user);
    package-internal, for every bus module's error text.

    ``Json5Err(Message { msg: "...", location: Some(Location { line: 1, column: 8 }) })``
    becomes ``line 1, column 8: ...`` (just ``...`` with ``location=False``, for values whose
    position in Zenoh's internal JSON text means nothing to the user).
    """
    text = _RUST_LOCATION.sub("", str(exc)).strip()
    match = _RUST_MESSAGE.search(text)
    if match is None:
        return text
    if not (location and match["line"]):
        return match["msg"]
    return f"line {match['line']}, column {match['column']}: {match['msg']}"
