"""Import depthai the one way lipcap does: telemetry off, quiet logs, no device lookup."""
from __future__ import annotations

import os


def depthai():
    """The depthai module, imported with ``DEPTHAI_TELEMETRY=0`` and ``DEPTHAI_LEVEL=error``
    unless the user set them (it would otherwise send usage telemetry and print a USB note)."""
    os.environ.setdefault("DEPTHAI_TELEMETRY", "0")
    os.environ.setdefault("DEPTHAI_LEVEL", "error")
    import depthai as dai

    return dai
