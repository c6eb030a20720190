"""``cabletrack review``: batch reports of recorded survey videos, on one machine or a Ray cluster."""
