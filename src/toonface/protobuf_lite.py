"""A minimal protobuf wire-format reader (enough for MediaPipe's geometry metadata).

Only the wire types used there: varint (0), 64-bit (1), length-delimited (2) and 32-bit (5).
"""
from __future__ import annotations

import struct
from collections import defaultdict


def _varint(buf: bytes, pos: int) -> tuple[int, int]:
    result = shift = 0
    while True:
        b = buf[pos]
        pos += 1
        result |= (b & 0x7F) << shift
        if not b & 0x80:
            return result, pos
        shift += 7


def parse_message(buf: bytes) -> dict[int, list]:
    """Field number -> list of raw values (int for varints, bytes for length-delimited,
    4/8-byte ``bytes`` for fixed-width fields)."""
    fields: dict[int, list] = defaultdict(list)
    pos, end = 0, len(buf)
    while pos < end:
        key, pos = _varint(buf, pos)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, pos = _varint(buf, pos)
        elif wire == 1:
            value, pos = buf[pos:pos + 8], pos + 8
        elif wire == 2:
            n, pos = _varint(buf, pos)
            value, pos = buf[pos:pos + n], pos + n
        elif wire == 5:
            value, pos = buf[pos:pos + 4], pos + 4
        else:
            raise ValueError(f"unsupported protobuf wire type {wire} at byte {pos}")
        fields[number].append(value)
    return dict(fields)


def repeated_float32(values: list) -> list[float]:
    """Decode a repeated float field stored packed (one bytes blob) or unpacked (4-byte items)."""
    out: list[float] = []
    for v in values:
        out.extend(struct.unpack(f"<{len(v) // 4}f", v))
    return out


def repeated_varint(values: list) -> list[int]:
    """Decode a repeated varint field stored packed (bytes) or unpacked (ints)."""
    out: list[int] = []
    for v in values:
        if isinstance(v, int):
            out.append(v)
        else:
            pos = 0
            while pos < len(v):
                x, pos = _varint(v, pos)
                out.append(x)
    return out
