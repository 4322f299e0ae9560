"""The swarm's meeting point: ``Router``, a Zenoh session in router mode.

This module owns the router that ``swarmlink run`` embeds and ``swarmlink router`` runs on its
own: its config (``zenoh_config`` with ``mode="router"`` and the admin space on), the endpoints
it really bound (read from its admin space), and who is connected to it. It must not publish
or keep agent states, know the key expressions, or run anything of a flight.

Facts about zenoh-python 1.10 this module relies on:

- ``mode: "router"`` is supported by ``zenoh.open``. Since Zenoh 1.9 peers form a clique: a
  router introduces peers to each other (gossip, on by default) and they then talk directly;
  it no longer relays between peers that cannot reach each other (``peers_failover_brokering``
  was removed). Sessions in ``mode: "client"`` are relayed by the router.
- A router's bound port (for ``tcp/127.0.0.1:0``) can be read from its admin space at
  ``@/<zid>/router`` (JSON with ``locators``) once ``adminspace/enabled`` is true.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from typing import TYPE_CHECKING

import zenoh

from swarmlink.errors import BusConfigError
from swarmlink.transport.bus_config import insert_setting, zenoh_config
from swarmlink.transport.session_lifetime import BUS_LOGGER_NAME, close_quietly, open_session

if TYPE_CHECKING:  # a plain bus does not load the certificate code
    from swarmlink.transport.zenoh_security import BusSecurity

__all__ = ["Router"]

log = logging.getLogger(BUS_LOGGER_NAME)


class Router:
    """A Zenoh session in router mode: the swarm's meeting point (``swarmlink run`` embeds one;
    ``swarmlink router`` runs one on its own, for the field).

    Agents connect to ``endpoints``; with Zenoh's gossip (on by default) peers learn each other
    through the router and connect directly, and clients are relayed by it. Routers may connect
    to each other (``connect``), so that a swarm spread over several radios has more than one
    meeting point. The router's admin space is enabled (read-only, Zenoh's default
    permissions) so that a listen port of 0 can be resolved to the port the OS chose, with no
    free-port race, and so that ``sessions`` can say who is connected.

    Args:
        listen: the endpoint(s) to listen on, e.g. ``"tcp/127.0.0.1:0"`` (any free loopback port).
        connect: routers (or peers) to connect to, e.g. ``["tcp/198.18.0.2:7447"]``.
        config_file: an optional Zenoh config file applied first (see ``zenoh_config``).
        security: the router's identity on a secure bus (see ``zenoh_config``); None: plain.
        timeout_s: how long to wait for the admin space to report the bound endpoints [s].

    Raises:
        BusConfigError: an endpoint or the file is invalid, the port is in use, or the bound
            endpoints could not be read within ``timeout_s``.
    """

    def __init__(
        self, listen: str | Sequence[str] = "tcp/127.0.0.1:0", *,
        connect: Sequence[str] = (), config_file: str | None = None,
        security: BusSecurity | None = None, timeout_s: float = 5.0,
    ) -> None:
        endpoints = [listen] if isinstance(listen, str) else list(listen)
        config = zenoh_config(list(connect), endpoints, config_file, mode="router",
                              security=security)
        insert_setting(config, "adminspace/enabled", True, "adminspace")
        self._session = open_session(config, f"the router on {', '.join(endpoints) or 'its default endpoints'}")
        try:
            self.endpoints: tuple[str, ...] = _bound_locators(self._session, timeout_s)
            """The endpoints the router listens on, with real port numbers."""
        except BaseException:
            self.close()
            raise
        log.info("zenoh router listening on %s", ", ".join(self.endpoints))

    def sessions(self, timeout_s: float = 2.0) -> list[tuple[str, str]]:
        """Who is connected now: (zid, "peer" | "client" | "router") per session, from the
        admin space; empty if it did not answer within ``timeout_s``."""
        selector = f"@/{self._session.zid()}/router"
        for reply in self._session.get(selector, timeout=timeout_s):
            sample = reply.ok
            if sample is None:
                continue
            try:
                listed = json.loads(sample.payload.to_bytes())["sessions"]
                return [(str(x["peer"]), str(x["whatami"])) for x in listed]
            except (ValueError, KeyError, TypeError):
                continue
        return []

    @property
    def session(self) -> zenoh.Session:
        """The router's own session (it can publish and subscribe like any other)."""
        return self._session

    def close(self) -> None:
        """Close the router. Idempotent; Zenoh's errors are logged, not raised (``close_quietly``)."""
        close_quietly("closing the zenoh router", [(self._session.close, "closing the zenoh router")], log)

    def __enter__(self) -> Router:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


def _bound_locators(session: zenoh.Session, timeout_s: float) -> tuple[str, ...]:
    """The router's listening locators, read from its admin space ``@/<zid>/router``."""
    selector = f"@/{session.zid()}/router"
    for reply in session.get(selector, timeout=timeout_s):
        sample = reply.ok
        if sample is None:
            continue
        try:
            locators = json.loads(sample.payload.to_bytes())["locators"]
        except (ValueError, KeyError, TypeError):
            continue
        if isinstance(locators, list) and locators and all(isinstance(x, str) for x in locators):
            return tuple(locators)
    raise BusConfigError(
        f"the zenoh router did not report its endpoints at {selector} within {timeout_s} s"
    )
