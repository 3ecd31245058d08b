"""Import depthai the one way lipcap does: telemetry off, quiet logs, no device lookup."""
from __future__ import annotations

import os


def depthai():
    """The depthai module, imported with ``DEPTHAI_TELEMETRY=0`` and ``DEPTHAI_LEVEL=error``
    unless the user set them (it would otherwise send usage telemetry and print a USB note)."""
    os.environ.setdefault("DEPTHAI_TELEMETRY", "0")
    os.environ.setdefault("DEPTHAI_LEVEL", "error")
    # depthai's own crash handler (backward-cpp) allocates memory inside its SIGABRT handler: when
    # the abort came from glibc finding a damaged heap, it deadlocks on malloc's lock and the
    # process hangs for ever instead of ending (seen in depthai 3.12.0 on the host). Without it
    # the process ends at once and whatever supervises it (the chain, a test, a user) sees that.
    os.environ.setdefault("DEPTHAI_INSTALL_SIGNAL_HANDLER", "0")
    import depthai as dai

    return dai


def bgr_frame(image, seq: int, timestamp=None):
    """A ``dai.ImgFrame`` (BGR888i) holding a copy of ``image`` (H, W, 3 uint8), numbered
    ``seq`` and stamped ``timestamp`` (default: now on ``dai.Clock``, as a camera would)."""
    import numpy as np

    dai = depthai()
    msg = dai.ImgFrame()
    msg.setCvFrame(np.ascontiguousarray(image), dai.ImgFrame.Type.BGR888i)
    msg.setSequenceNum(int(seq))
    msg.setTimestamp(dai.Clock.now() if timestamp is None else timestamp)
    return msg
