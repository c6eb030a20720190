"""cabletrack's detector: the 1989 cable-following method (gray-level runs + swapped-axes
slope/intercept Hough), with measured improvements. Pure: arrays in, dataclasses out."""

from .detect import Detection, Detector, as_gray
from .params import DetectorParams

__all__ = ["Detection", "Detector", "DetectorParams", "as_gray"]
