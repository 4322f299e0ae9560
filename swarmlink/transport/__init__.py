"""Transports at the edge of an agent: the vehicle link (MAVLink) and the peer bus (Zenoh)."""

__all__: list[str] = []
