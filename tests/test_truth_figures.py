"""How sure a frame's truth is: the annotators' own figures that `lipcap footage evaluate` prints."""
import numpy as np

from lipcap.hil_sim.annotations import Annotation, mean_outline
from lipcap.hil_sim.footage_cli import _truth_figures
from lipcap.host.metrics import mask_iou


def _ellipse(cx=100.0, cy=60.0, a=40.0, b=15.0, n=120):
    # Left corner first, upper lip (smaller y) first, as the annotations are normalised.
    t = np.linspace(np.pi, 3 * np.pi, n, endpoint=False)
    return np.stack([cx + a * np.cos(t), cy + b * np.sin(t)], axis=1)


def _annotation(*outlines):
    by = {name: (o, None) for name, o in zip("AB", outlines)}
    return Annotation(0, mean_outline(list(outlines)), None, by=by)


def test_identical_annotators_agree_fully():
    o = _ellipse()
    t = _truth_figures(_annotation(o, o.copy()))
    assert t["annotator_mask_iou_vs_consensus"] > 0.98  # the consensus is resampled: pixels flip at its edge
    assert t["annotator_vs_consensus_pct_of_width"] < 0.05


def test_mask_iou_is_each_person_against_the_consensus_on_any_canvas():
    up, down = _ellipse(cy=58.0), _ellipse(cy=62.0)
    a = _annotation(up, down)
    t = _truth_figures(a)
    shape = (200, 300)  # a canvas other than the one the figure used
    direct = np.mean([mask_iou(Annotation(0, o, None).mask(shape), a.mask(shape)) for o in (up, down)])
    assert abs(t["annotator_mask_iou_vs_consensus"] - direct) < 1e-9
    # 2 px off a 30 px tall ellipse: about 2 * 2 / (30 * pi / 4 * 2) of the area lost each side.
    assert 0.8 < t["annotator_mask_iou_vs_consensus"] < 0.95


def test_one_annotator_has_no_truth_figures():
    o = _ellipse()
    t = _truth_figures(Annotation(0, o, None, by={"A": (o, None)}))
    assert t == {"annotator_worst_point_pct_of_width": None, "annotator_vs_consensus_pct_of_width": None,
                 "annotator_mask_iou_vs_consensus": None}


def test_the_consensus_is_theirs_when_one_annotator_is_scored_against():
    """Under --annotator A the annotation's outline is A's own; the truth figures stay against the
    two's consensus."""
    up, down = _ellipse(cy=58.0), _ellipse(cy=62.0)
    both = _annotation(up, down)
    as_a = Annotation(0, up, None, by=both.by)
    assert _truth_figures(as_a) == _truth_figures(both)
