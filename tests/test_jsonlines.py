"""The JSON-lines reader of poses (render, link encode): every line checked, errors by line."""
import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lipcap.errors import FileFormatError
from lipcap.jsonlines import VECTORS, check_pose_line, read_pose_lines

json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-10**6, 10**6) | st.floats() | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=5), inner, max_size=4),
    max_leaves=12)
pose_like = st.fixed_dictionaries({}, optional={
    "timestamp": json_values | st.floats(), "timestamp_us": json_values, "frame": json_values,
    "found": json_values, "character": json_values | st.lists(st.floats(), max_size=4),
    "coefficients": json_values | st.lists(st.floats(), max_size=4)})


@settings(max_examples=400, deadline=None)
@given(line=st.one_of(json_values, pose_like))
def test_a_line_is_either_refused_by_name_or_holds_only_finite_numbers(line):
    try:
        checked = check_pose_line(line, "poses.jsonl:7")
    except FileFormatError as exc:
        assert str(exc).startswith("poses.jsonl:7: ")
        return
    assert isinstance(checked, dict)
    for key in ("timestamp", "timestamp_us", "frame"):
        if key in checked:
            assert isinstance(checked[key], (int, float)) and math.isfinite(checked[key])
    if "found" in checked:
        assert isinstance(checked["found"], bool)
    for key in VECTORS:
        if checked.get(key) is not None:
            assert checked[key] and all(isinstance(v, float) and math.isfinite(v) for v in checked[key])


def test_the_file_reader_names_the_line(tmp_path):
    p = tmp_path / "poses.jsonl"
    p.write_text('{"timestamp": 0.0, "character": [0.1]}\n\n[1, 2]\n')
    with pytest.raises(FileFormatError, match=r"poses.jsonl:3: expected a JSON object, got list"):
        read_pose_lines(p)
    p.write_text('{"timestamp": 0.0}\n{"timestamp": 0.1, "character": [1e999]}\n'.replace("1e999", "Infinity"))
    with pytest.raises(FileFormatError, match=r"poses.jsonl:2: \"character\" must be a finite number"):
        read_pose_lines(p)
    p.write_bytes(b"\xff\xfe\x00junk")
    with pytest.raises(FileFormatError, match="not a text file"):
        read_pose_lines(p)
    p.write_text("\n\n")
    with pytest.raises(FileFormatError, match="no JSON lines to render"):
        read_pose_lines(p, "to render")
    p.write_text(json.dumps({"frame": 3, "found": False}) + "\n")
    assert read_pose_lines(p) == [(1, {"frame": 3, "found": False})]
