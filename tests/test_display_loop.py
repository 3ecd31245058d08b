"""The headless display's loop between frames: how long it waits for the next pose, reading the
link itself (lipcap/puppet/display_cli.py), and where software GL draws."""
import os
import time

import pytest

from lipcap.link.codec import FLAG_FOUND, coeffs, status
from lipcap.link.transport import Sender
from lipcap.link.virtual_pair import VirtualSerialPair
from lipcap.puppet.character import Character, default_character_path
from lipcap.puppet.display_cli import LiveState, message_wait_s, software_gl_in_caller

pytestmark = pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs POSIX ptys")


@pytest.fixture(scope="module")
def dog():
    return Character.load(default_character_path())


def _state(dog, url="/tmp/lipcap-test-no-such-port", read_in_loop=False):
    return LiveState(dog, url, 115200, hold_s=0.5, read_in_loop=read_in_loop)


def test_while_tracking_the_loop_waits_for_the_next_pose_or_the_hold(dog):
    s = _state(dog)
    s.follower.message(coeffs(1, 0, [0.5, -0.5], flags=FLAG_FOUND), 10.0)
    s.last_pose_s = 10.0
    assert s.follower.status.state == "tracking"
    # 0.1 s after the pose: nothing changes on screen for 0.4 s unless a message comes
    assert message_wait_s(s, 10.1, 60.0, 0.5, recording=False) == pytest.approx(0.4)
    # the hold is due (or overdue): back to the frame rate, so "no lips" shows on time
    assert message_wait_s(s, 10.5, 60.0, 0.5, recording=False) == pytest.approx(1 / 60)
    assert message_wait_s(s, 12.0, 60.0, 0.5, recording=False) == pytest.approx(1 / 60)
    # a recorded status line, or a hold of 0, keeps the frame rate
    assert message_wait_s(s, 10.1, 60.0, 0.5, recording=True) == pytest.approx(1 / 60)
    assert message_wait_s(s, 10.1, 60.0, 0.0, recording=False) == pytest.approx(1 / 60)


def test_anything_but_tracking_redraws_at_the_frame_rate(dog):
    s = _state(dog)
    assert message_wait_s(s, 0.0, 30.0, 0.5, recording=False) == pytest.approx(1 / 30)  # no signal yet
    s.follower.message(status(2, 0, 1), 1.0)  # no lips: easing to rest
    s.last_pose_s = 0.9
    assert message_wait_s(s, 1.0, 30.0, 0.5, recording=False) == pytest.approx(1 / 30)
    s.follower.message(coeffs(3, 0, [0.5, -0.5], flags=FLAG_FOUND), 1.1)
    s.follower.status.error = "sender drives another character"
    assert message_wait_s(s, 1.1, 30.0, 0.5, recording=False) == pytest.approx(1 / 30)


def test_a_loop_reading_the_link_wakes_with_the_pose(dog):
    """read_in_loop: wait() returns as soon as a pose has come (long before its timeout), step()
    applies it with its capture timestamp and receive time; the reader thread calls nothing."""
    with VirtualSerialPair(115200) as pair:
        s = _state(dog, pair.b_path, read_in_loop=True)
        s.receiver.start()
        tx = Sender(pair.a_path).start()
        try:
            assert tx.connected.wait(5) and s.receiver.connected.wait(5)
            deadline = time.monotonic() + 5
            while not s.receiver.caller_reads and time.monotonic() < deadline:
                s.receiver.connected.wait(0.01)
            assert s.receiver.caller_reads
            t0 = time.monotonic()
            tx.send(coeffs(7, 4242, [0.75, -0.25], flags=FLAG_FOUND, compact=True))
            s.wait(10.0)
            waited = time.monotonic() - t0
            s.step(1.0)
            assert s.capture_us == 4242 and s.received_ns is not None and s.last_pose_s == 1.0
            assert s.follower.status.state == "tracking" and s.follower.status.last_seq == 7
            assert waited < 5.0  # woken by the pose, not by the 10 s timeout
        finally:
            tx.stop()
            s.receiver.stop()


def test_software_gl_draws_in_the_caller_unless_told_otherwise(monkeypatch):
    monkeypatch.delenv("LP_NUM_THREADS", raising=False)
    software_gl_in_caller()
    assert os.environ["LP_NUM_THREADS"] == "0"
    monkeypatch.setenv("LP_NUM_THREADS", "4")
    software_gl_in_caller()
    assert os.environ["LP_NUM_THREADS"] == "4"
