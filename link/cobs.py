"""Consistent Overhead Byte Stuffing (Cheshire and Baker, 1999).

:func:`encode` removes every 0x00 from a block (at most one byte of overhead
per 254), so 0x00 can delimit frames on the wire; :func:`decode` reverses it
and raises :class:`CobsError` on a malformed block.
"""
from __future__ import annotations


class CobsError(ValueError):
    """A block that is not valid COBS (a code byte pointing past the end, or a zero)."""


def encode(data: bytes) -> bytes:
    """COBS-encode ``data`` (no trailing delimiter); canonical: no empty group after a
    full 254-byte run that ends the data."""
    out = bytearray([0])
    code_pos, code = 0, 1
    n = len(data)
    for i, b in enumerate(data):
        if b == 0:
            out[code_pos] = code
            code_pos, code = len(out), 1
            out.append(0)
            continue
        out.append(b)
        code += 1
        if code == 0xFF and i + 1 < n:
            out[code_pos] = code
            code_pos, code = len(out), 1
            out.append(0)
    out[code_pos] = code
    return bytes(out)


def decode(block: bytes) -> bytes:
    """Decode one COBS block (without its 0x00 delimiter).

    Raises
    ------
    CobsError
        If the block contains a zero or a code byte runs past its end.
    """
    out = bytearray()
    i, n = 0, len(block)
    while i < n:
        code = block[i]
        if code == 0:
            raise CobsError("zero byte inside a COBS block")
        end = i + code
        if end > n:
            raise CobsError("COBS code runs past the end of the block")
        chunk = block[i + 1 : end]
        if 0 in chunk:
            raise CobsError("zero byte inside a COBS block")
        out += chunk
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)
