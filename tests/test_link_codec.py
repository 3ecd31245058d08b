"""Wire format: test vectors, round trips (hypothesis) and fuzzing with damaged streams."""
import math
import random
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lipcap.link import cobs
from lipcap.link.codec import (COEFFS, COEFFS16, FIXED16_MAX, FLAG_FOUND, MAX_COEFFS, MAX_FRAME,
                               STATUS_NO_LIPS, Decoder, EncodeError, coeffs, encode, hello, payload,
                               status)
from lipcap.link.crc import crc16


def test_crc_check_value():
    assert crc16(b"123456789") == 0x29B1  # CRC-16/CCITT-FALSE


@pytest.mark.parametrize("raw,enc", [
    ("", "01"), ("00", "0101"), ("0000", "010101"), ("11220033", "0311220233"),
    ("11223344", "0511223344"), ("11000000", "0211010101"),
])
def test_cobs_vectors(raw, enc):
    assert cobs.encode(bytes.fromhex(raw)).hex() == enc
    assert cobs.decode(bytes.fromhex(enc)).hex() == raw


def test_cobs_long_runs():
    run = bytes(range(1, 255))  # 254 non-zero bytes: one full group, no trailing empty group
    assert cobs.encode(run) == b"\xff" + run
    assert cobs.encode(bytes(range(1, 256))) == b"\xff" + run + b"\x02\xff"
    with pytest.raises(cobs.CobsError):
        cobs.decode(b"\x05\x11\x22")


def test_documented_frame_vectors():
    # These bytes appear in docs/protocol.md; a change here is a protocol change.
    assert encode(coeffs(1, 1000, [0.5, -1.25], [], FLAG_FOUND)).hex() == \
        "0401020103e8030101010101030102010101023f0105a0bfce2a00"
    assert encode(status(2, 2000, STATUS_NO_LIPS)).hex() == "0401030203d007010101010101040176b800"


def _doc_vectors():
    import re
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "protocol.md").read_text()
    return re.findall(r"^\| (.+?) \| `([0-9a-f]+)` \| `([0-9a-f]+)` \|$", doc, re.M)


def test_every_vector_in_the_protocol_document_decodes_and_encodes_back():
    """Each row of docs/protocol.md's table: the frame decodes to one message whose payload is
    the row's payload, and that message encodes to the row's frame, byte for byte."""
    from lipcap.link.codec import MAX_FRAME, payload

    rows = _doc_vectors()
    described = " ".join(r[0] for r in rows)
    for needed in ("held", "neutral", "heartbeat", "camera device lost", "shutting down", "no lips",
                   "HELLO", "CRC", "largest"):
        assert needed in described, needed
    for desc, pay, frame in rows:
        dec = Decoder()
        msgs = list(dec.feed(bytes.fromhex(frame)))
        assert len(msgs) == 1 and dec.stats.dropped == 0, desc
        assert payload(msgs[0]).hex() == pay and encode(msgs[0]).hex() == frame, desc
    assert max(len(f) // 2 for _, _, f in rows) <= MAX_FRAME == 244


finite = st.floats(allow_nan=False, allow_infinity=False, width=32)


@settings(max_examples=300, deadline=None)
@given(seq=st.integers(0, 0xFFFF), ts=st.integers(0, 2**64 - 1), flags=st.integers(0, 7),
       char=st.lists(finite, min_size=1, max_size=8), lip=st.lists(finite, max_size=8),
       split=st.integers(1, 50))
def test_coeffs_round_trip_any_chunking(seq, ts, flags, char, lip, split):
    frame = encode(coeffs(seq, ts, char, lip, flags))
    assert frame.endswith(b"\x00") and b"\x00" not in frame[:-1] and len(frame) <= MAX_FRAME
    dec = Decoder()
    out = [m for i in range(0, len(frame), split) for m in dec.feed(frame[i : i + split])]
    assert len(out) == 1
    m = out[0]
    assert (m.type, m.seq, m.timestamp_us, m.flags) == (COEFFS, seq, ts, flags)
    assert list(m.character) == [struct.unpack("<f", struct.pack("<f", v))[0] for v in char]
    assert len(m.lip) == len(lip)


@given(code=st.sampled_from([0, 1, 2, 3]), seq=st.integers(0, 0xFFFF))
def test_status_and_hello_round_trip(code, seq):
    dec = Decoder()
    (m,) = dec.feed(encode(status(seq, 5, code)))
    assert m.status == code and m.seq == seq
    (h,) = dec.feed(encode(hello(seq, 6, b"12345678", 2, 3, 14.99)))
    assert h.character_id == b"12345678" and (h.n_character, h.n_lip) == (2, 3) and h.rate_hz == 14.99


@pytest.mark.parametrize("bad", [[math.nan], [1.0, math.inf], [-math.inf], [1e39]])
def test_encoder_refuses_non_finite(bad):
    with pytest.raises(EncodeError):
        encode(coeffs(0, 0, bad))


def test_encoder_refuses_out_of_range():
    with pytest.raises(EncodeError):
        encode(coeffs(0, 0, [0.0] * (MAX_COEFFS + 1)))
    with pytest.raises(EncodeError):
        encode(coeffs(0, 0, []))
    with pytest.raises(EncodeError):
        encode(coeffs(70000, 0, [1.0]))
    with pytest.raises(EncodeError):
        encode(status(0, 0, 9))


def _stream(n, rng):
    """Poses (float32 and COEFFS16 alike, some beyond COEFFS16's range) and STATUS messages."""
    msgs, frames = [], []
    for i in range(n):
        if rng.random() < 0.1:
            m = status(i, 1000 * i, rng.choice([0, 1, 2]))
        else:
            span = rng.choice([3.0, 12.0])
            m = coeffs(i, 1000 * i, [rng.uniform(-span, span) for _ in range(rng.randint(1, 4))],
                       [rng.uniform(-span, span) for _ in range(rng.randint(0, 3))],
                       compact=rng.random() < 0.6)
        msgs.append(m)
        frames.append(encode(m))
    return msgs, frames


def _f32(values):
    return tuple(struct.unpack("<f", struct.pack("<f", v))[0] for v in values)


def _wire(m, values):
    """The values as the wire holds them: k/4096 for COEFFS16, float32 otherwise."""
    return tuple(round(v * 4096) / 4096 for v in values) if m.wire_name == "COEFFS16" else _f32(values)


def _key(m):
    return (m.type, m.seq, m.timestamp_us, m.flags, _wire(m, m.character), _wire(m, m.lip), m.status)


@pytest.mark.parametrize("seed", range(12))
def test_fuzz_damage_never_delivers_corruption(seed):
    """Bit flips, inserted, deleted and replaced bytes, truncations: every delivered message
    is one that was sent, and every frame whose bytes (and delimiters) are intact arrives."""
    rng = random.Random(seed)
    msgs, frames = _stream(300, rng)
    damaged = set(rng.sample(range(1, 299), 40))
    pieces = []
    for i, f in enumerate(frames):
        if i in damaged:
            b = bytearray(f)
            kind = rng.choice(["flip", "insert", "delete", "replace", "truncate", "delimiter"])
            pos = rng.randrange(len(b) - 1)
            if kind == "flip":
                b[pos] ^= 1 << rng.randrange(8)
            elif kind == "insert":
                b[pos:pos] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 5)))
            elif kind == "delete":
                del b[pos : pos + rng.randint(1, 3)]
                b = b if b.endswith(b"\x00") else b + b"\x00"
            elif kind == "replace":
                b[pos] = (b[pos] + rng.randint(1, 255)) % 256
            elif kind == "truncate":
                b = b[: pos + 1] + b"\x00" if pos else b"\x00"
            else:  # the delimiter itself is lost: this frame merges with the next one
                b = b[:-1]
                damaged.add(i + 1)
            pieces.append(bytes(b))
        else:
            pieces.append(f)
    stream = b"".join(pieces)
    dec = Decoder()
    out = []
    pos = 0
    while pos < len(stream):
        step = rng.randint(1, 64)
        out += dec.feed(stream[pos : pos + step])
        pos += step
    sent = {_key(m) for m in msgs}
    assert all(_key(m) in sent for m in out)
    delivered = {m.seq for m in out}
    intact = [i for i in range(300) if i not in damaged]
    assert all(i in delivered for i in intact)
    assert dec.stats.dropped >= 1


def test_random_garbage_and_oversize():
    rng = random.Random(5)
    dec = Decoder()
    junk = bytes(rng.randrange(256) for _ in range(200_000))
    assert list(dec.feed(junk)) == []
    assert dec.stats.dropped > 0
    # A run with no delimiter longer than a frame is dropped, and the decoder recovers.
    dec = Decoder()
    assert list(dec.feed(b"\x01" * (3 * MAX_FRAME))) == []
    good = encode(coeffs(7, 7, [1.0]))
    (m,) = dec.feed(b"\x00" + good)
    assert m.seq == 7 and dec.stats.oversize == 1


def test_sequence_gaps_are_counted():
    dec = Decoder()
    for seq in (65533, 65534, 1, 2, 5, 6, 0, 1):
        list(dec.feed(encode(coeffs(seq, 0, [1.0]))))
    # 65535 and 0 missing across the wrap, 3 and 4 missing; 6 → 0 is a restarted sender, not a loss.
    assert dec.stats.seq_gaps == 4
    # HELLO is numbered apart and does not break the sequence.
    list(dec.feed(encode(hello(0, 0, b"12345678", 2, 3, 15.0))))
    list(dec.feed(encode(coeffs(2, 0, [1.0]))))
    assert dec.stats.seq_gaps == 4


def test_fast_crc_and_cobs_equal_the_reference_ones():
    """The codec's CRC (binascii) and COBS (split at zeros, frames under 254 bytes) are the
    reference modules' on every length a frame can have and beyond, zero-heavy or not."""
    from lipcap.link.codec import _cobs_encode, _crc

    rng = random.Random(5)
    for n in range(0, 300):
        for alphabet in (b"\x00", b"\x00\x01\xff", bytes(range(256))):
            data = bytes(rng.choice(alphabet) for _ in range(n))
            assert _crc(data) == crc16(data)
            assert _cobs_encode(data) == cobs.encode(data)
            assert cobs.decode(_cobs_encode(data)) == data


@pytest.mark.parametrize("values", [[math.nan], [math.inf], [1.0, -math.inf], [math.inf, -math.inf]])
def test_decoder_drops_non_finite_values_even_when_they_would_cancel(values):
    """A sender that does not check (not lipcap's): its NaN/inf never reach the puppet."""
    body = struct.pack(f"<BB{len(values)}f", len(values), 0, *values)
    p = struct.pack("<BBHQB", 1, COEFFS, 7, 123, FLAG_FOUND) + body
    frame = cobs.encode(p + struct.pack("<H", crc16(p))) + b"\x00"
    d = Decoder()
    assert list(d.feed(frame)) == [] and d.stats.non_finite == 1
    good = encode(coeffs(8, 124, [1.0, -2.5]))
    assert [m.character for m in d.feed(good)] == [(1.0, -2.5)]


# --- COEFFS16: the compact pose ------------------------------------------------------------------

in_range = st.floats(-FIXED16_MAX, FIXED16_MAX, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(seq=st.integers(0, 0xFFFF), ts=st.integers(0, 2**64 - 1), flags=st.integers(0, 7),
       char=st.lists(in_range, min_size=1, max_size=8), lip=st.lists(in_range, max_size=8),
       split=st.integers(1, 40))
def test_coeffs16_round_trip_within_its_precision(seq, ts, flags, char, lip, split):
    """A compact pose whose values fit goes as COEFFS16, 2 bytes a value, and arrives as a COEFFS
    message within 1/8192 SD of every value sent; decoded, it encodes back to the same bytes."""
    m0 = coeffs(seq, ts, char, lip, flags, compact=True)
    frame = encode(m0)
    assert payload(m0)[1] == COEFFS16 and (m0.type_name, m0.wire_name) == ("COEFFS", "COEFFS16")
    assert len(payload(m0)) == 13 + 2 + 2 * (len(char) + len(lip))
    dec = Decoder()
    (m,) = [m for i in range(0, len(frame), split) for m in dec.feed(frame[i : i + split])]
    assert (m.type, m.seq, m.timestamp_us, m.flags, m.compact) == (COEFFS, seq, ts, flags, True)
    assert len(m.character) == len(char) and len(m.lip) == len(lip)
    for got, sent in zip(m.character + m.lip, char + lip):
        assert abs(got - sent) <= 1 / 8192
    assert encode(m) == frame
    assert dec.stats.by_type == {"COEFFS16": 1} and dec.stats.dropped == 0


def test_coeffs16_precision_bound_over_the_whole_range():
    """Every value in ±FIXED16_MAX, on a fine grid and at random, arrives within 1/8192 SD; grid
    points of 1/4096 arrive exactly; the worst case is half a step."""
    rng = random.Random(3)
    values = [i / 1000 for i in range(-7999, 8000)] + [rng.uniform(-FIXED16_MAX, FIXED16_MAX) for _ in range(5000)]
    values += [FIXED16_MAX, -FIXED16_MAX, 0.0, -0.0, 1 / 8192, -1 / 8192, 3 / 8192]
    dec, worst = Decoder(), 0.0
    for k in range(0, len(values), 50):
        chunk = values[k : k + 50]
        (m,) = dec.feed(encode(coeffs(k % 65536, 0, chunk, compact=True)))
        assert m.compact
        worst = max(worst, max(abs(a - b) for a, b in zip(m.character, chunk)))
    assert 0.9 / 8192 < worst <= 1 / 8192
    exact = [k / 4096 for k in range(-32767, 32768, 97)]
    (m,) = Decoder().feed(encode(coeffs(0, 0, exact[:50], compact=True)))
    assert list(m.character) == exact[:50]


@pytest.mark.parametrize("values", [[8.0], [0.5, -8.0], [FIXED16_MAX + 1 / 8192 + 1e-9], [1e6, 0.0], [1e-3, 40.0]])
def test_a_value_beyond_coeffs16_sends_the_whole_pose_as_float32(values):
    """Never clipped: one value out of range and the pose goes as a float32 COEFFS, exact to
    float32."""
    m0 = coeffs(3, 9, values, [0.25], compact=True)
    assert payload(m0)[1] == COEFFS and m0.wire_name == "COEFFS"
    (m,) = Decoder().feed(encode(m0))
    assert m.type == COEFFS and not m.compact
    assert m.character == _f32(values) and m.lip == (0.25,)


def test_rounding_at_the_top_of_the_range_never_wraps():
    """A value that rounds to 32767 goes compact; one that would round to 32768 goes float32."""
    just_in = 32767.49 / 4096
    (m,) = Decoder().feed(encode(coeffs(0, 0, [just_in, -just_in], compact=True)))
    assert m.compact and m.character == (FIXED16_MAX, -FIXED16_MAX)
    just_out = 32767.5 / 4096
    assert payload(coeffs(0, 0, [just_out], compact=True))[1] == COEFFS


@pytest.mark.parametrize("bad", [[math.nan], [1.0, math.inf], [-math.inf], [1e39]])
def test_compact_encoder_refuses_non_finite_too(bad):
    with pytest.raises(EncodeError):
        encode(coeffs(0, 0, bad, compact=True))


def test_float32_unless_compact_is_asked_for():
    """Messages built as before (coeffs without compact, Message(...) by hand, a decoded float32
    COEFFS) go as float32: old captures re-encode byte for byte."""
    m = coeffs(1, 1000, [0.5, -1.25], [])
    assert payload(m)[1] == COEFFS
    assert encode(m).hex() == "0401020103e8030101010101030102010101023f0105a0bfce2a00"
    (d,) = Decoder().feed(encode(m))
    assert not d.compact and encode(d) == encode(m)


def _frame(p: bytes) -> bytes:
    return cobs.encode(p + struct.pack("<H", crc16(p))) + b"\x00"


def test_corrupted_coeffs16_frames_are_dropped_and_counted():
    """Wrong body lengths for the counts, counts of 0 character values, CRC damage: each dropped and
    counted by kind; the good frame after them arrives."""
    head = struct.pack("<BBHQB", 1, COEFFS16, 4, 77, FLAG_FOUND)
    cases = [head + bytes([2, 0]) + struct.pack("<h", 100),           # 2 counted, 1 present
             head + bytes([1, 0]) + struct.pack("<hh", 100, 5),       # 1 counted, 2 present
             head + bytes([0, 1]) + struct.pack("<h", 100),           # no character value
             head + bytes([1]),                                       # no n_lip byte
             head]                                                    # no body
    d = Decoder()
    assert [m for p in cases for m in d.feed(_frame(p))] == []
    assert d.stats.bad_length == len(cases)
    good = encode(coeffs(5, 78, [1.5, -0.25], compact=True))
    flipped = bytearray(good)
    flipped[10] ^= 0x04
    assert list(d.feed(bytes(flipped))) == [] and d.stats.crc_errors == 1
    assert [m.character for m in d.feed(good)] == [(1.5, -0.25)]
    # -32768 is never sent (the range is symmetric, so every decoded pose re-encodes to its own
    # bytes): a frame holding it is dropped and counted
    assert list(d.feed(_frame(head + bytes([1, 1]) + struct.pack("<hh", 7, -32768)))) == []
    assert d.stats.out_of_range == 1 and d.stats.dropped == len(cases) + 2


def test_an_unknown_type_is_still_counted():
    d = Decoder()
    for t in (0, 5, 17, 255):
        assert list(d.feed(_frame(struct.pack("<BBHQB", 1, t, 1, 0, 0) + bytes([1, 0, 0, 0])))) == []
    assert d.stats.unknown_type == 4 and d.stats.dropped == 4


def test_a_capture_from_before_coeffs16_decodes_beside_new_frames():
    """A stream of float32 COEFFS (the 39-byte frames lipcap run sent before), then COEFFS16, on
    one decoder: every pose arrives with its values, sequence numbers run on across the change."""
    old = b"".join(encode(coeffs(i, 1000 * i, [0.1 * i, -1.0], [0.5, 1.5, -2.0])) for i in range(5))
    assert len(old) == 5 * 39
    new = b"".join(encode(coeffs(i, 1000 * i, [0.1 * i, -1.0], compact=True)) for i in range(5, 10))
    assert len(new) == 5 * 23
    d = Decoder()
    got = list(d.feed(old + new))
    assert [m.seq for m in got] == list(range(10)) and d.stats.dropped == 0 and d.stats.seq_gaps == 0
    assert all(m.type == COEFFS for m in got)
    assert [m.lip for m in got[:5]] == [(0.5, 1.5, -2.0)] * 5 and all(m.lip == () for m in got[5:])
    for m in got:
        assert m.character[0] == pytest.approx(0.1 * m.seq, abs=1 / 8192) and m.character[1] == -1.0
    assert d.stats.by_type == {"COEFFS": 5, "COEFFS16": 5}


def test_link_decode_then_encode_gives_the_capture_back(tmp_path):
    """lipcap link decode → JSON lines → lipcap link encode: the same bytes, for a capture of
    float32 COEFFS (made before COEFFS16) and for one of COEFFS16 with lip coefficients."""
    from lipcap.cli import main

    for i, compact in enumerate((False, True)):
        cap = b"".join(encode(coeffs(k, 1000 * k + 5, [k / 7, -0.5], [1 / 3, 2.0, -0.125], compact=compact))
                       for k in range(20))
        src, lines, back = tmp_path / f"cap{i}.bin", tmp_path / f"cap{i}.jsonl", tmp_path / f"back{i}.bin"
        src.write_bytes(cap)
        assert main(["link", "decode", str(src), "--out", str(lines)]) == 0
        assert main(["link", "encode", str(lines), "--out", str(back)]) == 0
        assert back.read_bytes() == cap
