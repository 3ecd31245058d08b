"""The simulated device's cases (tests/sim_device_cases.py) run in a child pytest process.

depthai 3.12.0's host-side ImageManip damages the heap now and then (see README "The device
side": reproduced under glibc's malloc checks with scripts/repro_depthai_heap.py); the damage
shows up later as a SIGSEGV/SIGABRT anywhere in the process. In a child, such a crash ends only
the child, which is run again — at most twice, and only for a native crash (exit 134/139 or a
signal); any failing case fails this test with the child's report.
"""
import os
import subprocess
import sys
from pathlib import Path

CASES = Path(__file__).with_name("sim_device_cases.py")
NATIVE_CRASH = (134, 139, -6, -11)


def test_simulated_device_cases_in_a_child_process():
    runs = []
    for _ in range(3):
        proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(CASES)],
                              capture_output=True, text=True, timeout=900, cwd=CASES.parent.parent,
                              env={**os.environ, "PYTHONFAULTHANDLER": "1"})
        runs.append(proc.returncode)
        if proc.returncode not in NATIVE_CRASH:
            break
    assert proc.returncode == 0, f"exit codes {runs}\n{proc.stdout[-6000:]}\n{proc.stderr[-3000:]}"
    assert " passed" in proc.stdout  # the child collected and ran the cases
    if len(runs) > 1:
        print(f"depthai native crash in the child, run again: exit codes {runs}")
