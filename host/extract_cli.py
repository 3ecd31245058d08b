"""``lipcap extract``: contours of every frame of a folder or video, as JSON lines.

:class:`ExtractChain` is the per-sequence work (also what each ``lipcap batch`` task runs, so a
batch table holds the values ``extract`` writes for the same input).
"""
from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterator
from dataclasses import dataclass, fields
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from lipcap.errors import ConfigError
from lipcap.outputs import atomic_file

from .calib import LipCalibration
from .extract import Extractor
from .frame_source import count_frames, iter_frames
from .roi_follow import RoiFollower
from .shape_model import LipShapeModel
from .temporal import CoefficientTracker, parse_tracker_options


def contour_line(index: int, name: str | None, found: bool, contour=None, error: str | None = None,
                 coefficients=None) -> dict:
    """One output line of ``lipcap extract`` (contour rounded to 1/1000 px)."""
    line = {"frame": index, "file": name, "found": bool(found)}
    if found:
        line["contour"] = [[round(float(x), 3), round(float(y), 3)] for x, y in contour]
        if coefficients is not None:
            line["coefficients"] = [round(float(a), 5) for a in coefficients]
    if error:
        line["error"] = error
    return line


def _sequence(path: str, fps: float | None) -> tuple[Path, float]:
    """The frames to read and their rate: a lipcap recording's own (its frames/ folder),
    a video's container rate, else ``fps`` (default 30)."""
    src = Path(path)
    if (src / "recording.json").is_file():
        from lipcap.hil_sim.recording import open_recording

        rec = open_recording(src)
        return rec.frames_dir, fps or rec.fps
    if fps:
        return src, fps
    if src.is_file():
        cap = cv2.VideoCapture(str(src))
        rate = cap.get(cv2.CAP_PROP_FPS) if cap.isOpened() else 0.0
        cap.release()
        if rate and rate > 0:
            return src, float(rate)
    return src, 30.0


@dataclass(frozen=True)
class ExtractSettings:
    """The options of ``lipcap extract`` that change the values it writes (see its ``--help``)."""

    points: int = 200
    independent: bool = False
    fps: float | None = None
    fixed_thresholds: bool = False
    local_lighting: bool = False
    unconstrained: bool = False
    follow_roi: bool = False
    tracker: str | None = None

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> ExtractSettings:
        return cls(**{f.name: getattr(args, f.name) for f in fields(cls)})

    def check(self, model: LipShapeModel | None, model_name: str = "the lip model") -> dict:
        """The temporal filter's options, after checking the settings agree with each other and
        with ``model`` (None: no model).

        Raises
        ------
        ConfigError
            Naming the option to change.
        """
        if model is not None and model.n_points != self.points:
            raise ConfigError(f"{model_name} is a model of {model.n_points}-point contours; "
                              f"use --points {model.n_points}")
        options = parse_tracker_options(self.tracker)  # checked even when unused: a typo is an error
        if self.tracker and (self.independent or model is None):
            raise ConfigError("--tracker filters the coefficients of a sequence: it needs --model and no "
                              "--independent")
        if self.follow_roi and self.independent:
            raise ConfigError("--follow-roi follows the mouth from frame to frame; it needs a sequence, "
                              "not --independent images")
        return options


@dataclass(frozen=True)
class FrameLine:
    """One frame's output: ``line`` as ``extract`` writes it, ``alpha`` the coefficients it holds
    before rounding (None when it holds none)."""

    line: dict
    alpha: np.ndarray | None


class ExtractChain:
    """The extraction of one sequence: extractor, and for a sequence the temporal filter and ROI
    follower, set up from ``settings`` (a fresh chain per sequence: all three keep state).

    Raises
    ------
    ConfigError
        For settings that contradict each other or the model (named ``model_name`` in messages).
    """

    def __init__(self, calib: LipCalibration, model: LipShapeModel | None, settings: ExtractSettings,
                 model_name: str = "the lip model") -> None:
        options = settings.check(model, model_name)
        self.settings, self.model = settings, model
        # A sequence is tracked as the live run tracks it: lighting smoothed over frames and, with a
        # model, the coefficients filtered, outliers held. --independent treats every image alone.
        self.extractor = Extractor(calib, n_points=settings.points, adapt_lighting=not settings.fixed_thresholds,
                                   local_lighting=settings.local_lighting,
                                   shape_model=None if settings.unconstrained else model,
                                   shape_prior=None if settings.unconstrained else "calibrated")
        self.tracker = (None if (settings.independent or model is None)
                        else CoefficientTracker(model.n_components, options))
        self.follower = RoiFollower(calib.roi, calib.frame_size) if settings.follow_roi else None

    def lines(self, source: str | Path, fps: float) -> Iterator[FrameLine]:
        """The output of every frame of ``source`` (see :func:`lipcap.host.frame_source.iter_frames`),
        timestamped at ``fps`` unless the settings say ``independent``."""
        extractor, model, tracker, follower = self.extractor, self.model, self.tracker, self.follower
        for frame in iter_frames(source):
            t = None if self.settings.independent else frame.index / fps
            if frame.image is None:
                line = contour_line(frame.index, frame.name, False, error=frame.error)
                pose = tracker.update(None, t) if tracker is not None else None
                coeffs = None
            else:
                result = extractor(frame.image, t=t, roi=None if follower is None else follower.roi)
                if follower is not None:
                    follower.update(result.has_lip_regions, result.at_roi_edge, result.mask)
                coeffs = model.project(result.contour) if (model is not None and result.found) else None
                pose = None
                if tracker is not None:
                    pose = tracker.update(coeffs, t, model.residual_px(result.contour) if result.found else 0.0)
                    coeffs = pose.alpha
                line = contour_line(frame.index, frame.name, result.found, result.contour,
                                    coefficients=coeffs)
                if result.at_roi_edge:
                    line["at_roi_edge"] = True
                if result.profile_refused:
                    line["profile_refused"] = True
                if not result.found:
                    coeffs = None  # contour_line writes coefficients only with a contour
            if pose is not None:
                line["timestamp"] = round(t, 6)
                line["state"] = pose.state
                if pose.alpha is not None and "coefficients" not in line:  # held through a lost frame
                    line["coefficients"] = [round(float(a), 5) for a in pose.alpha]
                    coeffs = pose.alpha
            yield FrameLine(line, None if coeffs is None else np.asarray(coeffs, dtype=np.float64))


def main_extract(args: argparse.Namespace) -> int:
    from lipcap.profile import apply_profile

    apply_profile(args, required=("calib",))
    calib = LipCalibration.load(args.calib)
    model = LipShapeModel.load(args.model) if args.model else None
    source, fps = _sequence(args.input, args.fps)
    chain = ExtractChain(calib, model, ExtractSettings.from_args(args), model_name=str(args.model))
    tracker, follower = chain.tracker, chain.follower
    total = count_frames(source)
    out = Path(args.out)
    n_found = n_bad = n_edge = n_refused = n = 0
    with atomic_file(out) as tmp, tmp.open("w") as fh, tqdm(total=total, unit="frame", file=sys.stderr,
                                   desc="extract", disable=None) as bar:
        for item in chain.lines(source, fps):
            line = item.line
            if "error" in line:
                print(f"lipcap extract: frame {line['frame']} ({line['file'] or 'video'}): {line['error']}",
                      file=sys.stderr)
                n_bad += 1
            else:
                n_edge += bool(line.get("at_roi_edge"))
                n_refused += bool(line.get("profile_refused"))
                n_found += line["found"]
            fh.write(json.dumps(line) + "\n")
            n += 1
            bar.update(1)
    mode = ("independent frames" if args.independent else
            f"tracked at {fps:g} fps" + (f", outliers held {tracker.outliers}" if tracker else "")
            + (f", ROI moved on {follower.moves} frames, by {follower.offset} in all" if follower else ""))
    print(f"lipcap extract: {n} frames ({mode}), lips found in {n_found}, unreadable {n_bad} → {out}",
          file=sys.stderr)
    if n_refused:
        print(f"lipcap extract: in {n_refused} frames the lips' edges looked unlike the calibration's edge "
              "profiles (\"profile_refused\": a lip the mask missed, or light or a mouth shape the calibration "
              "never saw); they count as frames without lips", file=sys.stderr)
    if n_edge:
        print(f"lipcap extract: in {n_edge} frames the lips reach the calibrated ROI's edge (\"at_roi_edge\"): "
              "the contour there follows the ROI, not the lip; recalibrate with a wider --margin",
              file=sys.stderr)
    return 0
