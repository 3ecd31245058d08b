"""The column scan proposes, the lip shape model disposes: contours only the model can make.

A mask that leaks into a shadow under the lower lip, or a notch where a lip
pixel fell below the threshold, moves the column scan's edge in a few
neighbouring columns: a spike into the chin or a step into the lip. The PCA
model of the speaker's own contours (:mod:`lipcap.host.shape_model`) cannot
make such shapes. So, per frame:

1. The measured edges (:class:`~lipcap.host.contour.LipEdges`, sub-pixel)
   are resampled to the model's N points and projected on the model; the
   reconstruction is placed on the frame's own corner midpoint (the
   ``"corners"`` normalisation) or where the model says (``"roi-centre"``).
2. In every column the vertical residual between the measured edge and the
   reconstruction's edge at that column is taken. Residuals beyond
   ``max(min_outlier_px, k × robust scale)`` (scale: 1.4826 × the median
   absolute residual) are outliers: those columns take the model's edge.
3. Steps 1-2 repeat (at most ``iterations`` times, until the same columns
   are outliers again) with the repaired edges, so the outliers stop pulling
   the coefficients.

Columns the model explains keep their measured sub-pixel edge: the model
(3-5 components) is far smoother than a lip, and replacing every point by
its reconstruction would cost the contour's accuracy. Before a model exists
(threshold calibration, the first pass of an enrolment) contours are used as
the column scan gives them.

Coordinates: ``x`` = column, ``y`` = row, pixel centres at integers, the
same frame as the edges handed in.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from . import kernels
from .contour import LipEdges
from .shape_model import LipShapeModel


@dataclass(frozen=True)
class ShapeFitConfig:
    """Settings of :func:`constrain_edges`."""

    k: float = 3.0  # outliers beyond k robust standard deviations of the residuals …
    min_outlier_px: float = 1.0  # … and never closer than this to the model's edge
    iterations: int = 3

    def __post_init__(self) -> None:
        if not (self.k > 0 and self.min_outlier_px > 0 and self.iterations >= 1):
            raise ValueError(f"need k > 0, min_outlier_px > 0 and iterations >= 1, got {self}")


@dataclass(frozen=True)
class ShapeFit:
    """Result of :func:`constrain_edges`.

    Attributes
    ----------
    edges : LipEdges
        The edges with outlier columns replaced by the model's.
    replaced : int
        Columns (upper and lower edges counted apart) taken from the model.
    columns : int
        Edge columns in all (2 × the mask's columns).
    """

    edges: LipEdges
    replaced: int
    columns: int

    @property
    def replaced_fraction(self) -> float:
        return self.replaced / self.columns if self.columns else 0.0


def constrain_edges(edges: LipEdges, model: LipShapeModel,
                    config: ShapeFitConfig = ShapeFitConfig()) -> ShapeFit:
    """Replace the edge columns the lip shape model cannot explain (see the module docstring).

    Parameters
    ----------
    edges : LipEdges
        Measured edges, in the frame the model's contours are in (input-frame pixels).
    model : LipShapeModel
    config : ShapeFitConfig

    Returns
    -------
    ShapeFit
    """
    top, bottom, replaced = kernels.fit_edges(
        np.ascontiguousarray(edges.x, np.float64), np.ascontiguousarray(edges.top, np.float64),
        np.ascontiguousarray(edges.bottom, np.float64), np.asarray(edges.left, np.float64),
        np.asarray(edges.right, np.float64), np.ascontiguousarray(model.mean, np.float64),
        np.ascontiguousarray(model.components, np.float64),
        np.asarray(model.origin, np.float64), model.normalisation == "corners", model.n_points,
        float(config.k), float(config.min_outlier_px), int(config.iterations))
    columns = 2 * edges.x.size
    if replaced == 0:
        return ShapeFit(edges, 0, columns)
    return ShapeFit(replace(edges, top=top, bottom=bottom), replaced, columns)
