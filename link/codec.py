"""Messages of the lipcap link and their wire encoding (specification: docs/protocol.md).

A frame on the wire is ``COBS(payload || CRC16) 0x00``. The payload, all
little-endian::

    offset size  field
    0      1     protocol version (1)
    1      1     message type: 1 HELLO, 2 COEFFS, 3 STATUS, 4 COEFFS16
    2      2     sequence number (u16, wraps)
    4      8     capture timestamp, µs on the sender's monotonic clock (u64)
    12     1     flags: bit 0 lips found, bit 1 held, bit 2 neutral
    13     …     body (by type, below)

    HELLO   character id (8 bytes), n_character (u8), n_lip (u8), nominal rate (u16, 1/100 Hz)
    COEFFS  n_character (u8), n_lip (u8), then n_character + n_lip float32
    STATUS  code (u8): 0 heartbeat, 1 no lips, 2 device lost, 3 shutting down
    COEFFS16  as COEFFS, the values as int16 fixed point: value = int16 / 4096 (±7.9998 SD,
            within 1/8192 SD of what was meant); the encoder sends it for a message built with
            ``compact=True`` when every value fits, else COEFFS

The CRC is CRC-16/CCITT-FALSE over the payload, appended little-endian.

:class:`Decoder` takes byte chunks of any size and yields messages; it never
raises on bad bytes, counts what it dropped, and resynchronises at the next
0x00. :func:`encode` refuses what must never reach the puppet (NaN, inf,
counts that do not fit).
"""
from __future__ import annotations

import binascii
import math
import struct
from dataclasses import dataclass, field
from typing import Iterator

from lipcap.errors import LipcapError

from . import cobs

PROTOCOL_VERSION = 1
HELLO, COEFFS, STATUS, COEFFS16 = 1, 2, 3, 4
TYPE_NAMES = {HELLO: "HELLO", COEFFS: "COEFFS", STATUS: "STATUS", COEFFS16: "COEFFS16"}
FLAG_FOUND, FLAG_HELD, FLAG_NEUTRAL = 1, 2, 4
STATUS_HEARTBEAT, STATUS_NO_LIPS, STATUS_DEVICE_LOST, STATUS_SHUTDOWN = 0, 1, 2, 3
STATUS_NAMES = {0: "heartbeat", 1: "no lips", 2: "device lost", 3: "shutting down"}

HEADER = struct.Struct("<BBHQB")  # version, type, seq, timestamp_us, flags
_CRC = struct.Struct("<H")
MAX_PAYLOAD = 240  # bytes before the CRC; anything longer is dropped and counted
MAX_FRAME = MAX_PAYLOAD + 2 + MAX_PAYLOAD // 254 + 2  # COBS(payload+CRC) and its delimiter
MAX_COEFFS = (MAX_PAYLOAD - HEADER.size - 2) // 4  # 56 float32 in one COEFFS
FLOAT32_MAX = 3.4028234663852886e38
# COEFFS16: Q3.12 fixed point. Coefficients are in SD; the dog's largest vertex moves 8.3 % of its
# height per SD, so 1/8192 SD is 1/50 px on a 2160-px-tall screen, and ±8 SD holds every pose
# the tracker (±4 SD) and the display (±3 SD for the dog) let through. Fixed point, not float16:
# the same step everywhere (float16 loses 8x that between 4 and 8 SD) and no half-float decoding
# on a microcontroller.
FIXED16_SCALE = 4096
FIXED16_MAX = 32767 / FIXED16_SCALE  # -32768 is never sent: the range stays symmetric


class EncodeError(LipcapError, ValueError):
    """A message that must not be sent (NaN/inf values, counts out of range)."""


@dataclass(frozen=True)
class Message:
    """One decoded or to-be-encoded message.

    ``character`` and ``lip`` are the coefficient vectors (COEFFS), ``status``
    the STATUS code, ``character_id``/``rate_hz``/``n_character``/``n_lip`` the
    HELLO fields. ``compact``: a pose that goes as COEFFS16 when its values fit (see
    :func:`payload`); a decoded COEFFS16 is a COEFFS message with ``compact`` set, so readers
    that check ``type == COEFFS`` take both, and it encodes back to the same bytes.
    """

    type: int
    seq: int
    timestamp_us: int
    flags: int = 0
    character: tuple[float, ...] = ()
    lip: tuple[float, ...] = ()
    status: int = STATUS_HEARTBEAT
    character_id: bytes = b""
    n_character: int = 0
    n_lip: int = 0
    rate_hz: float = 0.0
    compact: bool = False

    @property
    def wire_type(self) -> int:
        """The type byte this message goes as: COEFFS16 for a compact pose whose values fit."""
        if self.type == COEFFS and self.compact and _fixed16(self.character + self.lip) is not None:
            return COEFFS16
        return self.type

    @property
    def type_name(self) -> str:
        """``"HELLO"``, ``"COEFFS"`` (a pose, however it goes on the wire), ``"STATUS"``."""
        return TYPE_NAMES.get(self.type, f"type {self.type}")

    @property
    def wire_name(self) -> str:
        """The name of the type it goes as on the wire: ``"COEFFS16"`` for a compact pose that fits."""
        t = self.wire_type
        return TYPE_NAMES.get(t, f"type {t}")

    def to_json(self) -> dict:
        """A JSON-ready dict (what ``lipcap link decode`` writes), named as ``lipcap run --out``
        names the same things, so a capture renders (``lipcap render``) and re-encodes as it was:
        ``timestamp_us`` (µs, the wire's unit), ``found``, ``character`` (the vector the display
        draws) and ``coefficients`` (the lip coefficients, when sent). A pose that came as COEFFS16
        is ``"type": "COEFFS"`` too, with ``"wire": "COEFFS16"``."""
        d = {"type": self.type_name, "seq": self.seq, "timestamp_us": self.timestamp_us,
             "found": self.type == COEFFS and bool(self.flags & FLAG_FOUND),
             "flags": {"found": bool(self.flags & FLAG_FOUND), "held": bool(self.flags & FLAG_HELD),
                       "neutral": bool(self.flags & FLAG_NEUTRAL)}}
        if self.type == COEFFS:
            # COEFFS16 values (k/4096) are written exactly, float32 ones in the fewest digits that
            # give the same float32 back (a capture re-encodes to its own bytes)
            compact = self.wire_type == COEFFS16
            text = float if compact else _float32_text
            if compact:
                d["wire"] = "COEFFS16"
            d["character"] = [text(v) for v in self.character]
            if self.lip:
                d["coefficients"] = [text(v) for v in self.lip]
        elif self.type == STATUS:
            d["status"] = STATUS_NAMES.get(self.status, str(self.status))
        elif self.type == HELLO:
            d.update(character_id=self.character_id.hex(), n_character=self.n_character,
                     n_lip=self.n_lip, rate_hz=self.rate_hz)
        return d


def _float32_text(v: float) -> float:
    """The shortest decimal (6 to 9 significant digits) that is the same float32 as ``v``."""
    f32 = struct.Struct("<f")
    want = f32.pack(v)
    for digits in (6, 7, 8):
        t = float(f"{v:.{digits}g}")
        if f32.pack(t) == want:
            return t
    return float(f"{v:.9g}")  # 9 digits always suffice for a float32


def coeffs(seq: int, timestamp_us: int, character, lip=(), flags: int = FLAG_FOUND,
           compact: bool = False) -> Message:
    """A pose. ``compact``: send it as COEFFS16 (2 bytes a value, within 1/8192 SD) when every
    value rounds into ±:data:`FIXED16_MAX`, else as COEFFS (float32); never clipped."""
    return Message(COEFFS, seq, timestamp_us, flags, tuple(float(v) for v in character),
                   tuple(float(v) for v in lip), compact=compact)


def status(seq: int, timestamp_us: int, code: int, flags: int = 0) -> Message:
    return Message(STATUS, seq, timestamp_us, flags, status=code)


def hello(seq: int, timestamp_us: int, character_id: bytes, n_character: int, n_lip: int,
          rate_hz: float) -> Message:
    return Message(HELLO, seq, timestamp_us, 0, character_id=character_id, n_character=n_character,
                   n_lip=n_lip, rate_hz=rate_hz)


def _finite(values, what: str) -> None:
    for v in values:
        if not math.isfinite(v):
            raise EncodeError(f"{what} contains {v}: NaN and infinity are never sent")
        if abs(v) > FLOAT32_MAX:
            raise EncodeError(f"{what} value {v} does not fit a float32")


def _fixed16(values) -> list[int] | None:
    """The COEFFS16 integers of ``values`` (round half to even of value × 4096), or None when
    one does not fit (or is not finite: the float32 path refuses it with its reason)."""
    out = []
    for v in values:
        if not abs(v) < 8.0:  # also False for NaN
            return None
        k = round(v * FIXED16_SCALE)  # exact product (a power of 2), rounded half to even
        if abs(k) > 32767:
            return None
        out.append(k)
    return out


def payload(msg: Message) -> bytes:
    """The payload of a message (before CRC and COBS).

    Raises
    ------
    EncodeError
        On NaN/inf, counts out of range, an unknown type or fields out of range.
    """
    if not 0 <= msg.seq <= 0xFFFF:
        raise EncodeError(f"sequence number {msg.seq} is not a u16")
    if not 0 <= msg.timestamp_us < 1 << 64:
        raise EncodeError(f"timestamp {msg.timestamp_us} is not a u64 of microseconds")
    if not 0 <= msg.flags <= 0xFF:
        raise EncodeError(f"flags {msg.flags} do not fit a byte")
    if msg.type == COEFFS:
        nc, nl = len(msg.character), len(msg.lip)
        if nc + nl > MAX_COEFFS or nc < 1:
            raise EncodeError(f"COEFFS carries 1 … {MAX_COEFFS} numbers in all, got {nc} + {nl}")
        _finite(msg.character, "character coefficients")
        _finite(msg.lip, "lip coefficients")
        fixed = _fixed16(msg.character + msg.lip) if msg.compact else None
        if fixed is not None:
            head = HEADER.pack(PROTOCOL_VERSION, COEFFS16, msg.seq, msg.timestamp_us, msg.flags)
            return head + struct.pack(f"<BB{nc + nl}h", nc, nl, *fixed)
        body = struct.pack(f"<BB{nc + nl}f", nc, nl, *msg.character, *msg.lip)
    elif msg.type == STATUS:
        if msg.status not in STATUS_NAMES:
            raise EncodeError(f"unknown STATUS code {msg.status}")
        body = struct.pack("<B", msg.status)
    elif msg.type == HELLO:
        if len(msg.character_id) != 8:
            raise EncodeError("HELLO character id must be 8 bytes")
        if not (0 <= msg.n_character <= MAX_COEFFS and 0 <= msg.n_lip <= MAX_COEFFS):
            raise EncodeError("HELLO coefficient counts out of range")
        if not (math.isfinite(msg.rate_hz) and 0 <= msg.rate_hz <= 655.35):
            raise EncodeError(f"HELLO rate {msg.rate_hz} Hz is out of range (0 … 655.35)")
        body = msg.character_id + struct.pack("<BBH", msg.n_character, msg.n_lip,
                                              int(round(msg.rate_hz * 100)))
    else:
        raise EncodeError(f"unknown message type {msg.type}")
    return HEADER.pack(PROTOCOL_VERSION, msg.type, msg.seq, msg.timestamp_us, msg.flags) + body


def _crc(data: bytes) -> int:
    """CRC-16/CCITT-FALSE of ``data``, as :func:`lipcap.link.crc.crc16` computes it, in C:
    binascii's CRC-CCITT started at 0xFFFF is that CRC (same polynomial, no reflection, no final
    XOR). The pure-Python loop cost ~9 µs a frame at each end of the link."""
    return binascii.crc_hqx(data, 0xFFFF)


def _cobs_encode(data: bytes) -> bytes:
    """:func:`lipcap.link.cobs.encode`, by splitting at the zeros when ``data`` is shorter than a
    254-byte group (every lipcap frame: payload ≤ 240 bytes + CRC), so no group is ever full."""
    if len(data) >= 254:
        return cobs.encode(data)
    return b"".join([bytes((len(s) + 1,)) + s for s in data.split(b"\0")])


def encode(msg: Message) -> bytes:
    """One frame ready for the wire: ``COBS(payload || CRC16) 0x00``."""
    p = payload(msg)
    return _cobs_encode(p + _CRC.pack(_crc(p))) + b"\x00"


def parse_payload(p: bytes) -> Message | str:
    """A message from a CRC-checked payload, or the name of what is wrong with it."""
    if len(p) < HEADER.size:
        return "bad_length"
    version, mtype, seq, ts, flags = HEADER.unpack_from(p)
    if version != PROTOCOL_VERSION:
        return "bad_version"
    body = p[HEADER.size :]
    if mtype in (COEFFS, COEFFS16):
        size, code = (4, "f") if mtype == COEFFS else (2, "h")
        if len(body) < 2:
            return "bad_length"
        nc, nl = body[0], body[1]
        if nc < 1 or len(body) != 2 + size * (nc + nl):
            return "bad_length"
        raw = struct.unpack_from(f"<{nc + nl}{code}", body, 2)
        if mtype == COEFFS:
            # float32s summed as doubles cannot overflow: the sum is finite unless a value is not
            if not math.isfinite(sum(raw)):
                return "non_finite"
            return Message(COEFFS, seq, ts, flags, raw[:nc], raw[nc:])
        if -32768 in raw:  # never sent (the range is symmetric): a damaged or foreign frame
            return "out_of_range"
        values = tuple(k / FIXED16_SCALE for k in raw)
        return Message(COEFFS, seq, ts, flags, values[:nc], values[nc:], compact=True)
    if mtype == STATUS:
        if len(body) != 1:
            return "bad_length"
        return Message(STATUS, seq, ts, flags, status=body[0])
    if mtype == HELLO:
        if len(body) != 12:
            return "bad_length"
        nc, nl, rate = struct.unpack_from("<BBH", body, 8)
        return Message(HELLO, seq, ts, flags, character_id=bytes(body[:8]), n_character=nc,
                       n_lip=nl, rate_hz=rate / 100.0)
    return "unknown_type"


@dataclass
class DecoderStats:
    """What a :class:`Decoder` delivered and dropped."""

    frames: int = 0
    crc_errors: int = 0
    cobs_errors: int = 0
    bad_length: int = 0
    bad_version: int = 0
    unknown_type: int = 0
    non_finite: int = 0
    out_of_range: int = 0  # a COEFFS16 value of -32768, which no sender sends
    oversize: int = 0
    seq_gaps: int = 0  # messages missing between consecutive sequence numbers
    bytes_in: int = 0
    by_type: dict = field(default_factory=dict)

    @property
    def dropped(self) -> int:
        return (self.crc_errors + self.cobs_errors + self.bad_length + self.bad_version
                + self.unknown_type + self.non_finite + self.out_of_range + self.oversize)

    def summary(self) -> str:
        return (f"{self.frames} messages, {self.bytes_in} bytes; dropped: {self.crc_errors} CRC, "
                f"{self.cobs_errors} COBS, {self.bad_length} length, {self.bad_version} version, "
                f"{self.unknown_type} type, {self.non_finite} non-finite, {self.out_of_range} out of range, "
                f"{self.oversize} oversize; "
                f"{self.seq_gaps} lost by sequence number")


class Decoder:
    """Incremental decoder: ``feed(chunk)`` yields every complete valid message."""

    def __init__(self) -> None:
        self.stats = DecoderStats()
        self._buf = bytearray()
        self._skipping = False  # inside an oversize frame: drop until the next delimiter
        self._last_seq: int | None = None

    def reset_sequence(self) -> None:
        """Forget the last sequence number (after a reconnect the sender may restart)."""
        self._last_seq = None

    @property
    def pending_bytes(self) -> int:
        """Bytes of a frame begun but not ended (no 0x00 yet): a capture cut mid-frame."""
        return len(self._buf)

    def feed(self, chunk: bytes) -> Iterator[Message]:
        """Decode a chunk of any size; never raises on bad bytes."""
        self.stats.bytes_in += len(chunk)
        start = 0
        while True:
            end = chunk.find(b"\x00", start)
            if end < 0:
                if not self._skipping:
                    self._buf += chunk[start:]
                    if len(self._buf) > MAX_FRAME:
                        self.stats.oversize += 1
                        self._buf.clear()
                        self._skipping = True
                return
            if self._skipping:
                self._skipping = False
                self._buf.clear()
            else:
                self._buf += chunk[start:end]
                block = bytes(self._buf)
                self._buf.clear()
                if block:
                    msg = self._frame(block)
                    if msg is not None:
                        yield msg
            start = end + 1

    def _frame(self, block: bytes) -> Message | None:
        if len(block) > MAX_FRAME - 1:
            self.stats.oversize += 1
            return None
        try:
            raw = cobs.decode(block)
        except cobs.CobsError:
            self.stats.cobs_errors += 1
            return None
        if len(raw) < 3:
            self.stats.bad_length += 1
            return None
        p, (crc,) = raw[:-2], _CRC.unpack_from(raw, len(raw) - 2)
        if _crc(p) != crc:
            self.stats.crc_errors += 1
            return None
        msg = parse_payload(p)
        if isinstance(msg, str):
            setattr(self.stats, msg, getattr(self.stats, msg) + 1)
            return None
        if msg.type == HELLO:  # HELLO is numbered apart: it does not take part in loss detection
            pass
        elif self._last_seq is not None:
            gap = (msg.seq - self._last_seq - 1) % 0x10000
            if gap < 0x8000:  # a larger jump is a duplicate or a restarted sender, not a loss
                self.stats.seq_gaps += gap
        if msg.type != HELLO:
            self._last_seq = msg.seq
        self.stats.frames += 1
        self.stats.by_type[msg.wire_name] = self.stats.by_type.get(msg.wire_name, 0) + 1
        return msg
