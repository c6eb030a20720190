"""The cable-following simulator: a seabed world with a cable, a vehicle and its camera.

``world``, ``vehicle`` and ``camera`` are pure (numpy and the project's scene generator),
and so is ``metrics``, which scores a run; the closed loop through the live service is
``cabletrack sim``.
"""
