"""The DepthAI graph (device side): camera → ImageManip crop/convert → host.

Not built yet: see the issue "DepthAI firmware pipeline, the OAK source, and
the simulated device". Nothing here imports depthai.
"""
