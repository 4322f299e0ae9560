"""The AgentState wire format: ``encode_state`` / ``decode_state``, schema version ``"v": 1``.

This module owns the bytes agents exchange about themselves, and the rules a received message
must pass before anything else sees it. It converts values to bytes and back; it must not open
sockets, read clocks, log, or know about Zenoh (the bus decides what a rejection costs).

Wire format (a contract between agents; changing it means bumping ``SCHEMA_VERSION``)
------------------------------------------------------------------------------------------

One UTF-8 JSON object per message, compact (no spaces), with exactly these keys::

    {"v":1,"id":"a1","sq":42,"t":1765600000.125,"ph":"formation",
     "p":[10.0,-2.5,-5.0],"u":[0.5,0.0,0.0],"y":1.5708,"V":0.031,"dg":false}

====  ===============  ================================================================
key   field            rule
====  ===============  ================================================================
v     schema version   integer, exactly 1 (checked first: a v2 message is "version")
id    ``sender``       string matching ``[A-Za-z0-9_-]{1,64}``; must equal the id in the
                       key expression it arrived on (``swarmlink/<swarm>/agent/<id>/state``)
sq    ``seq``          integer 0 <= sq <= 2**53 (exact in every JSON reader); strictly
                       increasing for the life of one sender process
t     ``stamp_s``      finite number: the sender's wall clock when it built the message
                       [UNIX s]; receivers use it only to recognise a restarted sender
ph    ``phase``        string matching ``[A-Za-z0-9_-]{1,32}``: the sender's flight phase
p     ``pos_ned_m``    3 finite numbers [m; mission frame NED: north, east, down]
u     ``vel_ned_m_s``  3 finite numbers [m/s; mission frame NED]
y     ``yaw_rad``      finite number [rad; heading from north, positive towards east]
V     ``v_share``      finite number >= 0: the sender's share of the Lyapunov function V
dg    ``degraded``     boolean: the sender flies on stale or partial neighbour data
====  ===============  ================================================================

Numbers may be JSON integers or floats (``1`` reads as ``1.0`` in float fields), never booleans.
Unknown keys are refused: the schema is closed, so any addition is a new version. ``NaN`` and
``Infinity`` (which Python's ``json`` would otherwise accept) are refused, as are numbers too
large for a float.

Every refusal is a ``StateMessageError`` (a ``PeerMessageError``) whose ``reason`` is one of
``REJECT_REASONS`` and whose message names the key, the rule and what arrived.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from typing import Any, Final

from swarmlink.errors import PeerMessageError

__all__ = [
    "SCHEMA_VERSION",
    "REJECT_REASONS",
    "AgentState",
    "StateMessageError",
    "encode_state",
    "decode_state",
    "is_valid_id",
]

SCHEMA_VERSION: Final = 1
"""The only value of ``"v"`` this module writes or reads."""

REJECT_REASONS: Final = ("decode", "version", "schema", "nonfinite", "spoofed")
"""Why ``decode_state`` refuses a message:

- ``decode``: not UTF-8, not JSON, or not a JSON object;
- ``version``: ``"v"`` missing or not ``SCHEMA_VERSION``;
- ``schema``: missing or unknown keys, wrong types, wrong vector lengths, bad id or phase text,
  out-of-range seq or v_share;
- ``nonfinite``: NaN, infinity, or a number too large for a float;
- ``spoofed``: the sender id differs from the one in the key expression.
"""

_ID_RE: Final = re.compile(r"[A-Za-z0-9_-]{1,64}")
_PHASE_RE: Final = re.compile(r"[A-Za-z0-9_-]{1,32}")
_MAX_SEQ: Final = 2**53
_KEYS: Final = frozenset({"v", "id", "sq", "t", "ph", "p", "u", "y", "V", "dg"})
_SHOW_CHARS: Final = 40


@dataclass(frozen=True, slots=True)
class AgentState:
    """What one agent tells the others about itself, once per tick."""

    sender: str
    """Agent id, ``[A-Za-z0-9_-]{1,64}``; the same id as in the mission file."""
    seq: int
    """Message counter, strictly increasing for the life of the sender process."""
    stamp_s: float
    """Sender's wall clock when the state was taken [UNIX s]."""
    phase: str
    """Sender's flight phase (its state machine's state name), ``[A-Za-z0-9_-]{1,32}``."""
    pos_ned_m: tuple[float, float, float]
    """Position [m; mission frame NED]."""
    vel_ned_m_s: tuple[float, float, float]
    """Velocity [m/s; mission frame NED]."""
    yaw_rad: float
    """Heading [rad; from north, positive towards east]."""
    v_share: float
    """The sender's share of the Lyapunov function V (>= 0)."""
    degraded: bool
    """True while the sender flies on stale or partial neighbour data."""


class StateMessageError(PeerMessageError):
    """A received state message was refused; ``reason`` is one of ``REJECT_REASONS``.

    Args:
        reason: the category, for counting.
        message: what was wrong, the rule, and what arrived.
    """

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason
        """One of ``REJECT_REASONS``."""


def is_valid_id(text: str) -> bool:
    """Whether ``text`` is a valid agent id on the wire (``[A-Za-z0-9_-]{1,64}``)."""
    return _ID_RE.fullmatch(text) is not None


def encode_state(state: AgentState) -> bytes:
    """Serialise ``state`` to the wire format described in the module docstring.

    The result is checked with ``decode_state``, so this never emits a message peers would
    refuse; that costs a few microseconds once per tick and saves a silent partition.

    Args:
        state: the state to send.

    Returns:
        Compact UTF-8 JSON.

    Raises:
        ValueError: ``state`` breaks a wire rule (a NaN, a bad id, a negative seq, ...); the
            message names the field.
    """
    obj = {
        "v": SCHEMA_VERSION,
        "id": state.sender,
        "sq": state.seq,
        "t": state.stamp_s,
        "ph": state.phase,
        "p": list(state.pos_ned_m),
        "u": list(state.vel_ned_m_s),
        "y": state.yaw_rad,
        "V": state.v_share,
        "dg": state.degraded,
    }
    try:
        payload = json.dumps(obj, separators=(",", ":"), allow_nan=False).encode("utf-8")
    except (TypeError, ValueError) as exc:
        raise ValueError(f"cannot encode AgentState from {state.sender!r}: {exc}") from exc
    try:
        decode_state(payload)
    except StateMessageError as exc:
        # Re-raised as a plain ValueError: this is our own misuse, not a remote peer's fault.
        raise ValueError(f"cannot encode AgentState from {state.sender!r}: {exc}") from None
    return payload


def decode_state(payload: bytes, *, key_sender: str | None = None) -> AgentState:
    """Parse and check one state message.

    Args:
        payload: the received bytes.
        key_sender: the agent id taken from the key expression the message arrived on; when
            given, the message's own ``"id"`` must equal it (anti-spoofing).

    Returns:
        The state, with every float field a ``float``.

    Raises:
        StateMessageError: the message breaks a rule of the wire format; ``reason`` says which
            kind (see ``REJECT_REASONS``).
    """
    try:
        text = payload.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise StateMessageError("decode", f"state message: must be UTF-8; got {exc}") from None
    try:
        obj = json.loads(text)
    except (ValueError, RecursionError) as exc:
        # ValueError covers JSONDecodeError and the int-digits limit of Python 3.11.
        raise StateMessageError(
            "decode", f"state message: must be JSON; got {_show(text)} ({exc})"
        ) from None
    if type(obj) is not dict:
        raise StateMessageError(
            "decode", f"state message: must be a JSON object; got {type(obj).__name__}"
        )
    version = obj.get("v")
    if type(version) is not int or version != SCHEMA_VERSION:
        got = "nothing" if "v" not in obj else _show(version)
        raise StateMessageError(
            "version", f"state message: 'v' (schema version) must be {SCHEMA_VERSION}; got {got}"
        )
    if obj.keys() != _KEYS:
        raise StateMessageError("schema", _keys_problem(obj))

    sender = obj["id"]
    if type(sender) is not str or _ID_RE.fullmatch(sender) is None:
        raise StateMessageError(
            "schema", f"state message: 'id' (sender) must match [A-Za-z0-9_-]{{1,64}}; "
            f"got {_show(sender)}"
        )
    if key_sender is not None and sender != key_sender:
        raise StateMessageError(
            "spoofed", f"state message: 'id' must match the key expression's agent "
            f"{key_sender!r}; got {_show(sender)}"
        )
    seq = obj["sq"]
    if type(seq) is not int or not 0 <= seq <= _MAX_SEQ:
        raise StateMessageError(
            "schema", f"state message: 'sq' (seq) must be an integer in [0, 2**53]; "
            f"got {_show(seq)}"
        )
    phase = obj["ph"]
    if type(phase) is not str or _PHASE_RE.fullmatch(phase) is None:
        raise StateMessageError(
            "schema", f"state message: 'ph' (phase) must match [A-Za-z0-9_-]{{1,32}}; "
            f"got {_show(phase)}"
        )
    degraded = obj["dg"]
    if type(degraded) is not bool:
        raise StateMessageError(
            "schema", f"state message: 'dg' (degraded) must be true or false; got {_show(degraded)}"
        )
    v_share = _number(obj, "V", "v_share")
    if v_share < 0.0:
        raise StateMessageError(
            "schema", f"state message: 'V' (v_share) must be >= 0; got {v_share!r}"
        )
    return AgentState(
        sender,
        seq,
        _number(obj, "t", "stamp_s"),
        phase,
        _vector(obj, "p", "pos_ned_m"),
        _vector(obj, "u", "vel_ned_m_s"),
        _number(obj, "y", "yaw_rad"),
        v_share,
        degraded,
    )


def _number(obj: dict[str, Any], key: str, field: str) -> float:
    """``obj[key]`` as a finite float, or ``StateMessageError`` naming ``key`` and ``field``."""
    return _as_float(obj[key], key, -1, field)


def _vector(obj: dict[str, Any], key: str, field: str) -> tuple[float, float, float]:
    """``obj[key]`` as 3 finite floats, or ``StateMessageError`` naming ``key`` and ``field``."""
    value = obj[key]
    if type(value) is not list or len(value) != 3:
        got = f"{len(value)} items" if type(value) is list else _show(value)
        raise StateMessageError(
            "schema", f"state message: '{key}' ({field}) must be a list of 3 numbers "
            f"(north, east, down); got {got}"
        )
    return (
        _as_float(value[0], key, 0, field),
        _as_float(value[1], key, 1, field),
        _as_float(value[2], key, 2, field),
    )


def _as_float(value: object, key: str, index: int, field: str) -> float:
    """``value`` as a finite float; on error name ``key`` (and ``[index]`` when >= 0)."""
    # type() identity checks, not isinstance: bool is an int subclass and must not pass.
    kind = type(value)
    if kind is float:
        if math.isfinite(value):  # type: ignore[arg-type]  # kind is float
            return value  # type: ignore[return-value]  # kind is float
        problem, reason = f"must be finite; got {value!r}", "nonfinite"
    elif kind is int:
        try:
            return float(value)  # type: ignore[arg-type]  # kind is int
        except OverflowError:
            problem = f"must fit a float; got an integer of {len(str(value))} digits"
            reason = "nonfinite"
    else:
        problem, reason = f"must be a number; got {_show(value)}", "schema"
    where = key if index < 0 else f"{key}[{index}]"
    raise StateMessageError(reason, f"state message: '{where}' ({field}) {problem}")


def _keys_problem(obj: dict[str, Any]) -> str:
    """Describe how the keys of ``obj`` differ from the schema's."""
    missing = sorted(_KEYS - obj.keys())
    unknown = sorted(str(k) for k in obj.keys() - _KEYS)
    parts = []
    if missing:
        parts.append(f"missing {', '.join(repr(k) for k in missing)}")
    if unknown:
        listed = ", ".join(repr(k) for k in unknown)
        parts.append(f"unknown {listed if len(listed) <= _SHOW_CHARS else listed[:37] + '...'}")
    return (
        f"state message: keys must be exactly {', '.join(sorted(_KEYS))}; got {'; '.join(parts)}"
    )


def _show(value: object) -> str:
    """A short repr for error messages: a hostile payload must not flood the log."""
    text = repr(value)
    if len(text) > _SHOW_CHARS:
        return text[: _SHOW_CHARS - 3] + "..."
    return text
