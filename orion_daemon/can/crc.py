"""CRC-8 of every frame: SAE J1850 over the 11-bit frame ID and bytes 0..6.

Poly 0x1D, init 0xFF, final XOR 0xFF; the ID goes in first as two bytes (low,
high), so a payload that arrives on the wrong ID fails its check. The CRC
sits in byte 7.
"""

from __future__ import annotations


def _crc8_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC8 = _crc8_table()


def crc_update(data: bytes | bytearray | tuple[int, ...], crc: int = 0xFF) -> int:
    for b in data:
        crc = _CRC8[crc ^ b]
    return crc


def crc8_j1850(data: bytes | bytearray) -> int:
    """SAE J1850 CRC-8 (poly 0x1D, init 0xFF, final XOR 0xFF); check value 0x4B."""
    return crc_update(data) ^ 0xFF


def crc_seed(frame_id: int) -> int:
    """The CRC register after the frame ID's two bytes (precomputed per frame)."""
    return crc_update((frame_id & 0xFF, (frame_id >> 8) & 0xFF))


def crc8(frame_id: int, payload: bytes | bytearray) -> int:
    """The frame CRC: J1850 over the frame ID (2 bytes, little-endian) and ``payload``."""
    return crc_update(payload, crc_seed(frame_id)) ^ 0xFF


__all__ = ["crc8", "crc8_j1850", "crc_seed", "crc_update"]
