"""Shared fixtures: seeded synthetic data and calibrations made from it.

depthai is never imported by these tests; the variables are set anyway so a
future import cannot broadcast or send telemetry.
"""
import os

os.environ.setdefault("DEPTHAI_TELEMETRY", "0")
os.environ.setdefault("DEPTHAI_LEVEL", "warn")
os.environ.setdefault("DEPTHAI_INSTALL_SIGNAL_HANDLER", "0")  # see firmware_pipeline/dai_import.py

import pytest  # noqa: E402

from lipcap.calibration.thresholds import LabelledFrame, calibrate_thresholds  # noqa: E402
from lipcap.hil_sim.synth import generate_sequence  # noqa: E402

SUBJECT = 3  # colours differ a little from the nominal ones


def labelled(n, seed, lips):
    return [LabelledFrame(f"{k:04d}", f.image, f.lip_mask)
            for k, f in enumerate(generate_sequence(n, seed=seed, lips=lips, subject=SUBJECT))]


@pytest.fixture(scope="session", params=["natural", "blue"])
def calibrated(request):
    """(lips, calibration) fitted on 15 frames of one sequence of the subject."""
    lips = request.param
    result = calibrate_thresholds(labelled(15, seed=101, lips=lips))
    return lips, result
