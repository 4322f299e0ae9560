"""The swarm bus over Eclipse Zenoh, as one import: re-exports of the modules that implement it.

This module owns no code. It keeps every name that callers import from
``swarmlink.transport.zenoh_bus`` working (the agent, the launcher, the CLI, tests, bench);
new code may import from here or from the home of a name:

- ``bus_keys.py``: the key expressions (``state_key``, ``digest_key``, ``alive_key``, their
  selectors, ``sender_from_*_key``);
- ``bus_config.py``: ``zenoh_config``, ``LOSSY_LINK_SETTINGS``, ``MODES``;
- ``session_lifetime.py``: opening and closing without hanging (``CLOSE_TIMEOUT_S``,
  ``abandoned_closes``, ``exit_if_a_close_was_abandoned``);
- ``peer_bus.py``: ``PeerBus``, ``ReceivedState``, ``DROP_REASONS`` and the keeping rules'
  constants;
- ``shared_session.py``: ``SharedSession``;
- ``zenoh_router.py``: ``Router``;
- ``swarmlink.errors``: ``BusConfigError``.

It must not define anything, nor be imported by those modules. A test that monkeypatches a
name must patch it where it is used (its home module), not here: rebinding a name in this
module changes nothing for the code that uses it. Every bus module logs as
``swarmlink.transport.zenoh_bus`` (``session_lifetime.BUS_LOGGER_NAME``).
"""

from __future__ import annotations

from swarmlink.errors import BusConfigError
from swarmlink.transport import bus_config, bus_keys, peer_bus, session_lifetime
from swarmlink.transport.bus_config import *  # noqa: F403 - this facade re-exports each part's API
from swarmlink.transport.bus_keys import *  # noqa: F403
from swarmlink.transport.peer_bus import *  # noqa: F403
from swarmlink.transport.session_lifetime import *  # noqa: F403
from swarmlink.transport.shared_session import SharedSession
from swarmlink.transport.zenoh_router import Router

__all__ = [
    "BusConfigError", "SharedSession", "Router",
    *bus_config.__all__, *bus_keys.__all__, *peer_bus.__all__, *session_lifetime.__all__,
]
