"""``lipcap bench display``: headless frames per second, and message-to-frame latency."""
from __future__ import annotations

import argparse
import queue
import threading
import time

import numpy as np

from .character import Character, default_character_path
from .gl import Offscreen, headless_context
from .scene import PuppetScene


class _AllTargets:
    """A character stand-in whose every pose has the given morph weights (the bench's worst case)."""

    def __init__(self, character, weights: np.ndarray) -> None:
        self.n_components = character.n_components
        self._weights = weights

    def weights(self, alpha) -> np.ndarray:
        return self._weights


def main_bench_display(args: argparse.Namespace) -> int:
    from lipcap.link.codec import FLAG_FOUND, coeffs
    from lipcap.link.transport import Receiver, Sender
    from lipcap.link.virtual_pair import VirtualSerialPair

    from .pose import PoseFollower

    dog = Character.load(args.character or default_character_path())  # "dog": whichever character is timed
    ctx = headless_context()
    scene = PuppetScene(ctx, dog)
    model = scene.model
    print(f"lipcap bench display — {ctx.info['GL_RENDERER']}, {dog.name}: {model.n_vertices} vertices, "
          f"{model.triangles.shape[0]} triangles, {len(model.parts)} parts, {model.n_targets} morph targets; "
          f"frames/s with the pixels read back (a display that records, --out) and only drawn (a display that "
          f"does not)")
    if getattr(dog, "meta", {}).get("credit"):
        print(f"  {dog.meta['credit']}")
    _active = [scene.active_weights(dog.key_coefficients(k))[0].size for k in dog.key_names]
    print(f"  morph targets blended per pose (non-zero weights): {min(_active)}–{max(_active)}")
    print(f"  {'size':<10}{'antialiasing':>14}{'read back':>11}{'drawn':>9}")
    for size in ((640, 480), (1280, 720)):
        for samples in (4, 0):
            target = Offscreen(ctx, size, samples=samples)
            row = []
            for done in (target.read, target.finish):
                for _ in range(5):
                    target.use()
                    scene.draw(dog.neutral_coefficients, size)
                    done()
                t0 = time.perf_counter()
                for i in range(args.frames):
                    target.use()
                    scene.draw(dog.neutral_coefficients * np.cos(i / 7.0), size)
                    done()
                row.append(args.frames / (time.perf_counter() - t0))
            target.release()
            aa = f"{target.samples}x MSAA" if target.samples > 1 else "none"
            print(f"  {size[0]}x{size[1]:<6}{aa:>14}{row[0]:>11.1f}{row[1]:>9.1f}")

    if model.n_targets > max(_active):
        # The worst case: every target blended at once (weights no key recipe gives, set directly).
        rng = np.random.default_rng(0)
        weights = rng.uniform(0.05, 0.3, model.n_targets)
        scene.character = _AllTargets(dog, weights)
        size = (640, 480)
        target = Offscreen(ctx, size, samples=4)
        n_all = scene.active_weights(())[0].size
        row = []
        for done in (target.read, target.finish):
            for _ in range(5):
                target.use()
                scene.draw((), size)
                done()
            t0 = time.perf_counter()
            for _ in range(args.frames):
                target.use()
                scene.draw((), size)
                done()
            row.append(args.frames / (time.perf_counter() - t0))
        target.release()
        scene.character = dog
        print(f"  640x480    4x MSAA, all {n_all} targets blended: {row[0]:.1f} read back, {row[1]:.1f} drawn")

    # Latency: a COEFFS message arrives on a pty (115200 baud) → the first frame read back that shows it.
    size = (640, 480)
    target = Offscreen(ctx, size)
    arrivals: queue.Queue = queue.Queue()
    lat = []
    with VirtualSerialPair(115200) as pair:
        rx = Receiver(pair.b_path, lambda m, t: arrivals.put((m, t))).start()
        tx = Sender(pair.a_path).start()
        tx.connected.wait(5)
        rx.connected.wait(5)
        follower = PoseFollower(dog)
        stop = threading.Event()

        def stream():
            tick = threading.Event()
            for i in range(args.messages):
                tx.send(coeffs(i, 0, dog.key_coefficients("open")[:2] * (i % 2), (), FLAG_FOUND))
                tick.wait(1 / 30)
            stop.set()

        threading.Thread(target=stream, daemon=True).start()
        start = time.monotonic()
        while not (stop.is_set() and arrivals.empty()):
            pending = []
            while True:
                try:
                    pending.append(arrivals.get_nowait())
                except queue.Empty:
                    break
            for m, _ in pending:
                follower.message(m, time.monotonic() - start)
            target.use()
            scene.draw(follower.update(time.monotonic() - start), size)
            target.read()
            done = time.monotonic_ns()
            lat += [(done - t) / 1e6 for _, t in pending]
        tx.stop()
        rx.stop()
    lat = np.asarray(lat)
    print(f"  message arrival → frame shown (640x480, rendering as fast as it can): "
          f"median {np.median(lat):.1f} ms, p99 {np.percentile(lat, 99):.1f} ms over {lat.size} messages "
          f"(plus ~3.4 ms on a 115200-baud wire)")
    return 0
