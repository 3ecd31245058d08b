"""``lipcap bench e2e``: the whole chain at camera rate — latency from capture to pixels, CPU per
frame, and memory over a soak.

The simulated device plays the bundled recording in a loop at ``--rate`` (60 Hz by default)
through its DepthAI graph into ``lipcap run``; the coefficients cross a pty serial link at
``--baud`` to ``lipcap display``, which draws headless the moment each pose arrives and logs,
per new pose, the time from the frame's capture timestamp to the frame's pixels being read
back (one steady clock for all processes). CPU time and resident memory of both processes are
read from ``/proc`` once a second; the first ``--warmup`` seconds are left out.

Targets: issue #16 — at 120 Hz and 921600 baud no frame dropped, capture→pixels p99 ≤ 10 ms and
CPU per camera frame (run + display) ≤ 4 ms; at 60 Hz and 115200 baud p99 ≤ 8 ms. Issue #7 — p99
≤ 20 ms at 115200 baud; RSS growth ≤ 5 MB over a 10-minute soak (``--seconds 600``). The machine's
load average at the start and end is recorded with the figures: on a shared machine the other
work's share is in every number.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lipcap.errors import ConfigError
from lipcap.hil_sim.recording import bundled_recording, open_recording
from lipcap.live import CALIB, LIP_MODEL, MAPPING, run_chain
from lipcap.versioned_json import atomic_write

TARGET_P99_MS = 20.0
TARGET_RSS_GROWTH_MB = 5.0
# (rate Hz, baud) → issue #16's targets: p99 capture→pixels ms, CPU ms per camera frame (run +
# display, None: none set), frames dropped
HEADROOM_TARGETS = {(120.0, 921600): (10.0, 4.0, 0), (60.0, 115200): (8.0, None, None)}


def load_average() -> float | None:
    """The 1-minute load average (None where the OS does not say)."""
    try:
        return round(os.getloadavg()[0], 2)
    except (AttributeError, OSError):
        return None


def _window(samples, t0: float):
    """First sample at or after ``t0`` and the last sample."""
    after = [s for s in samples if s.t >= t0]
    return (after[0], after[-1]) if len(after) >= 2 else (None, None)


def _quantiles(values) -> dict:
    v = np.asarray(values, float)
    return {q: round(float(np.percentile(v, p)), 3) for q, p in (("p50", 50), ("p99", 99), ("max", 100))}


# Where a pose's capture→pixels goes, from the display's log and the cable's trace (all on one
# steady clock): name, (from, to) of the per-pose times below.
PARTS = (("run: capture → on the cable", "capture", "cable_read"),
         ("cable (paced) + display's reader", "cable_read", "received"),
         ("display: decoded → drawing", "received", "woke"),
         ("display: draw → pixels", "woke", "drawn"))


def breakdown(out, t0_us: float) -> dict | None:
    """Per-pose parts of capture→pixels (:data:`PARTS`), p50/p99/max in ms, the mean of each over
    the slowest 1 % of poses, and the wire time the cable's pacing sets (bytes × 10 / baud). None
    without a cable trace or the display's timings."""
    if not out.link_trace:
        return None
    from lipcap.link.codec import COEFFS, Decoder

    dec, read_us, sizes, stream = Decoder(), {}, [], b""
    for from_run, read_ns, _, data in out.link_trace:
        if not from_run:
            continue
        stream += data
        for m in dec.feed(data):  # the chunk that ends a frame puts it on the cable
            if m.type == COEFFS:
                read_us[m.timestamp_us] = read_ns / 1000
        *frames, stream = stream.split(b"\x00")
        sizes += [len(f) + 1 for f in frames if f]
    rows = [(e["capture_us"], read_us[e["capture_us"]], e["received_us"], e["woke_us"], e["drawn_us"])
            for e in out.display_log
            if "capture_us" in e and e["drawn_us"] >= t0_us and e["capture_us"] in read_us]
    if not rows:
        return None
    a = np.array(rows, float)
    col = {"capture": 0, "cable_read": 1, "received": 2, "woke": 3, "drawn": 4}
    parts = {name: (a[:, col[b]] - a[:, col[f]]) / 1e3 for name, f, b in PARTS}
    total = (a[:, 4] - a[:, 0]) / 1e3
    slow = total >= np.percentile(total, 99)
    return {"poses": len(rows),
            "parts_ms": {name: {**_quantiles(v), "slowest_1pct_mean": round(float(v[slow].mean()), 3)}
                         for name, v in parts.items()},
            "bytes_per_frame": round(float(np.median(sizes)), 1) if sizes else None}


def measure(out, warmup_s: float) -> dict:
    """Figures from a finished chain (see the module docstring)."""
    run_lines = out.run_lines
    t_start = run_lines[0]["timestamp"] if run_lines else 0.0
    # From the later start: a display that came up late (a loaded machine) first reads poses the
    # cable held for it, seconds old, which say nothing about the chain.
    drawn = [e["drawn_us"] / 1e6 for e in out.display_log if "latency_ms" in e]
    t0 = max(t_start, drawn[0] if drawn else t_start) + warmup_s
    lat = np.array([e["latency_ms"] for e in out.display_log
                    if "latency_ms" in e and e["drawn_us"] / 1e6 >= t0])
    fig = {"poses_measured": int(lat.size)}
    if lat.size:
        fig["capture_to_pixels_ms"] = _quantiles(lat)
    parts = breakdown(out, t0 * 1e6)
    if parts is not None:
        fig["breakdown"] = parts
    stats = out.run_stats or {}
    fig["run"] = {k: stats.get(k) for k in ("frames", "lips_found", "dropped", "processed_fps",
                                            "capture_to_sent_ms", "stage_ms")}
    for name in ("run", "display"):
        a, b = _window(out.samples.get(name, []), t0)
        if a is None:
            continue
        frames = sum(1 for ln in run_lines if a.t <= ln["timestamp"] < b.t)
        after = [x for x in out.samples[name] if x.t >= t0]
        # RSS once a minute: a leak climbs steadily, warm-up growth flattens.
        trace = [round(x.rss_kib / 1024, 2) for x in after[::60]] + [round(b.rss_kib / 1024, 2)]
        fig[name + "_process"] = {
            "seconds": round(b.t - a.t, 1),
            "camera_frames": frames,
            "cpu_ms_per_frame": round(1e3 * (b.cpu_s - a.cpu_s) / max(frames, 1), 3),
            "cpu_percent_of_a_core": round(100 * (b.cpu_s - a.cpu_s) / max(b.t - a.t, 1e-9), 1),
            "rss_mb_start": round(a.rss_kib / 1024, 2),
            "rss_mb_end": round(b.rss_kib / 1024, 2),
            "rss_mb_growth": round((b.rss_kib - a.rss_kib) / 1024, 2),
            "rss_mb_each_minute": trace,
        }
    return fig


# What ``--compare`` runs beside today's chain: the link and display as they were before COEFFS16
# (float32 COEFFS carrying the 3 lip coefficients too, 39 bytes at 2 + 3; llvmpipe's raster
# threads, one per CPU, its default; a reader thread handing each pose to the render loop, which
# also redraws the same pose at --fps between poses).
BEFORE_RUN_ARGS = ("--link-float32", "--link-lip")
BEFORE = "float32 COEFFS with lip coefficients, llvmpipe threaded, reader thread, redraws at --fps"


def _before_display_env() -> dict:
    return {"LP_NUM_THREADS": str(min(os.cpu_count() or 1, 16)), "LIPCAP_DISPLAY_LOOP": "before"}


def _one_chain(rec, models: Path, workdir: Path, args, before: bool, tick) -> dict:
    load_start = load_average()
    out = run_chain(models, workdir, rec.path,
                    run_args=["--sim-fps", f"{args.rate:g}", "--loop", "--seconds", f"{args.seconds:g}",
                              "--report-every", "30", *(BEFORE_RUN_ARGS if before else ())],
                    display_args=["--pace", "message", "--fps", f"{args.rate:g}", "--size", args.size],
                    baud=args.baud, sample_every_s=1.0, on_sample=tick, timeout_s=args.seconds + 300,
                    trace_link=True, display_env=_before_display_env() if before else None)
    fig = measure(out, args.warmup)
    fig.update({"rate_hz": args.rate, "seconds": args.seconds, "baud": args.baud, "display_size": args.size,
                "load_average": {"start": load_start, "end": load_average()}, "cpus": os.cpu_count(),
                "variant": "before" if before else "now"})
    return fig


def main_bench_e2e(args: argparse.Namespace) -> int:
    rec = open_recording(bundled_recording())
    rounds = args.rounds if args.compare else 1
    with tempfile.TemporaryDirectory(prefix="lipcap-e2e-") as tmp:
        tmp = Path(tmp)
        models = Path(args.models) if args.models else tmp / "models"
        if not args.models:
            from lipcap.demo import calibrate_from_recording

            models.mkdir()
            print("calibrating on the bundled recording …", file=sys.stderr)
            calibrate_from_recording(rec, models)
        for name in (CALIB, LIP_MODEL, MAPPING):
            if not (models / name).is_file():
                raise ConfigError(f"{models / name} is missing (lipcap demo writes all three)")
        print(f"lipcap bench e2e — {rec.path.name} looped at {args.rate:g} Hz for {args.seconds:g} s, "
              f"{args.baud} baud pty, display {args.size} headless drawing on arrival; "
              f"first {args.warmup:g} s left out"
              + (f"; {rounds} rounds of before/now alternating" if args.compare else ""), file=sys.stderr)
        runs = []
        with tqdm(total=int(args.seconds) * rounds * (2 if args.compare else 1), unit="s", file=sys.stderr,
                  desc="soak", disable=None) as bar:
            def tick():
                if bar.n < bar.total:
                    bar.update(1)

            for r in range(rounds):
                # alternate which goes first: a machine getting busier or quieter favours neither
                order = ([True, False] if r % 2 == 0 else [False, True]) if args.compare else [False]
                for before in order:
                    runs.append(_one_chain(rec, models, tmp / f"chain{len(runs)}", args, before, tick))
    if not args.compare:
        fig = runs[0]
        _report(fig)
        if args.json:
            atomic_write(args.json, json.dumps(fig, indent=2) + "\n")
        return 0
    for fig in runs:
        print(f"--- round {runs.index(fig) // 2 + 1}, {fig['variant']}"
              + (f" ({BEFORE})" if fig["variant"] == "before" else ""))
        _report(fig)
    summary = _compare_summary(runs)
    if args.json:
        atomic_write(args.json, json.dumps({"runs": runs, "summary": summary}, indent=2) + "\n")
    return 0


def _compare_summary(runs: list) -> dict:
    """Per variant: each round's capture→pixels p50/p99 and their median; printed as a table."""
    summary = {}
    print(f"=== before vs now, {len(runs) // 2} rounds each at {runs[0]['rate_hz']:g} Hz / {runs[0]['baud']} baud "
          f"(capture→pixels ms; bytes per pose frame)")
    for variant in ("before", "now"):
        figs = [f for f in runs if f["variant"] == variant and "capture_to_pixels_ms" in f]
        if not figs:
            continue
        p50 = [f["capture_to_pixels_ms"]["p50"] for f in figs]
        p99 = [f["capture_to_pixels_ms"]["p99"] for f in figs]
        size = (figs[0].get("breakdown") or {}).get("bytes_per_frame")
        loads = [f["load_average"]["start"] for f in figs]
        summary[variant] = {"p50_each": p50, "p99_each": p99, "p50_median": float(np.median(p50)),
                            "p99_median": float(np.median(p99)), "bytes_per_frame": size, "load_at_start": loads}
        print(f"  {variant:>6}: p50 {' '.join(f'{v:.2f}' for v in p50)} (median {np.median(p50):.2f}); "
              f"p99 {' '.join(f'{v:.2f}' for v in p99)} (median {np.median(p99):.2f}); {size} bytes; "
              f"load at start {' '.join(str(v) for v in loads)}")
    target = HEADROOM_TARGETS.get((float(runs[0]["rate_hz"]), int(runs[0]["baud"])))
    if target is not None and "now" in summary:
        ok = summary["now"]["p99_median"] <= target[0]
        print(f"  issue #16's p99 ≤ {target[0]:g} ms at this rate and baud: {'met' if ok else 'MISSED'} by the "
              f"median of now's rounds")
    return summary


def _report(fig: dict) -> None:
    lat = fig.get("capture_to_pixels_ms")
    r = fig["run"]
    print(f"camera frames {r['frames']} at {r['processed_fps']} fps processed, lips in {r['lips_found']}, "
          f"dropped {r['dropped']}")
    if lat:
        verdict = "meets" if lat["p99"] <= TARGET_P99_MS else "MISSES"
        print(f"capture → pixels: p50 {lat['p50']:.2f} ms, p99 {lat['p99']:.2f} ms, max {lat['max']:.2f} ms "
              f"over {fig['poses_measured']} poses ({verdict} the p99 ≤ {TARGET_P99_MS:g} ms target)")
    cs = r.get("capture_to_sent_ms") or {}
    print(f"capture → bytes written (lipcap run, whole run): p50 {cs.get('p50')} ms, p99 {cs.get('p99')} ms")
    bd = fig.get("breakdown")
    if bd:
        size = bd["bytes_per_frame"]
        wire = f"; the wire itself {size * 10e3 / fig['baud']:.2f} ms for {size:g} bytes" if size else ""
        print(f"where it goes, per pose (p50 / p99 / mean over the slowest 1 %, ms){wire}:")
        for name, q in bd["parts_ms"].items():
            print(f"  {name:<36} {q['p50']:6.2f} / {q['p99']:6.2f} / {q['slowest_1pct_mean']:6.2f}")
    st = r.get("stage_ms") or {}
    if "device" in st:
        steps = [k for k in st if k not in ("get", "device")]
        print(f"  in lipcap run (whole run, p50 / p99 ms): capture → frame in the loop {st['device']['p50']:.2f} / "
              f"{st['device']['p99']:.2f}; " + ", ".join(f"{k} {st[k]['p50']:.2f}/{st[k]['p99']:.2f}" for k in steps))
    total_cpu = 0.0
    for name in ("run", "display"):
        p = fig.get(name + "_process")
        if p is None:
            print(f"{name}: too short to sample")
            continue
        total_cpu += p["cpu_ms_per_frame"]
        print(f"{name:>7}: CPU {p['cpu_ms_per_frame']:.2f} ms/frame ({p['cpu_percent_of_a_core']:.0f} % of a core); "
              f"RSS {p['rss_mb_start']:.1f} → {p['rss_mb_end']:.1f} MB ({p['rss_mb_growth']:+.2f} MB over "
              f"{p['seconds']:.0f} s)")
    print(f"  total: CPU {total_cpu:.2f} ms per camera frame (both processes)")
    fig["cpu_ms_per_frame_total"] = round(total_cpu, 3)
    load = fig.get("load_average") or {}
    if load.get("start") is not None:
        print(f"machine: {fig.get('cpus')} CPUs, load average {load['start']} at the start, {load['end']} at "
              "the end (other work shares these CPUs)")
    target = HEADROOM_TARGETS.get((float(fig["rate_hz"]), int(fig["baud"])))
    if target is not None and lat:
        p99_max, cpu_max, drops_max = target
        checks = [(f"p99 ≤ {p99_max:g} ms", lat["p99"] <= p99_max)]
        if cpu_max is not None and "run_process" in fig and "display_process" in fig:
            checks.append((f"CPU ≤ {cpu_max:g} ms per camera frame", total_cpu <= cpu_max))
        if drops_max is not None:
            checks.append(("no frame dropped", (r["dropped"] or 0) <= drops_max))
        print(f"issue #16 targets at {fig['rate_hz']:g} Hz / {fig['baud']} baud: "
              + ", ".join(f"{name} {'met' if ok else 'MISSED'}" for name, ok in checks))
    for name in ("run", "display"):
        p = fig.get(name + "_process")
        if p is not None and len(p["rss_mb_each_minute"]) > 2:
            print(f"{name:>7}: RSS each minute " + " ".join(f"{v:.1f}" for v in p["rss_mb_each_minute"]) + " MB")
    growth = [fig[k]["rss_mb_growth"] for k in ("run_process", "display_process") if k in fig]
    if growth and fig["seconds"] >= 600:
        verdict = "meets" if max(growth) <= TARGET_RSS_GROWTH_MB else "MISSES"
        print(f"RSS growth over the soak: {max(growth):+.2f} MB ({verdict} the ≤ {TARGET_RSS_GROWTH_MB:g} MB target)")
    elif growth:
        print("(the RSS target is for a 10-minute soak: --seconds 600)")
