"""cabletrack: real-time following of cables, chains and mooring lines for underwater vehicles.

The public face is the detector and the tracker::

    from cabletrack import Detector, DetectorParams, Tracker

The installed package maps the repository's folders under this one name:
``cabletrack.detector`` (``detector/``, the pure algorithm), ``cabletrack.app`` (``app/``, the
live service), ``cabletrack.web`` (``web/``, the page, as package data) and
``cabletrack.devtools`` (benchmarks and load tools, loaded only by their commands).
"""

from .detector import Detection, Detector, DetectorParams, as_gray
from .detector.track import Tracker, TrackerParams

__all__ = ["Detection", "Detector", "DetectorParams", "Tracker", "TrackerParams", "as_gray"]
