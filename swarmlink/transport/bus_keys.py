"""The swarm bus's key expressions: where each agent's state, digest and liveliness token live.

This module owns the key layout: every key swarmlink puts on or reads from Zenoh is built here
and nowhere else, and the sender is read back out of a key here. It must not import zenoh,
open sessions, or judge messages: it is strings checked against ``messages.is_valid_id``
(``peer_bus.py`` subscribes to these keys, ``zenoh_security.py`` authorises them).

Key expressions::

    swarmlink/{swarm}/agent/{agent_id}/state    one AgentState per tick (messages.py format)
    swarmlink/{swarm}/agent/{agent_id}/digest   the same AgentState at a few Hz (peer_bus.py)
    swarmlink/{swarm}/alive/{agent_id}          liveliness token, held while the agent runs
"""

from __future__ import annotations

from typing import Final

from swarmlink.errors import BusConfigError
from swarmlink.messages import is_valid_id

__all__ = [
    "state_key",
    "state_selector",
    "digest_key",
    "digest_selector",
    "alive_key",
    "alive_selector",
    "agent_keys",
    "swarm_keys",
    "sender_from_state_key",
    "sender_from_alive_key",
]

_ROOT: Final = "swarmlink"
_FORBIDDEN_CHARS: Final = frozenset("/*$#?")
_MAX_KEY_CACHE: Final = 1024


def state_key(swarm: str, agent_id: str) -> str:
    """``swarmlink/{swarm}/agent/{agent_id}/state``: where one agent publishes its state.

    Raises:
        BusConfigError: ``swarm`` is not a plain key segment, or ``agent_id`` is not a wire id.
    """
    return f"{_ROOT}/{_segment('swarm', swarm)}/agent/{_agent_segment(agent_id)}/state"


def state_selector(swarm: str) -> str:
    """``swarmlink/{swarm}/agent/*/state``: every agent's state in one swarm."""
    return f"{_ROOT}/{_segment('swarm', swarm)}/agent/*/state"


def digest_key(swarm: str, agent_id: str) -> str:
    """``swarmlink/{swarm}/agent/{agent_id}/digest``: one agent's state at the digest rate."""
    return f"{_ROOT}/{_segment('swarm', swarm)}/agent/{_agent_segment(agent_id)}/digest"


def digest_selector(swarm: str) -> str:
    """``swarmlink/{swarm}/agent/*/digest``: every agent's digest in one swarm."""
    return f"{_ROOT}/{_segment('swarm', swarm)}/agent/*/digest"


def alive_key(swarm: str, agent_id: str) -> str:
    """``swarmlink/{swarm}/alive/{agent_id}``: one agent's liveliness token."""
    return f"{_ROOT}/{_segment('swarm', swarm)}/alive/{_agent_segment(agent_id)}"


def alive_selector(swarm: str) -> str:
    """``swarmlink/{swarm}/alive/*``: every agent's liveliness token in one swarm."""
    return f"{_ROOT}/{_segment('swarm', swarm)}/alive/*"


def agent_keys(swarm: str, agent_id: str) -> str:
    """``swarmlink/{swarm}/agent/{agent_id}/**``: everything one agent may publish (its state and
    digest), as the access control grants it to that agent's certificate."""
    return f"{_ROOT}/{_segment('swarm', swarm)}/agent/{_agent_segment(agent_id)}/**"


def swarm_keys(swarm: str, section: str = "") -> str:
    """``swarmlink/{swarm}/**``, or ``swarmlink/{swarm}/{section}/**`` for ``agent`` or
    ``alive``: what the access control lets members read and routers relay."""
    if section not in ("", "agent", "alive"):
        raise ValueError(f"section must be '', 'agent' or 'alive'; got {section!r}")
    root = f"{_ROOT}/{_segment('swarm', swarm)}"
    return f"{root}/{section}/**" if section else f"{root}/**"


def sender_from_state_key(key: str) -> str | None:
    """The agent id in a state key, or None if ``key`` is not ``swarmlink/*/agent/<id>/state``
    with a valid wire id (see ``messages.is_valid_id``)."""
    return _sender_from_agent_key(key, "state")


def cached_sender(key: str, leaf: str, senders_by_key: dict[str, str | None]) -> str | None:
    """``_sender_from_agent_key`` through a bounded cache of the keys seen so far (package-internal:
    the receive paths of ``peer_bus.py`` and ``shared_session.py``, one cache per subscription)."""
    # Read and written from Zenoh's threads without a lock: single dict operations are atomic
    # in CPython, and a race can only overshoot the size cap by a few keys.
    sender = senders_by_key.get(key, "")
    if sender == "":
        sender = _sender_from_agent_key(key, leaf)
        if len(senders_by_key) < _MAX_KEY_CACHE:
            senders_by_key[key] = sender
    return sender


def _sender_from_agent_key(key: str, leaf: str) -> str | None:
    parts = key.split("/")
    if len(parts) != 5 or parts[0] != _ROOT or parts[2] != "agent" or parts[4] != leaf:
        return None
    return parts[3] if is_valid_id(parts[3]) else None


def sender_from_alive_key(key: str) -> str | None:
    """The agent id in a liveliness key, or None if ``key`` is not ``swarmlink/*/alive/<id>``."""
    parts = key.split("/")
    if len(parts) != 4 or parts[0] != _ROOT or parts[2] != "alive":
        return None
    return parts[3] if is_valid_id(parts[3]) else None


def _segment(name: str, value: str) -> str:
    """``value`` if it can stand as one literal key-expression segment; else BusConfigError."""
    if not isinstance(value, str) or not value or _FORBIDDEN_CHARS.intersection(value):
        raise BusConfigError(
            f"{name} must be a non-empty Zenoh key segment without '/', '*', '$', '#' or '?'; "
            f"got {value!r}"
        )
    return value


def _agent_segment(agent_id: str) -> str:
    """``agent_id`` if it is a valid wire id (so receivers will accept its messages)."""
    if not isinstance(agent_id, str) or not is_valid_id(agent_id):
        raise BusConfigError(f"agent id must match [A-Za-z0-9_-]{{1,64}}; got {agent_id!r}")
    return agent_id
