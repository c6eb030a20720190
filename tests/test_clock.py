"""The in-kernel clock (detector/clock.py): the C library's clock_gettime, or a fallback."""

import json
import math
import subprocess
import sys
import textwrap

from cabletrack.detector import clock

# Run in a fresh process: the clock is chosen when cabletrack is imported.
WITHOUT_CLOCK_GETTIME = textwrap.dedent("""
    import ctypes, json

    class CLibraryWithoutClockGettime(ctypes.CDLL):
        # As on Windows: the C library has no clock_gettime.
        def __getattr__(self, name):
            if name == "clock_gettime":
                raise AttributeError(name)
            return super().__getattr__(name)

    ctypes.CDLL = CLibraryWithoutClockGettime

    import numpy as np
    import cabletrack
    from cabletrack.detector import clock

    frame = np.full((120, 160), 150, np.uint8)
    frame[:, 70:76] = 40
    detector = cabletrack.Detector()
    detector.detect(frame)
    detection = detector.detect(frame, polarity="auto")
    print(json.dumps({"source": clock.CLOCK_SOURCE, "found": detection.found,
                      "timings_ms": detection.timings_ms}))
""")


def test_linux_reads_the_c_library_clock():
    if sys.platform.startswith("linux"):
        assert clock.CLOCK_SOURCE == "clock_gettime"


def test_detector_imports_and_times_stages_without_clock_gettime():
    run = subprocess.run([sys.executable, "-c", WITHOUT_CLOCK_GETTIME], capture_output=True,
                         text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    out = json.loads(run.stdout.splitlines()[-1])
    assert out["source"] == "time.perf_counter_ns" and out["found"]
    t = out["timings_ms"]
    assert set(t) == {"threshold", "features", "hough", "total"}
    assert all(math.isfinite(value) and value >= 0 for value in t.values())
    assert t["threshold"] + t["features"] + t["hough"] <= t["total"]
