"""``lipcap link``: selftest over a virtual serial pair, and encode/decode of captures."""
from __future__ import annotations

import argparse
import json
import queue
import sys
import threading
import time
from pathlib import Path

import numpy as np

from lipcap.errors import ConfigError, FileFormatError
from lipcap.jsonlines import read_pose_lines
from lipcap.versioned_json import atomic_write

from .codec import FLAG_FOUND, STATUS_NO_LIPS, Decoder, coeffs, encode, status
from .transport import Receiver, Sender
from .virtual_pair import VirtualSerialPair


def now_us() -> int:
    return time.monotonic_ns() // 1000


def main_selftest(args: argparse.Namespace) -> int:
    received: queue.Queue = queue.Queue()
    n = int(round(args.rate * args.seconds))
    with VirtualSerialPair(args.baud) as pair:
        rx = Receiver(pair.b_path, lambda m, t: received.put((m, t)), baudrate=args.baud).start()
        tx = Sender(pair.a_path, baudrate=args.baud).start()
        if not (tx.connected.wait(5) and rx.connected.wait(5)):
            raise ConfigError("could not open the virtual serial pair")
        rng = np.random.default_rng(0)
        period = 1.0 / args.rate
        start = time.monotonic()
        tick = threading.Event()
        for i in range(n):
            # Paced like a camera: wait for the next frame time (this is the workload, not sync).
            delay = start + i * period - time.monotonic()
            if delay > 0:
                tick.wait(delay)
            lip = rng.normal(size=3) if args.lip else ()
            tx.send(coeffs(i % 0x10000, now_us(), rng.normal(size=2), lip, compact=not args.float32))
        tx.flush(5)
        got = []
        deadline = time.monotonic() + 2.0 + 10 * 40 * 10 / args.baud
        while len(got) < n - tx.replaced and time.monotonic() < deadline:
            try:
                got.append(received.get(timeout=0.2))
            except queue.Empty:
                pass
        tx.stop()
        rx.stop()
    stats = rx.decoder.stats
    lat = np.array([(t / 1000 - m.timestamp_us) / 1000 for m, t in got]) if got else np.zeros(1)
    per_frame = tx.bytes_sent / max(tx.sent, 1)
    kind = "COEFFS (float32)" if args.float32 else "COEFFS16"
    print(f"lipcap link selftest — pty pair at {args.baud} baud, {kind} with 2 character "
          f"{'+ 3 lip ' if args.lip else ''}coefficients at {args.rate:g} Hz for {args.seconds:g} s")
    # "lost": written to the cable and never decoded. A pose replaced before writing (the sending
    # thread was late, the newer pose wins) is counted apart: that is scheduling, not the link.
    print(f"  sent {n}, written {tx.sent}, replaced before writing {tx.replaced}, received {len(got)}, "
          f"lost {tx.sent - len(got)}")
    print(f"  CRC errors {stats.crc_errors}, other drops {stats.dropped - stats.crc_errors}, "
          f"sequence gaps {stats.seq_gaps}")
    print(f"  one-way latency p50 {np.percentile(lat, 50):.2f} ms, p99 {np.percentile(lat, 99):.2f} ms; "
          f"{per_frame:.0f} bytes on the wire per frame "
          f"({100 * per_frame * 10 * args.rate / args.baud:.1f} % of the line)")
    return 0 if len(got) == tx.sent else 1


def _vector(line: dict) -> list[float] | None:
    v = line.get("character", line.get("coefficients"))
    return None if v is None else [float(x) for x in v]


def main_encode(args: argparse.Namespace) -> int:
    src = Path(args.input)
    out = bytearray()
    n = 0
    for k, line in read_pose_lines(src, "to encode"):
        # µs on the wire: "timestamp_us", else "timestamp" (seconds, as lipcap run writes), else the frame.
        if "timestamp_us" in line:
            ts = int(line["timestamp_us"])
        elif "timestamp" in line:
            ts = int(round(line["timestamp"] * 1e6))
        else:
            ts = int(line.get("frame", n))
        if not 0 <= ts < 2**63:
            raise FileFormatError(f"{src}:{k}: timestamp {ts} µs is out of range (0 … 2^63)")
        if not line.get("found", True):
            out += encode(status(n % 0x10000, ts, STATUS_NO_LIPS))
        else:
            vec = _vector(line)
            if vec is None:
                raise FileFormatError(f"{src}:{k}: a found frame without \"character\" or \"coefficients\" "
                                      "(run lipcap extract with --model)")
            lip = [float(x) for x in line["coefficients"]] if "character" in line and "coefficients" in line else []
            # A decoded capture says how each pose went ("type"); other lines go as lipcap run
            # sends them: COEFFS16 where the values fit, unless --float32.
            compact = line.get("wire") == "COEFFS16" if line.get("type") == "COEFFS" else not args.float32
            out += encode(coeffs(n % 0x10000, ts, vec, lip, FLAG_FOUND, compact=compact))
        n += 1
    atomic_write(args.out, bytes(out))
    print(f"encoded {n} messages, {len(out)} bytes → {args.out}", file=sys.stderr)
    return 0


def main_decode(args: argparse.Namespace) -> int:
    data = Path(args.input).read_bytes()
    dec = Decoder()
    messages = list(dec.feed(data))
    if not messages:  # an empty file of lines would look like a capture of silence
        raise FileFormatError(f"{args.input}: no lipcap frame in its {len(data)} bytes ({dec.stats.summary()}); "
                              f"is it a capture of the link (docs/protocol.md)?")
    atomic_write(args.out, "".join(json.dumps(msg.to_json()) + "\n" for msg in messages))
    tail = (f"; the last {dec.pending_bytes} bytes are an unfinished frame (the capture ends mid-frame)"
            if dec.pending_bytes else "")
    print(f"decoded: {dec.stats.summary()}{tail}", file=sys.stderr)
    return 0
