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
from swarmlink.transport.bus_config import LOSSY_LINK_SETTINGS, MODES, zenoh_config
from swarmlink.transport.bus_keys import (
    alive_key,
    alive_selector,
    digest_key,
    digest_selector,
    sender_from_alive_key,
    sender_from_state_key,
    state_key,
    state_selector,
)
from swarmlink.transport.peer_bus import (
    DROP_LOG_INTERVAL_S,
    DROP_REASONS,
    MAX_SEQ_RATE_HZ,
    MAX_STAMP_AHEAD_S,
    MAX_STAMP_BACK_S,
    RESYNC_AFTER_S,
    RESYNC_MIN_STATES,
    PeerBus,
    ReceivedState,
)
from swarmlink.transport.session_lifetime import (
    CLOSE_TIMEOUT_S,
    abandoned_closes,
    exit_if_a_close_was_abandoned,
)
from swarmlink.transport.shared_session import SharedSession
from swarmlink.transport.zenoh_router import Router

__all__ = [
    "DROP_REASONS",
    "DROP_LOG_INTERVAL_S",
    "MAX_SEQ_RATE_HZ",
    "MAX_STAMP_AHEAD_S",
    "MAX_STAMP_BACK_S",
    "RESYNC_AFTER_S",
    "RESYNC_MIN_STATES",
    "BusConfigError",
    "ReceivedState",
    "PeerBus",
    "SharedSession",
    "Router",
    "zenoh_config",
    "state_key",
    "state_selector",
    "digest_key",
    "digest_selector",
    "alive_key",
    "alive_selector",
    "sender_from_state_key",
    "sender_from_alive_key",
    # Imported from here before the split, but not in its __all__ then:
    "MODES",
    "LOSSY_LINK_SETTINGS",
    "CLOSE_TIMEOUT_S",
    "abandoned_closes",
    "exit_if_a_close_was_abandoned",
]
