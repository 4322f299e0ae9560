"""CRC-16/MCRF4XX (the MAVLink X.25 checksum), fast when ``fastcrc`` is installed.

pymavlink itself prefers ``fastcrc``; the table-driven fallback keeps the mock working without it.
"""

from __future__ import annotations

__all__ = ["crc16_mcrf4xx"]


def _table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0x8408 if crc & 1 else crc >> 1
        table.append(crc)
    return table


_TABLE = _table()


def _crc16_python(data: bytes, crc: int = 0xFFFF) -> int:
    table = _TABLE
    for b in data:
        crc = (crc >> 8) ^ table[(crc ^ b) & 0xFF]
    return crc


try:
    from fastcrc import crc16 as _fast

    def crc16_mcrf4xx(data: bytes, crc: int = 0xFFFF) -> int:
        """CRC of ``data`` continuing from ``crc``."""
        return int(_fast.mcrf4xx(data, crc))
except ImportError:  # pragma: no cover - depends on the environment
    crc16_mcrf4xx = _crc16_python
