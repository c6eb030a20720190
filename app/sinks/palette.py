"""One set of overlay colours (RGB) for every view: Rerun, the MJPEG frames and viser."""

from __future__ import annotations

VOTER = (60, 220, 60)
OTHER_POINT = (255, 165, 0)
LINE = (255, 40, 40)
END = (255, 255, 0)
STEERING = (255, 0, 255)
TRUTH = (80, 160, 255)
THRESHOLD = (255, 60, 60)
CENTRE = (200, 200, 200)


def bgr(rgb: tuple[int, int, int]) -> tuple[int, int, int]:
    """The same colour in OpenCV's channel order."""
    return rgb[2], rgb[1], rgb[0]
