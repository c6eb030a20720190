"""Sample clips by name: the bundled ones of a checkout first, then those the service renders
into its data directory when an install has none."""

from __future__ import annotations

import json

import cv2
import pytest

from cabletrack.app.samples import DEFAULT_SAMPLES, SampleClips
from cabletrack.app.sources import SourceNotFound, resolve
from cabletrack.resources import bundled_clips_dir
from conftest import ROOT


def test_a_checkout_finds_its_bundled_clips_through_the_package():
    assert bundled_clips_dir() == ROOT / "sample_videos"
    clips = SampleClips.for_data_dir(None)
    assert set(DEFAULT_SAMPLES) <= set(clips.names())
    assert clips.path("sway_drift") == ROOT / "sample_videos" / "sway_drift.mp4"
    assert clips.info("turbid")["fps"] == 30.0
    assert clips.path("../sway_drift") is None and clips.path("nothing") is None


def test_without_any_clip_the_default_one_is_rendered_into_the_data_dir_once(tmp_path):
    clips = SampleClips((tmp_path / "data" / "sample_videos",))
    assert clips.names() == []
    assert clips.default_name() == DEFAULT_SAMPLES[0]
    video = tmp_path / "data" / "sample_videos" / f"{DEFAULT_SAMPLES[0]}.mp4"
    capture = cv2.VideoCapture(str(video))
    frames = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
    capture.release()
    truth = json.loads(video.with_suffix(".json").read_text())
    assert frames == len(truth["frames"]) == 180 and truth["shape"] == [480, 640]
    assert sorted(p.name for p in video.parent.iterdir()) == [f"{DEFAULT_SAMPLES[0]}.json", video.name]  # no temp files
    modified = video.stat().st_mtime_ns
    assert clips.default_name() == DEFAULT_SAMPLES[0] and video.stat().st_mtime_ns == modified  # not again
    assert resolve("sway_drift", samples=clips).target == str(video)


def test_clip_names_are_looked_up_in_the_library_given(tmp_path):
    empty = SampleClips((tmp_path,))
    with pytest.raises(SourceNotFound, match="no sample clip 'sway_drift'; available: none"):
        resolve("sample:sway_drift", samples=empty)
    with pytest.raises(LookupError, match="no data directory"):
        SampleClips(()).default_name()
