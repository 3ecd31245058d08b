"""What ``lipcap run`` puts on the link for a pose: COEFFS16 where it fits, the lip coefficients
only with --link-lip, float32 with --link-float32 (the whole chain: tests/test_hil.py)."""
import pytest

from lipcap.cli import build_parser
from lipcap.host.run import pose_message
from lipcap.link.codec import COEFFS, COEFFS16, FLAG_FOUND, FLAG_HELD, Decoder, encode, payload

ALPHA = (0.75, -1.5, 0.125)  # lip coefficients (SD)
CHARACTER = (1.25, -0.5)  # the dog's, mapped from them


def _sent(msg):
    (m,) = Decoder().feed(encode(msg))
    return payload(msg)[1], m


def test_with_a_mapping_only_the_character_goes_and_compact():
    wire, m = _sent(pose_message(7, 1234, ALPHA, CHARACTER, FLAG_FOUND))
    assert wire == COEFFS16 and m.type == COEFFS
    assert m.character == CHARACTER and m.lip == () and (m.seq, m.timestamp_us, m.flags) == (7, 1234, FLAG_FOUND)
    assert len(encode(pose_message(7, 1234, ALPHA, CHARACTER, FLAG_FOUND))) == 23  # was 39


def test_link_lip_adds_the_lip_coefficients():
    wire, m = _sent(pose_message(8, 99, ALPHA, CHARACTER, FLAG_FOUND | FLAG_HELD, lip=True))
    assert wire == COEFFS16 and m.character == CHARACTER and m.lip == ALPHA and m.flags == FLAG_FOUND | FLAG_HELD


def test_link_float32_sends_the_frames_of_before():
    msg = pose_message(9, 5, ALPHA, CHARACTER, FLAG_FOUND, lip=True, compact=False)
    wire, m = _sent(msg)
    assert wire == COEFFS and not m.compact and len(encode(msg)) == 39
    assert m.lip == ALPHA and m.character == CHARACTER  # all exact in float32


def test_without_a_mapping_the_lip_coefficients_stand_in_for_the_character():
    for lip in (False, True):  # --link-lip has nothing more to add
        wire, m = _sent(pose_message(1, 0, ALPHA, None, FLAG_FOUND, lip=lip))
        assert wire == COEFFS16 and m.character == ALPHA and m.lip == ()


def test_a_pose_beyond_coeffs16_goes_float32_not_clipped():
    wire, m = _sent(pose_message(2, 0, ALPHA, (9.5, 0.25), FLAG_FOUND))
    assert wire == COEFFS and m.character == (9.5, 0.25)


def test_run_options():
    p = build_parser()
    base = ["run", "--source", "sim:x", "--calib", "c.json", "--model", "m.npz", "--link", "/dev/null"]
    a = p.parse_args(base)
    assert (a.link_lip, a.link_float32) == (False, False)
    a = p.parse_args(base + ["--link-lip", "--link-float32"])
    assert (a.link_lip, a.link_float32) == (True, True)


@pytest.mark.parametrize("cmd", [["run"], ["link", "selftest"], ["link", "encode"]])
def test_help_says_the_options(cmd, capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args([*cmd, "--help"])
    out = capsys.readouterr().out
    assert ("--link-lip" in out and "--link-float32" in out) if cmd == ["run"] else "--float32" in out
