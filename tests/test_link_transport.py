"""The link over real ttys (a pty pair), loop:// and a loopback socket; unplug and replug."""
import os
import queue
import socket
import threading
import time

import pytest
import serial

from lipcap.link.codec import COEFFS, HELLO, STATUS, STATUS_SHUTDOWN, coeffs, hello, status
from lipcap.link.transport import LinkError, Receiver, Sender, open_port
from lipcap.link.virtual_pair import VirtualSerialPair

pytestmark = pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs POSIX ptys")


def _drain(q, n, timeout):
    got, deadline = [], time.monotonic() + timeout
    while len(got) < n and time.monotonic() < deadline:
        try:
            got.append(q.get(timeout=0.1))
        except queue.Empty:
            pass
    return got


def _assert_all_but_replaced(seqs, first, count, replaced):
    """Every pose of a stream arrived, in order, except those the sender replaced by a newer one
    (latest wins: a test thread descheduled on a loaded machine sends two at once). The last
    pose always arrives. Replacements stay few: at most a tenth of the stream (5 of 120 were seen
    on a 2-core machine with a CPU hog beside the suite), at least 3."""
    assert seqs == sorted(set(seqs)) and set(seqs) <= set(range(first, first + count))
    assert seqs[-1] == first + count - 1
    assert len(seqs) + replaced >= count and replaced <= max(3, count // 10), (seqs, replaced)


def _stream(tx, first, count, rate):
    """Send at a camera-like rate (the workload's pacing, not test synchronisation)."""
    tick = threading.Event()
    start = time.monotonic()
    for i in range(count):
        delay = start + i / rate - time.monotonic()
        if delay > 0:
            tick.wait(delay)
        tx.send(coeffs(first + i, time.monotonic_ns() // 1000, [0.01 * i, -1.0], [1.0, 2.0, 3.0]))


def test_ends_are_real_ttys():
    with VirtualSerialPair() as pair:
        for path in (pair.a_path, pair.b_path):
            fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
            try:
                assert os.isatty(fd)
            finally:
                os.close(fd)


def test_60_hz_at_115200_baud_for_three_seconds_without_loss():
    q = queue.Queue()
    with VirtualSerialPair(115200) as pair:
        rx = Receiver(pair.b_path, lambda m, t: q.put((m, t))).start()
        tx = Sender(pair.a_path).start()
        assert tx.connected.wait(5) and rx.connected.wait(5)
        _stream(tx, 0, 180, 60.0)
        got = _drain(q, 180, 5.0)
        tx.stop()
        rx.stop()
    # Nothing is lost on the wire (no CRC or framing damage). A pose is only ever replaced by a
    # newer one when this test's sending thread was descheduled and sent two at once (a loaded
    # machine), and the display wants the newest anyway.
    assert rx.decoder.stats.dropped == 0
    _assert_all_but_replaced([m.seq for m, _ in got], 0, 180, tx.replaced)
    latency_ms = sorted((t / 1e6 - m.timestamp_us / 1e3) for m, t in got)
    # 39 bytes at 11 520 bytes/s take 3.4 ms on the wire: the pacing is real (a lower bound that
    # no machine can beat). The upper bound only says the poses came while the stream ran.
    assert 3.0 < latency_ms[len(latency_ms) // 2] < 1000.0


def test_unplug_and_replug_resume_on_the_same_path():
    q = queue.Queue()
    events = []
    tx_retried = threading.Event()

    def tx_event(kind, detail):
        events.append(("tx", kind))
        if kind == "retry":
            tx_retried.set()

    with VirtualSerialPair(115200) as pair:
        rx = Receiver(pair.b_path, lambda m, t: q.put(m), on_event=lambda k, d: events.append(("rx", k)),
                      backoff=(0.02, 0.2)).start()
        tx = Sender(pair.a_path, on_event=tx_event, backoff=(0.02, 0.2),
                    hello=lambda: hello(0, 0, b"dogdog01", 2, 3, 60.0)).start()
        assert tx.connected.wait(5) and rx.connected.wait(5)
        r0 = tx.replaced
        _stream(tx, 1, 30, 60.0)
        before = _drain(q, 33, 3.0)
        _assert_all_but_replaced([m.seq for m in before if m.type == COEFFS], 1, 30, tx.replaced - r0)
        pair.unplug()
        assert rx.lost.wait(5)
        tx.send(coeffs(100, 0, [0.0]))  # the sender finds out on its next write
        assert tx.lost.wait(5)
        # Sending never blocks while the cable is out: the newest pose replaces older ones. A send
        # that waited for the port would wait for the replug below, which has not happened yet.
        sends = threading.Thread(target=lambda: [tx.send(coeffs(101 + i, 0, [0.0])) for i in range(200)])
        sends.start()
        sends.join(30)
        assert not sends.is_alive() and not os.path.exists(pair.a_path)  # done with the cable out
        # The cable stays out until the sender has tried to reopen it (and failed) at least once.
        assert tx_retried.wait(5)
        pair.replug()
        assert tx.connected.wait(5) and rx.connected.wait(5)
        r1 = tx.replaced
        _stream(tx, 400, 30, 60.0)
        after = _drain(q, 40, 3.0)  # everything that comes (the drain ends on its timeout)
        # HELLO comes again within its period even if the display opened its end late.
        deadline = time.monotonic() + 5.0
        while not any(m.type == HELLO for m in after) and time.monotonic() < deadline:
            tx.send(coeffs(500, 0, [0.0]))
            after += _drain(q, 1, 0.5)
        tx.stop()
        rx.stop()
    seqs = [m.seq for m in after if m.type == COEFFS and 400 <= m.seq < 500]
    _assert_all_but_replaced(seqs, 400, 30, tx.replaced - r1)
    assert any(m.type == HELLO for m in after)  # HELLO again after the reconnect
    assert tx.reconnects >= 1 and rx.reconnects >= 1
    assert ("tx", "lost") in events and ("rx", "lost") in events and ("tx", "retry") in events


def test_loop_url():
    port = open_port("loop://", 115200)
    try:
        from lipcap.link.codec import Decoder, encode

        port.write(encode(coeffs(3, 4, [1.5])))
        (m,) = Decoder().feed(port.read(100))
        assert m.seq == 3 and m.character == (1.5,)
    finally:
        port.close()


def test_socket_url_on_loopback():
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    url = f"socket://127.0.0.1:{server.getsockname()[1]}"
    q = queue.Queue()
    accepted = {}

    def accept():
        conn, _ = server.accept()
        accepted["conn"] = conn
        conn.settimeout(0.2)
        from lipcap.link.codec import Decoder

        dec = Decoder()
        while True:
            try:
                data = conn.recv(4096)
            except socket.timeout:
                continue
            except OSError:
                return
            if not data:
                return
            for m in dec.feed(data):
                q.put(m)

    t = threading.Thread(target=accept, daemon=True)
    t.start()
    tx = Sender(url).start()
    assert tx.connected.wait(5)
    for i in range(10):
        tx.send(coeffs(i, i, [float(i)]))
        assert tx.flush(2)  # latest wins: wait for each so none is replaced
    got = _drain(q, 10, 5.0)
    tx.stop()
    accepted["conn"].close()
    server.close()
    assert [m.seq for m in got] == list(range(10))
    assert tx.direct == 0 and tx.sent == 10  # no descriptor to write without blocking: the thread writes


def test_unopenable_url_is_reported_not_raised():
    events = []
    two = threading.Event()

    def on_event(kind, detail):
        events.append((kind, detail))
        if len(events) >= 2:
            two.set()

    tx = Sender("/nonexistent/ttyUSB9", on_event=on_event, backoff=(0.01, 0.02)).start()
    assert two.wait(5)
    tx.stop()
    assert events and events[0][0] == "retry" and "ttyUSB9" in events[0][1]
    with pytest.raises(serial.SerialException):
        open_port("/nonexistent/ttyUSB9")


def test_a_link_that_can_never_work_fails_at_once(tmp_path):
    """An unknown scheme, a folder or a regular file is refused when the link is made; a device
    that is not there yet (an unplugged adapter) is waited for, as before."""
    (tmp_path / "capture.bin").write_bytes(b"\x00" * 10)
    for url, message in (("foo://bar", "foo"), (str(tmp_path), "folder"),
                         (str(tmp_path / "capture.bin"), "regular file")):
        with pytest.raises(LinkError, match=message):
            Sender(url)
        with pytest.raises(LinkError, match=message):
            Receiver(url, lambda m, t: None)
    waiting = Receiver(str(tmp_path / "ttyUSB9"), lambda m, t: None, backoff=(0.01, 0.05)).start()
    try:
        assert not waiting.connected.wait(0.2)  # still trying: it may be plugged in
        waiting.check_not_taken()  # not busy: nothing to refuse
    finally:
        waiting.stop()


def test_a_second_reader_of_a_port_is_refused_and_told_who_holds_it():
    with VirtualSerialPair(115200) as pair:
        first = Receiver(pair.b_path, lambda m, t: None).start()
        assert first.connected.wait(5)
        second = Receiver(pair.b_path, lambda m, t: None, backoff=(0.01, 0.05)).start()
        try:
            assert second.busy.wait(5) and not second.connected.is_set()
            with pytest.raises(LinkError, match="is held by .*pid"):
                second.check_not_taken()
        finally:
            second.stop()
            first.stop()


def test_shutdown_status_goes_after_the_pose_sent_before_it():
    """On Ctrl-C the run sends its last pose and then STATUS shutdown: the display must see them
    in that order and end in "shutting down". Both are queued while the cable is out, so the
    order on the wire is the queue's, not a race with the writer thread."""
    got = queue.Queue()
    with VirtualSerialPair(115200) as pair:
        pair.unplug()
        tx = Sender(pair.a_path, backoff=(0.01, 0.05)).start()
        tx.send(coeffs(7, 0, [0.5, -0.2]))
        tx.send(status(8, 0, STATUS_SHUTDOWN))
        pair.replug()
        rx = Receiver(pair.b_path, lambda m, t: got.put(m)).start()
        try:
            assert tx.flush(5)
            msgs = _drain(got, 2, 5.0)
        finally:
            tx.stop()
            rx.stop()
    assert [(m.type, m.seq) for m in msgs] == [(COEFFS, 7), (STATUS, 8)]


def test_poses_written_by_send_itself_arrive_in_order_between_hellos():
    """On a pty, send() writes a pose itself (no hand-over to the thread); HELLO, which only the
    thread writes, still comes first and again every period."""
    q = queue.Queue()
    with VirtualSerialPair(921600) as pair:
        rx = Receiver(pair.b_path, lambda m, t: q.put(m), baudrate=921600).start()
        tx = Sender(pair.a_path, baudrate=921600, hello=lambda: hello(0, 0, b"dogdog01", 2, 3, 120.0),
                    hello_every_s=0.25).start()
        assert tx.connected.wait(5) and rx.connected.wait(5)
        _stream(tx, 0, 120, 120.0)  # 1 s
        got = _drain(q, 130, 3.0)
        tx.stop()
        rx.stop()
    poses = [m.seq for m in got if m.type == COEFFS]
    _assert_all_but_replaced(poses, 0, 120, tx.replaced)
    assert got[0].type == HELLO
    assert sum(m.type == HELLO for m in got) >= 3  # at 0 s and every 0.25 s while poses went directly
    assert tx.direct >= 60, (tx.direct, tx.sent)  # most poses (the rest: a HELLO was due or being written)
    assert rx.decoder.stats.dropped == 0


def test_a_pose_never_overtakes_what_the_thread_is_writing_or_has_queued():
    """While the thread writes (its write lock held), a STATUS queues and a pose sent after it
    queues behind it: on the wire they come in the order sent."""
    q = queue.Queue()
    with VirtualSerialPair(115200) as pair:
        rx = Receiver(pair.b_path, lambda m, t: q.put(m)).start()
        tx = Sender(pair.a_path).start()
        assert tx.connected.wait(5) and rx.connected.wait(5)
        with tx._write_lock:  # the thread is mid-write
            tx.send(status(1, 0, STATUS_SHUTDOWN))
            tx.send(coeffs(2, 0, [0.5]))
            assert tx.direct == 0
        assert tx.flush(5)
        tx.send(coeffs(3, 0, [0.25]))  # nothing queued: written by send()
        got = _drain(q, 3, 5.0)
        tx.stop()
        rx.stop()
    assert [(m.type, m.seq) for m in got] == [(STATUS, 1), (COEFFS, 2), (COEFFS, 3)]
    assert tx.direct == 1


def test_the_rest_of_a_pose_written_in_part_goes_next(monkeypatch):
    """A non-blocking write that takes only part of a frame: the thread writes the rest before
    anything else, so the frame arrives whole."""
    import lipcap.link.transport as transport

    class HalfFirst:
        calls = 0

        def __getattr__(self, name):
            return getattr(os, name)

        def write(self, fd, data):
            HalfFirst.calls += 1
            return os.write(fd, data[: len(data) // 2] if HalfFirst.calls == 1 else data)

    q = queue.Queue()
    with VirtualSerialPair(115200) as pair:
        rx = Receiver(pair.b_path, lambda m, t: q.put(m)).start()
        tx = Sender(pair.a_path).start()
        assert tx.connected.wait(5) and rx.connected.wait(5)
        monkeypatch.setattr(transport, "os", HalfFirst())
        tx.send(coeffs(5, 0, [1.5, -2.0], [0.25]))
        tx.send(status(6, 0, STATUS_SHUTDOWN))
        assert tx.flush(5)
        got = _drain(q, 2, 5.0)
        tx.stop()
        rx.stop()
    assert [(m.type, m.seq) for m in got] == [(COEFFS, 5), (STATUS, 6)]
    assert got[0].character == (1.5, -2.0) and rx.decoder.stats.dropped == 0


def test_a_receiver_read_by_its_caller_gets_every_pose_and_survives_replug():
    """Receiver(in_caller=True), as the headless display's render loop uses it: the loop's
    poll() reads and decodes the pty itself (on_message is not called), a pulled cable is found by
    the poll and reopened by the receiver's thread, and poses flow through poll() again after."""
    q, called = queue.Queue(), []
    stop = threading.Event()
    with VirtualSerialPair(115200) as pair:
        rx = Receiver(pair.b_path, lambda m, t: called.append(m), backoff=(0.02, 0.2), in_caller=True).start()
        tx = Sender(pair.a_path, backoff=(0.02, 0.2)).start()

        def render_loop():  # what run_headless does between frames
            while not stop.is_set():
                for m, t in rx.poll(0.05):
                    q.put((m, t))

        loop = threading.Thread(target=render_loop, daemon=True)
        loop.start()
        try:
            assert tx.connected.wait(5) and rx.connected.wait(5)
            deadline = time.monotonic() + 5
            while not rx.caller_reads and time.monotonic() < deadline:
                rx.connected.wait(0.01)
            assert rx.caller_reads
            r0 = tx.replaced
            _stream(tx, 1, 30, 60.0)
            before = _drain(q, 30, 3.0)
            _assert_all_but_replaced([m.seq for m, _ in before], 1, 30, tx.replaced - r0)
            assert all(t <= time.monotonic_ns() for _, t in before)
            pair.unplug()
            assert rx.lost.wait(5)  # found by the loop's poll
            pair.replug()
            assert rx.connected.wait(5) and tx.connected.wait(5)
            tx.send(coeffs(100, 0, [0.0]))  # the sender may only now find the old port gone
            assert tx.connected.wait(5)
            r1 = tx.replaced
            _stream(tx, 400, 30, 60.0)
            after = [m for m, _ in _drain(q, 31, 3.0) if m.seq >= 400]
        finally:
            stop.set()
            loop.join(2)
            tx.stop()
            rx.stop()
    _assert_all_but_replaced([m.seq for m in after], 400, 30, tx.replaced - r1)
    assert rx.reconnects >= 1 and called == []
