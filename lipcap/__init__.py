"""lipcap: a head-mounted mouth camera that drives a live puppet.

Subpackages (each a top-level folder of the repository):

- :mod:`lipcap.host` — the vision steps run on the host (HSI, threshold,
  labelling, outer contour) and the calibration file they read.
- :mod:`lipcap.calibration` — offline fitting: thresholds from labelled masks.
- :mod:`lipcap.hil_sim` — the simulated device: synthetic ground truth and
  recordings.
- :mod:`lipcap.firmware_pipeline` — the DepthAI graph (device side).
"""
__version__ = "0.1.0"
