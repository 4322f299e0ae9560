"""Whom one agent hears, and how long what it heard counts as fresh.

Its graph neighbours' states come at the full control rate; every other vehicle's only as a
digest, once every ``digest_every`` ticks (``DIGEST_RATE_HZ``), so a non-neighbour's state
counts as fresh for ``other_stale_after_s``: three digest periods, at least the mission's
``network.stale_after_s``. ``graph_neighbours`` says who the neighbours are.

Rules: pure; no I/O, no clock, no logging. It only derives these from the mission; the agent
(``agent_machine.Agent``) keeps the states and judges them.
"""

from __future__ import annotations

from .mission import Mission

__all__ = ["DIGEST_RATE_HZ", "digest_every", "graph_neighbours", "other_stale_after_s"]

DIGEST_RATE_HZ = 2.0
"""How often an agent also publishes its state as a digest, for the agents not its neighbours."""


def digest_every(rate_hz: float) -> int:
    """Every how many ticks an agent also publishes its state as a digest (at least every one)."""
    return max(1, round(rate_hz / DIGEST_RATE_HZ))


def other_stale_after_s(stale_after_s: float, rate_hz: float) -> float:
    """How old [s] a non-neighbour's state may be and still count as fresh: three digest
    periods, and never less than a neighbour's ``stale_after_s``."""
    digest_period_s = digest_every(rate_hz) / rate_hz
    return max(stale_after_s, 3.0 * digest_period_s)


def graph_neighbours(mission: Mission, vehicle_id: str) -> tuple[str, ...]:
    """The ids of ``vehicle_id``'s neighbours in the mission's graph, in edge order."""
    index = mission.index_of(vehicle_id)
    return tuple(mission.ids[int(j) if int(i) == index else int(i)]
                 for i, j in mission.edge_array().tolist() if index in (int(i), int(j)))

