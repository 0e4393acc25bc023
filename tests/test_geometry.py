"""Tests of the vectorised geometry helpers behind the batched scorer."""

import numpy as np
import pytest
import shapely
from rtw_drive.scenes.scene import Lane
from rtw_drive.scenes.vehicle import EGO_FRONT, EGO_LENGTH, EGO_REAR, EGO_WIDTH
from rtw_drive.scoring.geometry import (
    EGO_CENTER_OFFSET,
    EGO_RADIUS,
    MASK_IN,
    MASK_MIXED,
    MASK_OUT,
    GridMask,
    MaskBank,
    MultiMask,
    SegmentBank,
    SegmentIndex,
    box_corners,
    ego_box_centers,
    ego_corners,
    interpolate_plan,
    lane_polygon,
    obb_intersect,
    relative_angle,
    wrap_angle,
)


def test_wrap_angle_range():
    a = np.linspace(-20, 20, 1001)
    w = wrap_angle(a)
    assert np.all(w >= -np.pi) and np.all(w < np.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-12)


def test_interpolate_plan_linear_and_heading_unwrapped():
    plans = np.zeros((1, 8, 3))
    plans[0, :, 0] = np.arange(1, 9) * 5.0
    plans[0, :, 2] = np.linspace(np.pi - 0.35, np.pi + 0.35, 8)  # crosses the +-pi seam
    out = interpolate_plan(plans, np.array([0.0, 0.0, np.pi - 0.4]))
    assert out.shape == (1, 41, 3)
    np.testing.assert_allclose(out[0, ::5, 0], np.arange(9) * 5.0)
    np.testing.assert_allclose(out[0, 1:5, 0], [1.0, 2.0, 3.0, 4.0])
    steps = wrap_angle(np.diff(out[0, :, 2]))
    assert np.all(np.abs(steps) < 0.05)  # no jump of 2 pi at the seam


def test_ego_corners_match_vehicle_dimensions():
    pose = np.array([[2.0, -1.0, 0.3]])
    c = ego_corners(pose)[0]
    poly = shapely.Polygon(c)
    assert poly.area == pytest.approx(EGO_LENGTH * EGO_WIDTH)
    # front-left, rear-left, rear-right, front-right
    local = (c - pose[0, :2]) @ np.array([[np.cos(0.3), -np.sin(0.3)], [np.sin(0.3), np.cos(0.3)]])
    np.testing.assert_allclose(local[:, 0], [EGO_FRONT, -EGO_REAR, -EGO_REAR, EGO_FRONT], atol=1e-12)
    np.testing.assert_allclose(local[:, 1], [EGO_WIDTH / 2, EGO_WIDTH / 2, -EGO_WIDTH / 2, -EGO_WIDTH / 2], atol=1e-12)
    np.testing.assert_allclose(
        ego_box_centers(pose)[0], pose[0, :2] + EGO_CENTER_OFFSET * np.array([np.cos(0.3), np.sin(0.3)])
    )
    assert np.all(np.hypot(*(c - ego_box_centers(pose)[0]).T) <= EGO_RADIUS + 1e-12)


def test_obb_intersect_agrees_with_shapely():
    rng = np.random.default_rng(0)
    n = 4000
    a = rng.uniform([-5, -5, -np.pi, 0.2, 0.2], [5, 5, np.pi, 3.0, 1.5], (n, 5))
    b = rng.uniform([-5, -5, -np.pi, 0.2, 0.2], [5, 5, np.pi, 3.0, 1.5], (n, 5))
    fast = obb_intersect(*a.T, *b.T)
    pa = shapely.polygons(box_corners(*a.T))
    pb = shapely.polygons(box_corners(*b.T))
    slow = shapely.intersects(pa, pb)
    assert fast.mean() > 0.1 and fast.mean() < 0.9
    # only numerically touching configurations may differ
    diff = fast != slow
    assert np.all(shapely.distance(pa[diff], pb[diff]) < 1e-6)


def test_obb_intersect_segment_front_edge():
    # a segment (half-length 0) crossing a box, and one just missing it
    assert obb_intersect(0.0, 0.0, 0.0, 0.0, 1.0, 0.5, 0.0, 0.0, 0.6, 0.2)
    assert not obb_intersect(0.0, 0.0, 0.0, 0.0, 1.0, 0.7, 0.0, 0.0, 0.6, 0.2)


def test_relative_angle():
    assert relative_angle(0.0, 0.0, 0.0, 10.0, 0.0) == pytest.approx(0.0)
    assert relative_angle(0.0, 0.0, 0.0, -10.0, 0.1) == pytest.approx(np.pi, abs=0.02)
    assert relative_angle(0.0, 0.0, np.pi / 2, 0.0, 5.0) == pytest.approx(0.0)


def test_lane_polygon_from_width_and_from_boundaries():
    lane = Lane(id=1, centerline=np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 5.0]]), width=np.array([3.0, 3.0, 4.0]))
    poly = lane_polygon(lane)
    assert poly.is_valid
    assert poly.contains(shapely.Point(5.0, 1.4)) and not poly.contains(shapely.Point(5.0, 1.6))
    bounded = Lane(
        id=2,
        centerline=np.array([[0.0, 0.0], [10.0, 0.0]]),
        width=np.array([3.0, 3.0]),
        left_boundary=np.array([[0.0, 2.0], [10.0, 2.0]]),
        right_boundary=np.array([[0.0, -1.0], [10.0, -1.0]]),
    )
    assert lane_polygon(bounded).area == pytest.approx(30.0)


def _wiggly_region(rng):
    lines = [np.cumsum(rng.normal(0, 3, (25, 2)), axis=0) for _ in range(4)]
    return lines, shapely.union_all([shapely.LineString(line).buffer(1.5) for line in lines])


def test_grid_mask_is_exact():
    rng = np.random.default_rng(3)
    _, region = _wiggly_region(rng)
    mask = GridMask(region, (-40.0, -40.0, 40.0, 40.0), cell=1.0)
    pts = rng.uniform(-50, 50, (30000, 2))  # some outside the raster
    want = shapely.contains_xy(region, pts[:, 0], pts[:, 1])
    np.testing.assert_array_equal(mask.contains(pts[:, 0], pts[:, 1]), want)
    lab = mask.lookup(pts[:, 0], pts[:, 1])
    # cells labelled in / out never contradict the exact answer
    assert np.all(want[lab == MASK_IN]) and not np.any(want[lab == MASK_OUT])
    assert (lab == MASK_MIXED).mean() < 0.6


def test_multi_mask_bank_matches_each_mask():
    rng = np.random.default_rng(4)
    regions = [_wiggly_region(rng)[1] for _ in range(3)]
    bounds = (-30.0, -30.0, 30.0, 30.0)
    multis = [MultiMask([GridMask(r, bounds), GridMask(r.buffer(2.0), bounds)]) for r in regions]
    bank = MaskBank(multis)
    pts = rng.uniform(-35, 35, (6000, 2))
    idx = rng.integers(0, 3, len(pts))
    for which in (0, 1):
        got = bank.contains(idx, pts[:, 0], pts[:, 1], which=which)
        want = np.zeros(len(pts), dtype=bool)
        for i, region in enumerate(regions):
            sel = idx == i
            want[sel] = shapely.contains_xy(region if which == 0 else region.buffer(2.0), pts[sel, 0], pts[sel, 1])
        np.testing.assert_array_equal(got, want)


def test_segment_index_is_exact():
    rng = np.random.default_rng(5)
    lines, _ = _wiggly_region(rng)
    lines.append(np.array([[-100.0, 3.0], [100.0, 3.0]]))  # one long segment, cut into pieces
    index = SegmentIndex(lines, (-40.0, -40.0, 40.0, 40.0), radius=0.5, cell=4.0)
    pts = np.concatenate([rng.uniform(-45, 45, (20000, 2)), rng.normal(0, 0.6, (2000, 2)) + np.array([0.0, 3.0])])
    want = index.exact(pts[:, 0], pts[:, 1])
    np.testing.assert_array_equal(index.contains(pts[:, 0], pts[:, 1]), want)
    assert want.mean() > 0.02
    other = SegmentIndex([np.array([[0.0, 0.0], [1.0, 0.0]])], (-5.0, -5.0, 5.0, 5.0), radius=0.5)
    bank = SegmentBank([index, other])
    idx = np.array([0, 1, 1])
    got = bank.contains(idx, np.array([0.0, 0.5, 0.5]), np.array([3.2, 0.4, 0.6]))
    np.testing.assert_array_equal(got, [True, True, False])
