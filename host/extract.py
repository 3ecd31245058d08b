"""The host extraction chain: ROI crop → HSI threshold → regions → outer contour.

:func:`extract_contour` runs the whole chain on one frame and returns the
contour in **input-frame** pixel coordinates (the ROI offset is added back).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from lipcap.errors import InputArrayError

from . import kernels
from .calib import LipCalibration, Roi
from .classifier import ProbabilityLUT
from .contour import PLANE_REACH, lip_edges, outline
from .edge_profiles import fit_contour
from .lighting import LightingCorrection
from .regions import keep_lip_regions
from .shape_fit import constrain_edges
from .shape_prior import constrain_with_prior
from .threshold import ThresholdLUT, lip_mask
from .validate import check_bgr_image


@dataclass(frozen=True)
class Extraction:
    """Result of one frame.

    Attributes
    ----------
    found : bool
        False when no region passed the area threshold (no lips in view).
    contour : ndarray, shape (N, 2), float64, or None
        Outer contour in input-frame ``(x, y)`` pixels (see
        :func:`lipcap.host.contour.outer_contour` for the point order).
    mask : ndarray, shape (h, w), bool
        Kept lip regions inside the ROI.
    roi : Roi
    light_gains : (3,) floats or None
        B, G, R gains lighting adaptation applied (None: not adapted).
    light_limited : bool
        The light was beyond the calibrated range; the gains were clipped.
    light_local : bool
        The light varied across the ROI and the local correction acted.
    light_uncorrectable : bool
        The light varied across the ROI in a way the correction cannot undo: the frame is
        reported without lips (``found`` False) rather than as a wrong shape; a run holds its
        last pose.
    at_roi_edge : bool
        The kept lip regions touch the ROI's border: the mouth reaches beyond
        the calibrated ROI and the contour there is the ROI's edge, not the lip's.
    shape_replaced : int
        Edge columns the lip shape model replaced (:mod:`lipcap.host.shape_fit`; 0 without a model).
    profile_misfit : float or None
        How unlike the speaker's edge profiles the lips' edges looked
        (:class:`~lipcap.host.edge_profiles.ProfileFit`); None without profiles.
    profile_refused : bool
        The lips looked too unlike the speaker's (``profile_misfit`` beyond the calibration's
        ``misfit_max``: typically a lip the mask missed): reported without lips (``found`` False)
        rather than as a wrong shape; a run holds its last pose.
    """

    found: bool
    contour: np.ndarray | None
    mask: np.ndarray
    roi: Roi
    light_gains: tuple[float, float, float] | None = None
    light_limited: bool = False
    light_local: bool = False
    light_uncorrectable: bool = False
    at_roi_edge: bool = False
    shape_replaced: int = 0
    profile_misfit: float | None = None
    profile_refused: bool = False

    @property
    def has_lip_regions(self) -> bool:
        """Lip regions were kept, whether or not a contour was sent: ``found``, or refused by the edge
        profiles (whose mask still says where the lips are: what a followed ROI moves towards; lips cut by
        the ROI's border look unlike the speaker's and would otherwise never be followed)."""
        return self.found or self.profile_refused


def calibrated_corners(calib: LipCalibration):
    """The corner step the calibration asks for (:func:`lipcap.host.corners.corner_step` when its
    classifier says ``corners="valley"``), or None."""
    if calib.classifier is None or calib.classifier.corners != "valley":
        return None
    # numba-compiled: loaded only when a calibration uses it, and before the first frame
    from .corners import corner_step, warm_up

    warm_up()
    return corner_step


def crop_roi(image: np.ndarray, roi: Roi) -> np.ndarray:
    """The ROI of a frame, as a view.

    Raises
    ------
    InputArrayError
        If the ROI does not fit inside the frame.
    """
    check_bgr_image(image)
    h, w = image.shape[:2]
    if not roi.fits(w, h):
        raise InputArrayError(
            f"ROI {roi.x},{roi.y} {roi.w}x{roi.h} does not fit in the {w}x{h} frame: "
            "was the calibration made for another camera size?"
        )
    return image[roi.y : roi.y + roi.h, roi.x : roi.x + roi.w]


def _same_size(roi: Roi, calibrated: Roi) -> Roi:
    if (roi.w, roi.h) != (calibrated.w, calibrated.h):
        raise InputArrayError(f"a moved ROI must keep the calibration's size {calibrated.w}x{calibrated.h}, "
                              f"got {roi.w}x{roi.h}")
    return roi


def _checked_crop(image: np.ndarray, roi: Roi) -> np.ndarray:
    """``image`` itself, checked to be a BGR crop the size of the ROI."""
    check_bgr_image(image)
    if image.shape[:2] != (roi.h, roi.w):
        raise InputArrayError(
            f"cropped frame is {image.shape[1]}x{image.shape[0]}, the calibration's ROI is "
            f"{roi.w}x{roi.h}"
        )
    return image


def extract_contour(
    image: np.ndarray,
    calib: LipCalibration,
    n_points: int = 200,
    subpixel: bool = True,
    roi_applied: bool = False,
    masker=None,
    timings: dict | None = None,
    roi: Roi | None = None,
    adjust=None,
    shape_model=None,
    corners="calibrated",
    profiles="calibrated",
    shape_prior="calibrated",
) -> Extraction:
    """Outer lip contour of one frame.

    Parameters
    ----------
    image : ndarray, shape (H, W, 3), uint8
        BGR frame: the whole camera frame, or already the ROI when
        ``roi_applied`` (the OAK crops on the device).
    calib : LipCalibration
    n_points : int
        Contour points N (even).
    subpixel : bool
        Sub-pixel edge refinement.
    roi_applied : bool
        ``image`` is the ROI crop already; coordinates are still returned in
        the full frame.
    masker : callable, optional
        ``masker(crop) -> bool mask``; default: the calibration's classifier
        (:class:`~lipcap.host.classifier.ProbabilityLUT`), else :func:`lip_mask`
        with its HSI thresholds (an :class:`Extractor` passes its lookup table).
        A ``ProbabilityLUT`` also gives the plane the sub-pixel edges are found
        in when its classifier says so (``edge_plane``).
    timings : dict, optional
        Filled with the seconds spent in ``"lighting"``, ``"threshold"``, ``"regions"``
        and ``"contour"``.
    roi : Roi, optional
        Where to look instead of the calibration's ROI (same size: a followed ROI,
        see :mod:`lipcap.host.roi_follow`).
    adjust : callable, optional
        ``adjust(crop) -> crop`` applied to the ROI crop before thresholding (an
        :class:`Extractor` passes its lighting correction).
    shape_model : LipShapeModel, optional
        Edge columns this model cannot explain are replaced by its own
        (:mod:`lipcap.host.shape_fit`); its N must equal ``n_points``.
    corners : callable, "calibrated" or None
        ``corners(crop, mask, edges) -> LipEdges`` applied to the column scan's edges (ROI
        coordinates) before the shape fit: the mouth corners found in the image rather than
        where the mask ends (:func:`lipcap.host.corners.corner_step`); "calibrated" (default):
        that step when the calibration's classifier says ``corners="valley"``; None: none.
    profiles : EdgeProfiles, "calibrated" or None
        Move the contour to where the image across it looks like the speaker's outline
        (:func:`lipcap.host.edge_profiles.refine_contour`), after the shape fit; "calibrated"
        (default): the calibration's profiles, if it has any; None: not.
    shape_prior : ShapePrior, "calibrated" or None
        Edge columns no shape of the calibration outlines explains take the fitted shape's edge
        (:func:`lipcap.host.shape_prior.constrain_with_prior`), after the corner step, when no
        ``shape_model`` is given (a speaker's enrolled model, fitted on far more frames, replaces
        it); "calibrated" (default): the calibration's prior, if it has one; None: not.

    Returns
    -------
    Extraction
    """
    roi = calib.roi if roi is None else _same_size(roi, calib.roi)
    if isinstance(corners, str):
        corners = calibrated_corners(calib)
    if isinstance(profiles, str):
        profiles = calib.profiles
    if isinstance(shape_prior, str):
        shape_prior = calib.shape_prior
    t0 = time.perf_counter()
    crop = _checked_crop(image, roi) if roi_applied else crop_roi(image, roi)
    if adjust is not None:
        crop = adjust(crop)
    ta = time.perf_counter()
    if masker is None:
        masker = (ProbabilityLUT(calib.classifier) if calib.classifier is not None
                  else (lambda c: lip_mask(c, calib.thresholds)))
    if isinstance(masker, ProbabilityLUT):
        plane, candidates = masker.plane_and_candidates(crop, PLANE_REACH)
        if masker.classifier.edge_plane != "probability":
            plane = None  # luma edges (see ColourClassifier.edge_plane)
    else:
        plane, candidates = None, masker(crop)
    t1 = time.perf_counter()
    regions = keep_lip_regions(candidates, calib.min_area, calib.max_area)
    t2 = time.perf_counter()
    if timings is not None:
        timings.update(lighting=ta - t0 if adjust is not None else 0.0, threshold=t1 - ta,
                       regions=t2 - t1, contour=0.0)
    if not regions.found:
        return Extraction(False, None, regions.mask, roi)
    edges = lip_edges(crop, regions.mask, subpixel=subpixel, bbox=regions.bbox, plane=plane)
    if edges is None:
        if timings is not None:
            timings["contour"] = time.perf_counter() - t2
        return Extraction(False, None, regions.mask, roi)
    if corners is not None:
        edges = corners(crop, regions.mask, edges)
    # Input-frame coordinates from here on: the shape model's.
    edges = replace(edges, x=edges.x + roi.x, top=edges.top + roi.y, bottom=edges.bottom + roi.y,
                    left=edges.left + (roi.x, roi.y), right=edges.right + (roi.x, roi.y))
    t3 = time.perf_counter()
    replaced = 0
    if shape_model is not None:
        fit = constrain_edges(edges, shape_model)
        edges, replaced = fit.edges, fit.replaced
    elif shape_prior is not None:
        edges, replaced = constrain_with_prior(edges, shape_prior)
    contour = outline(edges, n_points)
    t4 = time.perf_counter()
    misfit = None
    refused = False
    if profiles is not None:
        off = np.array([roi.x, roi.y], np.float64)
        fit = fit_contour(crop, contour - off, profiles)
        contour, misfit, refused = fit.contour + off, fit.misfit, fit.refused(profiles)
    if timings is not None:
        timings["contour"] = t3 - t2
        timings["shape_fit"] = t4 - t3
        timings["profiles"] = time.perf_counter() - t4
    x0, y0, x1, y1 = regions.bbox
    edge = x0 == 0 or y0 == 0 or x1 == roi.w - 1 or y1 == roi.h - 1
    if refused:
        return Extraction(False, None, regions.mask, roi, at_roi_edge=bool(edge), shape_replaced=replaced,
                          profile_misfit=misfit, profile_refused=True)
    return Extraction(True, contour, regions.mask, roi, at_roi_edge=bool(edge), shape_replaced=replaced,
                      profile_misfit=misfit)


class Extractor:
    """The extraction chain for a stream of frames with one calibration.

    Builds the classifier's (or the HSI box's) lookup table once (under a second), then each call
    runs :func:`extract_contour` with it, after lighting adaptation
    (:mod:`lipcap.host.lighting`) when the calibration has a lighting reference.

    Parameters
    ----------
    calib : LipCalibration
    n_points : int
        Contour points N (even).
    subpixel : bool
        Sub-pixel edge refinement.
    adapt_lighting : bool
        Follow lighting changes within the calibrated bounds.
    lighting_tau_s : float
        Time constant of the lighting estimate for timestamped frames.
    local_lighting : bool
        Also correct light that varies across the ROI (a projector band), measured on the skin
        around the previous frame's lips (:class:`~lipcap.host.lighting.LocalLightingAdapter`).
    shape_model : LipShapeModel, optional
        Constrain each contour by this lip shape model (:mod:`lipcap.host.shape_fit`).
    corners : callable, "calibrated" or None
        A post-step on each frame's column-scan edges (see :func:`extract_contour`); default:
        as the calibration says.
    profiles, shape_prior : "calibrated", an object or None
        As :func:`extract_contour` takes them; default: the calibration's.
    """

    def __init__(self, calib: LipCalibration, n_points: int = 200, subpixel: bool = True,
                 adapt_lighting: bool = True, lighting_tau_s: float = 0.1, local_lighting: bool = False,
                 shape_model=None, corners="calibrated", profiles="calibrated",
                 shape_prior="calibrated") -> None:
        if n_points < 4 or n_points % 2:
            raise InputArrayError(f"n_points must be an even number >= 4, got {n_points}")
        if shape_model is not None and shape_model.n_points != n_points:
            raise InputArrayError(f"the lip shape model has {shape_model.n_points}-point contours, "
                                  f"the extractor makes {n_points}")
        kernels.warm_up()  # compiled loops loaded now, not on the first frames of a live run
        self.calib = calib
        self.shape_model = shape_model
        self.corners = calibrated_corners(calib) if isinstance(corners, str) else corners
        self.profiles = calib.profiles if isinstance(profiles, str) else profiles
        self.shape_prior = calib.shape_prior if isinstance(shape_prior, str) else shape_prior
        self.n_points = n_points
        self.subpixel = subpixel
        self._lut = (ProbabilityLUT(calib.classifier) if calib.classifier is not None
                     else ThresholdLUT(calib.thresholds))
        self.lighting = (LightingCorrection(calib.lighting, lighting_tau_s, local=local_lighting)
                         if adapt_lighting and calib.lighting is not None else None)
        if self.lighting is not None and self.lighting.local is not None:
            self.lighting.local.lip_test = self._lut  # what the classifier calls lip is not skin
        self._lips = None  # the previous frame's lip mask: where the skin is not

    def __call__(self, image: np.ndarray, roi_applied: bool = False, t: float | None = None,
                 timings: dict | None = None, roi: Roi | None = None) -> Extraction:
        """Extract one frame; see :func:`extract_contour`. ``t``: its timestamp (seconds),
        so the lighting estimate is smoothed over consecutive frames; ``roi``: a followed
        ROI instead of the calibration's."""
        lighting = self.lighting
        size = (image.shape[1], image.shape[0]) if getattr(image, "ndim", 0) >= 2 else None
        if not roi_applied and size is not None and size != tuple(self.calib.frame_size):
            # The ROI is in the calibration's frame coordinates: in a frame of another size it
            # would cut the wrong place (or fit by chance) without a word.
            raise InputArrayError(f"the frame is {size[0]}x{size[1]}, the calibration was made on "
                                  f"{self.calib.frame_size[0]}x{self.calib.frame_size[1]} frames: "
                                  "recalibrate for this camera size")
        res = extract_contour(image, self.calib, self.n_points, self.subpixel, roi_applied,
                              masker=self._lut, timings=timings, roi=roi, shape_model=self.shape_model,
                              corners=self.corners, profiles=self.profiles, shape_prior=self.shape_prior,
                              adjust=None if lighting is None else (lambda crop: lighting(crop, t, self._lips)))
        if lighting is None:
            return res
        fit = lighting.fit
        if fit.uncorrectable and res.found:  # held by the tracker, not sent as a shape found in wrong light
            res = replace(res, found=False, contour=None)
        self._lips = res.mask if res.found else None
        return replace(res, light_gains=tuple(float(g) for g in lighting.gains), light_limited=lighting.limited,
                       light_local=fit.active, light_uncorrectable=fit.uncorrectable)
