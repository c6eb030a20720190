"""Synthetic underwater gray frames with exact ground truth: the generator's public face.

The generator is three modules, each re-exported here so that
``from cabletrack.detector.synthetic import ...`` keeps working:

* ``scene``: one frame from a :class:`SceneSpec` (plain data), rendered by
  :func:`render_scene` with its :class:`SceneTruth`, deterministically;
* ``sampling``: :func:`random_spec` (plausible random scenes per condition) and
  :func:`scene_set` (the fixed, condition-balanced evaluation set);
* ``scenarios``: :func:`video_frames`, smooth scripted clips (see ``VIDEO_SCENARIOS``).
"""

from .sampling import random_spec, scene_set
from .scenarios import SAMPLE_SCENARIOS, VIDEO_SCENARIOS, video_frames
from .scene import CONDITIONS, LIGHTINGS, SEARCH_RANGE_DEG, TARGETS, SceneSpec, SceneTruth, render_scene

__all__ = ["CONDITIONS", "LIGHTINGS", "SAMPLE_SCENARIOS", "SEARCH_RANGE_DEG", "TARGETS",
           "VIDEO_SCENARIOS", "SceneSpec", "SceneTruth", "random_spec", "render_scene",
           "scene_set", "video_frames"]
