"""The DepthAI graph (device side): source → ImageManip (crop, resize, colour conversion) → host.

:mod:`.config` is the typed configuration; :mod:`.graph` builds the graph
around whatever source node it is handed: ``dai.node.Camera`` on an OAK
(the ImageManip then runs on the device), or the simulated device's replay
node in ``dai.Pipeline(False)`` (the ImageManip runs on the host). Importing
this package does not import depthai; :func:`lipcap.firmware_pipeline.dai_import.depthai`
does, with telemetry off.
"""
