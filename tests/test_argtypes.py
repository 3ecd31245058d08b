"""Numeric options: every one has a stated range, and NaN, infinities and values outside the range
end in one argparse line (exit 2) before any work. Cases come from the parser itself."""
import argparse
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lipcap import argtypes
from lipcap.cli import build_parser


def _actions(parser, prefix=()):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _actions(sub, prefix + (name,))
        elif action.option_strings:
            yield prefix, sub_required(parser), action


def sub_required(parser):
    """Placeholders for the (sub)command's required arguments, so that parsing reaches the option."""
    argv = []
    for a in parser._actions:
        if isinstance(a, (argparse._HelpAction, argparse._SubParsersAction)) or not (a.required or not a.option_strings):
            continue
        value = list(a.choices)[0] if a.choices else ("1" if a.type in argtypes.NUMBER_TYPES else "x=1")
        argv += [a.option_strings[-1], value] if a.option_strings else [value]
    for group in parser._mutually_exclusive_groups:  # one of them is required: a flag if there is one
        if group.required:
            a = min(group._group_actions, key=lambda a: a.nargs != 0)
            argv += [a.option_strings[-1]] if a.nargs == 0 else [a.option_strings[-1], "x=1"]
    return argv


NUMERIC = [(cmd, req, a) for cmd, req, a in _actions(build_parser()) if a.type in argtypes.NUMBER_TYPES]


def test_no_option_takes_a_bare_int_or_float():
    bare = [(" ".join(cmd), a.option_strings[-1]) for cmd, _, a in _actions(build_parser()) if a.type in (int, float)]
    assert not bare, f"give these a type from lipcap.argtypes (a stated range): {bare}"
    assert len(NUMERIC) > 40


def _too_low(t):
    if t.low is None:
        return None
    return str(t.low if t.low_open else (t.low - 1 if t.integer else t.low - 0.5))


@pytest.mark.parametrize("cmd,req,action", NUMERIC, ids=[f"{' '.join(c)} {a.option_strings[-1]}" for c, _, a in NUMERIC])
def test_a_number_that_makes_no_sense_is_refused_by_name(cmd, req, action, capsys):
    parser = build_parser()
    opt, t = action.option_strings[-1], action.type
    bad = ["nan", "inf", "-inf", "1e400", "seven"] + [v for v in (_too_low(t),) if v is not None]
    if t.high is not None:
        bad.append(str(t.high * 2 + 1))
    for value in bad:
        with pytest.raises(SystemExit) as exc:
            parser.parse_args([*cmd, *req, opt, value])
        err = capsys.readouterr().err
        assert exc.value.code == 2 and opt in err and "Traceback" not in err, (value, err)
    good = t.low if t.low is not None and not t.low_open else (1 if t.high is None or t.high >= 1 else t.high)
    parsed = parser.parse_args([*cmd, *req, opt, str(good)])
    value = getattr(parsed, action.dest)
    assert (value[0] if isinstance(value, list) else value) == good


@settings(max_examples=200, deadline=None)
@given(t=st.sampled_from(argtypes.NUMBER_TYPES),
       text=st.one_of(st.text(max_size=12), st.floats(allow_nan=True, allow_infinity=True).map(repr),
                      st.integers(-10**20, 10**20).map(str)))
def test_a_number_type_returns_a_finite_value_in_its_range_or_refuses(t, text):
    try:
        value = t(text)
    except argparse.ArgumentTypeError as exc:
        assert str(exc)
        return
    assert math.isfinite(value) and (not t.integer or isinstance(value, int))
    if t.low is not None:
        assert value > t.low if t.low_open else value >= t.low
    if t.high is not None:
        assert value <= t.high
