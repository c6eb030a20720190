"""Tests of the synthetic forward-looking sonar generator (detector/sonar_scene.py)."""

from __future__ import annotations

import collections
import dataclasses
import math

import cv2
import numpy as np
import pytest

from cabletrack.detector.sonar_scene import (
    SONAR_BACKGROUNDS, SONAR_KINDS, SONAR_NEGATIVES, SONAR_SHAPES, SONAR_SPLITS, SonarSpec,
    SonarTruth, fan_mask, polar_to_fan, random_sonar_spec, render_sonar, sonar_specs,
)

ROWS, COLS = SONAR_SHAPES["320x480"]


def _spec(kind: str, background: str = "flat", shape=(ROWS, COLS), seed: int = 0) -> SonarSpec:
    return random_sonar_spec(np.random.default_rng(seed), shape, kind, background)


def _range_bearing(shape):
    """Each pixel's range and bearing from the documented apex (bottom centre pixel)."""
    rows, cols = shape
    dr = (rows - 1) - np.arange(rows, dtype=float)[:, None]
    dc = np.arange(cols, dtype=float)[None, :] - (cols - 1) / 2.0
    return np.hypot(dr, dc) + 0 * dc, np.arctan2(dc, dr) + 0 * dr


# ------------------------------------------------------------------ basics


@pytest.mark.parametrize("res", list(SONAR_SHAPES))
def test_deterministic_dtype_and_shape(res):
    spec = _spec("chain", "ripples", SONAR_SHAPES[res], seed=3)
    a, ta = render_sonar(spec)
    b, tb = render_sonar(spec)
    assert a.dtype == np.uint8 and a.shape == SONAR_SHAPES[res]
    assert np.array_equal(a, b)
    assert np.array_equal(ta.target_mask, tb.target_mask)
    assert ta.resolution == res
    assert isinstance(ta, SonarTruth)
    for m in (ta.fan_mask, ta.target_mask, ta.wall_mask):
        assert m.dtype == np.bool_ and m.shape == SONAR_SHAPES[res]
    # another seed gives another image
    c, _ = render_sonar(dataclasses.replace(spec, seed=spec.seed + 1))
    assert not np.array_equal(a, c)


def test_zero_outside_fan_positive_inside():
    for spec in sonar_specs(18, "tuning"):
        img, truth = render_sonar(spec)
        assert np.array_equal(truth.fan_mask, fan_mask(spec.shape, spec.fov_deg, spec.range_min_frac))
        assert np.all(img[~truth.fan_mask] == 0)
        assert (img[truth.fan_mask] > 0).mean() > 0.99
        assert truth.fan_mask.mean() > 0.2


@pytest.mark.parametrize("shape,fov,rmin", [((480, 320), 30.0, 0.1), ((720, 480), 26.0, 0.05),
                                            ((960, 640), 130.0, 0.15), ((100, 300), 60.0, 0.0)])
def test_fan_mask_matches_polar_to_fan(shape, fov, rmin):
    mask = fan_mask(shape, fov, rmin)
    data = polar_to_fan(np.ones((97, 61)), fov, shape, rmin) > 0
    diff = mask ^ data
    border = mask ^ cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    border |= cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool) & ~mask
    assert not np.any(diff & ~border)
    assert diff.sum() <= 0.01 * mask.sum()
    # the documented geometry: apex at the bottom centre, max range at the top row
    r, b = _range_bearing(shape)
    assert mask[0, (shape[1] - 1) // 2] and not mask[shape[0] - 2, 0]
    assert np.all(r[mask] <= shape[0] - 0.5 + 1e-4)
    assert np.all(r[mask] >= rmin * (shape[0] - 0.5) - 1e-4)


def test_fan_width_clamped_to_image():
    wide = fan_mask((480, 320), 130.0, 0.1)
    narrow = fan_mask((480, 320), 20.0, 0.1)
    assert wide[:, :2].any() and wide[:, -2:].any()      # top corners touch the image sides
    assert not narrow[:, :40].any() and not narrow[:, -40:].any()
    _, b = _range_bearing((480, 320))
    assert np.degrees(np.abs(b[narrow])).max() <= 10.0 + 1e-4


def test_polar_beam_column_maps_to_centre_line():
    polar = np.zeros((200, 21), np.uint8)
    polar[:, 10] = 255
    out = polar_to_fan(polar, 30.0, (ROWS, COLS), 0.1)
    assert out.dtype == np.uint8 and out.shape == (ROWS, COLS)
    fan_rows = np.flatnonzero(fan_mask((ROWS, COLS), 30.0, 0.1)[:, COLS // 2])
    assert len(fan_rows) > 0.85 * ROWS
    centre = (COLS - 1) / 2
    cols = np.arange(COLS)
    for row in fan_rows:
        line = out[row].astype(float)
        assert line.max() > 0
        assert int(np.argmax(line)) in (COLS // 2 - 1, COLS // 2)
        assert abs(np.average(cols, weights=line) - centre) < 0.5
        assert line[COLS // 2] >= 0.45 * 255
    # far from the centre line: nothing (beam spacing at max range is about 12 px)
    assert np.all(out[:, : int(centre) - 14] == 0) and np.all(out[:, int(centre) + 15:] == 0)


def test_polar_range_row_maps_to_arc():
    polar = np.zeros((101, 64), np.float32)
    polar[50] = 1.0
    rmin = 0.1
    out = polar_to_fan(polar, 30.0, (ROWS, COLS), rmin)
    assert out.dtype == np.float32
    r, b = _range_bearing((ROWS, COLS))
    big = out > 0.5
    r_max = ROWS - 0.5
    r_expect = (rmin + (1 - rmin) * 0.5) * r_max
    spacing = (1 - rmin) * r_max / 100
    assert big.sum() > 100
    assert np.all(np.abs(r[big] - r_expect) < spacing)
    assert abs(np.average(r, weights=out) - r_expect) < 0.5
    # an arc: spans the fan's bearings, its ends lower in the image than its middle
    assert np.degrees(b[big].min()) < -13 and np.degrees(b[big].max()) > 13
    rr, cc = np.nonzero(big)
    mid = rr[np.abs(cc - (COLS - 1) / 2) < 2].mean()
    ends = rr[np.abs(cc - (COLS - 1) / 2) > np.ptp(cc) / 2 - 3].mean()
    assert ends > mid + 5


# ----------------------------------------------------------------- targets


@pytest.mark.parametrize("kind", SONAR_KINDS)
def test_targets_bright_inside_fan_with_axis_on_target(kind):
    ratios = []
    for seed in range(8):
        for background in SONAR_BACKGROUNDS:
            spec = _spec(kind, background, seed=seed)
            img, truth = render_sonar(spec)
            assert truth.has_target and truth.kind == kind and truth.background == background
            tm = truth.target_mask
            assert tm.sum() > 50
            assert not np.any(tm & ~truth.fan_mask)
            assert not truth.wall_mask.any()
            bed = truth.fan_mask & ~cv2.dilate(tm.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
            ratios.append(img[tm].mean() / img[bed].mean())
            # the segment's ends lie on (or within a few px of) the target mask
            dist = cv2.distanceTransform((~tm).astype(np.uint8), cv2.DIST_L2, 5)
            for r, c in truth.segment_px:
                ri, ci = int(round(r)), int(round(c))
                assert 0 <= ri < ROWS and 0 <= ci < COLS
                assert dist[ri, ci] <= 3.0, (kind, seed, background, (r, c))
            # the angle follows the stated convention
            (r0, c0), (r1, c1) = truth.segment_px
            if r1 < r0:
                r0, c0, r1, c1 = r1, c1, r0, c0
            expect = math.degrees(math.atan2(c1 - c0, r1 - r0)) if r1 > r0 else 90.0
            assert -90.0 < truth.angle_deg <= 90.0
            assert truth.angle_deg == pytest.approx(expect, abs=1e-6)
    assert np.mean(ratios) > 1.5
    assert min(ratios) > 1.15


def test_angle_convention_hand_case():
    base = SonarSpec(shape=(ROWS, COLS), fov_deg=30.0, range_min_frac=0.1, kind="cable",
                     background="flat", seed=1, width_px=4.0)
    # lower end (larger row) to the right: positive
    _, t = render_sonar(dataclasses.replace(base, axis_px=((150.0, 140.0), (350.0, 180.0))))
    assert t.angle_deg == pytest.approx(math.degrees(math.atan2(40, 200)))
    assert t.angle_deg > 0
    _, t = render_sonar(dataclasses.replace(base, axis_px=((350.0, 180.0), (150.0, 140.0))))
    assert t.angle_deg == pytest.approx(math.degrees(math.atan2(40, 200)))
    # lower end to the left: negative; horizontal: +90
    _, t = render_sonar(dataclasses.replace(base, axis_px=((150.0, 180.0), (350.0, 140.0))))
    assert t.angle_deg < 0
    _, t = render_sonar(dataclasses.replace(base, axis_px=((250.0, 120.0), (250.0, 200.0))))
    assert t.angle_deg == pytest.approx(90.0)


def test_bent_chain_segment_is_longer_stretch():
    spec = SonarSpec(shape=(ROWS, COLS), fov_deg=30.0, range_min_frac=0.1, kind="chain",
                     background="flat", seed=2, width_px=10.0, bead_period_px=10.0,
                     axis_px=((120.0, 150.0), (300.0, 165.0), (340.0, 140.0)))
    _, t = render_sonar(spec)
    assert t.segment_px == ((120.0, 150.0), (300.0, 165.0))
    assert t.target_mask[340, 140] and t.target_mask[300, 165] and t.target_mask[120, 150]


def test_shadow_darker_than_seabed_in_front():
    rows, cols = ROWS, COLS
    r, b = _range_bearing((rows, cols))
    base = SonarSpec(shape=(rows, cols), fov_deg=30.0, range_min_frac=0.1, kind="pipe",
                     background="flat", seed=0, width_px=12.0,
                     axis_px=((240.0, 120.0), (240.0, 200.0)), return_strength=4.0,
                     shadow_strength=0.8, shadow_len_px=30.0, looks=3, beam_falloff=0.0,
                     range_exponent=1.0, tvg_frac=1.0)
    far_means, near_means, free_means = [], [], []
    for seed in range(5):
        spec = dataclasses.replace(base, seed=seed)
        img, t = render_sonar(spec)
        img0, _ = render_sonar(dataclasses.replace(spec, shadow_strength=0.0))
        tm = t.target_mask
        bins = np.round(np.degrees(b) * 2).astype(int)
        far = np.zeros_like(tm)
        near = np.zeros_like(tm)
        for k in np.unique(bins[tm]):
            sel = bins == k
            rt = r[tm & sel]
            far |= sel & (r > rt.max() + 4) & (r < rt.max() + 18)
            near |= sel & (r < rt.min() - 4) & (r > rt.min() - 18)
        far &= t.fan_mask & ~tm
        near &= t.fan_mask & ~tm
        assert far.sum() > 200 and near.sum() > 200
        far_means.append(img[far].mean())
        near_means.append(img[near].mean())
        free_means.append(img0[far].mean())
    assert np.mean(far_means) < 0.6 * np.mean(near_means)
    assert np.mean(far_means) < 0.6 * np.mean(free_means)
    # without a shadow the same place looks like the seabed in front
    assert np.mean(free_means) == pytest.approx(np.mean(near_means), rel=0.25)


# --------------------------------------------------------------- negatives


@pytest.mark.parametrize("background", SONAR_BACKGROUNDS)
def test_negatives(background):
    for seed in range(4):
        img, t = render_sonar(_spec("none", background, seed=seed))
        assert not t.has_target and t.kind == "none"
        assert not t.target_mask.any() and not t.wall_mask.any()
        assert t.segment_px is None and t.angle_deg is None
        inside = img[t.fan_mask]
        assert 15 < inside.mean() < 90

        img, t = render_sonar(_spec("wall", background, seed=seed))
        assert not t.has_target and t.kind == "wall"
        assert not t.target_mask.any()
        assert t.wall_mask.sum() > 200
        assert not np.any(t.wall_mask & ~t.fan_mask)
        assert t.segment_px is None and t.angle_deg is None
        bed = t.fan_mask & ~cv2.dilate(t.wall_mask.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
        assert img[t.wall_mask].mean() > 2.0 * img[bed].mean()


def test_debris_is_bright_clutter_outside_the_truth_masks():
    # Frames carry stones and short fixtures that are neither target nor wall: bright, in the
    # fan, and in no mask, so a line on them can only count against a detector.
    specs = [s for s in sonar_specs(108, "tuning") if s.debris]
    assert 0.5 * 108 < len(specs) < 108
    assert any(item[2] > 5 * item[3] for s in specs for item in s.debris)   # some are long bars
    for spec in specs[:12]:
        plain = dataclasses.replace(spec, debris=())
        img, t = render_sonar(spec)
        without, _ = render_sonar(plain)
        changed = np.abs(img.astype(int) - without.astype(int)) > 40
        assert changed.sum() > 20 and not np.any(changed & ~t.fan_mask)
        brighter = img.astype(int) > without.astype(int) + 40
        assert np.count_nonzero(brighter & ~t.target_mask & ~t.wall_mask) > 20, spec.kind
        assert t.has_target == (spec.kind in SONAR_KINDS)


def test_wall_is_straight_band():
    img, t = render_sonar(_spec("wall", "flat", seed=5))
    rr, cc = np.nonzero(t.wall_mask)
    pts = np.stack([rr, cc], 1).astype(float)
    pts -= pts.mean(0)
    ev = np.linalg.eigvalsh(np.cov(pts.T))
    assert ev[1] > 25 * ev[0]                # long and thin


# ------------------------------------------------------------------- sets


def test_sonar_specs_count_determinism_and_balance():
    assert sonar_specs(0, "tuning") == []
    assert len(sonar_specs(7, "report")) == 7
    a = sonar_specs(54, "tuning")
    assert a == sonar_specs(54, "tuning")
    assert a[:18] == sonar_specs(18, "tuning")
    names = {v: k for k, v in SONAR_SHAPES.items()}
    cells = [(names[s.shape], s.kind, s.background) for s in a]
    assert len(set(cells)) == 54
    for block in (cells[:18], cells[18:36], cells[36:]):
        kinds = collections.Counter(c[1] for c in block)
        bgs = collections.Counter(c[2] for c in block)
        res = collections.Counter(c[0] for c in block)
        assert set(kinds) == set(SONAR_KINDS + SONAR_NEGATIVES) and set(kinds.values()) == {3}
        assert set(bgs) == set(SONAR_BACKGROUNDS) and set(bgs.values()) == {6}
        assert set(res) == set(SONAR_SHAPES) and set(res.values()) == {6}
    for s in a:
        assert 0.05 <= s.range_min_frac <= 0.15 and s.fov_deg >= 20.0


def test_splits_never_share_seeds():
    assert SONAR_SPLITS == ("tuning", "report")
    tuning = {s.seed for s in sonar_specs(300, "tuning")}
    report = {s.seed for s in sonar_specs(300, "report")}
    assert len(tuning) == 300 and len(report) == 300
    assert not tuning & report
    assert all(s % 2 == 0 for s in tuning) and all(s % 2 == 1 for s in report)
    with pytest.raises(ValueError):
        sonar_specs(3, "test")


def test_invalid_kind_and_background():
    with pytest.raises(ValueError):
        _spec("fish")
    with pytest.raises(ValueError):
        _spec("chain", "mud")
