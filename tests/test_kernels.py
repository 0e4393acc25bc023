"""The compiled kernels (``rtw_drive.scoring.kernels``) against the numpy code they replace."""

import numpy as np
import pytest
from rtw_drive import scoring
from rtw_drive.scenes.generator import make_scenes, suite_seeds
from rtw_drive.scoring import kernels
from rtw_drive.scoring.metrics import comfort

pytestmark = pytest.mark.skipif(kernels.numba is None, reason="numba is not installed")


def _both(fn, *args):
    out = {}
    for name in kernels.BACKENDS:
        previous = kernels.set_backend(name)
        try:
            out[name] = fn(*args)
        finally:
            kernels.set_backend(previous)
    return out["numba"], out["numpy"]


def _signals(n: int, t: int, seed: int):
    """Smooth-ish random signals whose filtered values straddle every comfort bound."""
    rng = np.random.default_rng(seed)
    scale = rng.uniform(0.1, 3.0, (n, 1))
    lon = np.cumsum(rng.normal(0.0, 0.3, (n, t)), axis=1) * scale
    heading = np.cumsum(rng.normal(0.0, 0.02, (n, t)) * scale, axis=1) + rng.uniform(-np.pi, np.pi, (n, 1))
    yaw_rate = np.gradient(heading, 0.1, axis=1)
    yaw_accel = np.gradient(yaw_rate, 0.1, axis=1)
    return lon, heading, yaw_rate, yaw_accel


def test_comfort_kernel_matches_numpy():
    args = _signals(600, 41, 0)
    (c1_k, c2_k), (c1_n, c2_n) = _both(comfort.comfort_both, *args)
    np.testing.assert_array_equal(c1_k, c1_n)
    np.testing.assert_array_equal(c2_k, c2_n)
    assert 0.1 < c1_n.mean() < 0.9 and 0.1 < c2_n.mean() < 0.9  # both outcomes are exercised


def test_history_comfort_kernel_matches_numpy():
    lon, heading, yaw_rate, yaw_accel = _signals(600, 55, 1)
    args = (lon[:, :14], heading[:, :14], lon[:, 14:], heading[:, 14:], yaw_rate[:, 14:], yaw_accel[:, 14:])
    hc_k, hc_n = _both(comfort.history_comfort, *args)
    np.testing.assert_array_equal(hc_k, hc_n)
    assert 0.1 < hc_n.mean() < 0.9


def test_whole_scorer_agrees_across_backends():
    scenes = make_scenes("navtest", suite_seeds("navtest")[:24])
    rng = np.random.default_rng(2)
    human = np.stack([np.asarray(s.human_plan, dtype=np.float64) for s in scenes])
    plans = human[:, None] * rng.uniform(0.4, 1.6, (len(scenes), 6, 1, 1))
    plans[..., 1] += rng.normal(0.0, 1.5, (len(scenes), 6, 1)) * (np.arange(1, 9) / 8.0) ** 2
    fast, ref = _both(scoring.score, scenes, plans)
    assert set(fast) == set(ref)
    for key in ref:
        np.testing.assert_allclose(fast[key], ref[key], rtol=1e-9, atol=1e-9, err_msg=key)


def test_raster_codes_kernel_matches_numpy():
    """The compiled raster lookup gives the numpy lookup's codes, inside, on the edges of and outside the rasters."""
    scenes = make_scenes("navtest", suite_seeds("navtest")[:5])
    bank = scoring.batch.Batch([scoring.get_cache(s) for s in scenes]).masks
    rng = np.random.default_rng(3)
    rows = np.repeat(np.arange(5), 40)
    x = bank.x0[rows, None] + rng.uniform(-0.2, 1.2, (200, 30)) * bank.cell[rows, None] * bank.nx[rows, None]
    y = bank.y0[rows, None] + rng.uniform(-0.2, 1.2, (200, 30)) * bank.cell[rows, None] * bank.ny[rows, None]
    x[:, 0] = bank.x0[rows]  # exactly on the raster's edge
    fast, ref = _both(bank.codes, rows[:, None], x, y)
    np.testing.assert_array_equal(fast, ref)
    assert fast.dtype == ref.dtype
    assert (ref == bank.outside_code).any() and (ref != bank.outside_code).any()


def _wild_tracked(n_scenes: int = 24, per_scene: int = 8, seed: int = 4):
    """Tracked navtest plans scaled and bent far from the human one, so that many touch agents."""
    from rtw_drive.scoring.api import _track

    scenes = make_scenes("navtest", suite_seeds("navtest")[:n_scenes])
    rng = np.random.default_rng(seed)
    human = np.stack([np.asarray(s.human_plan, dtype=np.float64) for s in scenes])
    plans = human[:, None] * rng.uniform(0.2, 2.5, (n_scenes, per_scene, 1, 1))
    plans[..., 1] += rng.normal(0.0, 4.0, (n_scenes, per_scene, 1)) * (np.arange(1, 9) / 8.0) ** 2
    plans = plans.reshape(-1, 8, 3)
    batch = scoring.batch.Batch([scoring.get_cache(s) for s in scenes])
    cidx = np.repeat(np.arange(n_scenes), per_scene)
    states, poses = _track(batch, cidx, plans, True)
    return batch, cidx, states, plans, poses


def test_contact_hits_match_numpy():
    """The compiled contact search finds exactly the numpy search's same-step and projected overlaps."""
    from rtw_drive.scoring.contacts import find_hits
    from rtw_drive.scoring.geometry import ego_box

    batch, cidx, states, _, _ = _wild_tracked()
    centers, _, cos_h, sin_h = ego_box(states)
    fast, ref = _both(find_hits, batch, cidx, states, centers, (cos_h, sin_h))
    same = lambda h: sorted(zip(h.plan.tolist(), h.agent.tolist(), h.step.tolist(), strict=True))
    proj = lambda h: sorted(zip(h.ttc_plan.tolist(), h.ttc_agent.tolist(), h.ttc_step.tolist(),
                                h.ttc_projection.tolist(), strict=True))  # fmt: skip
    assert same(fast) == same(ref) and len(same(ref)) > 20
    assert proj(fast) == proj(ref) and len(proj(ref)) > 20
    assert set(ref.ttc_projection.tolist()) == {1, 2, 3}


def test_multi_lane_kernel_matches_numpy():
    """The compiled "in several lanes" test gives shapely's answer on every tracked state of plans far off the
    human's, and leaves a footprint with a corner on a lane's vertex to shapely."""
    import shapely
    from rtw_drive.scoring.batch import _multi_lane_kernel
    from rtw_drive.scoring.geometry import ego_corners

    batch, cidx, states, _, _ = _wild_tracked(seed=7)
    rows = np.repeat(cidx, states.shape[1])
    st = states.reshape(-1, states.shape[-1])[:, :3]
    fast, ref = _both(batch.multi_lane, rows, st)
    np.testing.assert_array_equal(fast, ref)
    assert 0.02 < ref.mean() < 0.98
    polys, bounds, offset, count = batch._lane_table()
    corners = np.ascontiguousarray(ego_corners(st[:40]))
    corners[:, 0] = [shapely.get_coordinates(polys[offset[r]])[1] for r in rows[:40]]  # on a vertex of its scene's lane
    state = np.empty(40, dtype=np.int8)
    _multi_lane_kernel(rows[:40].astype(np.int64), corners, offset, count, bounds, batch._lane_bands, state)
    assert (state == -1).all()


def test_waypoint_overlaps_match_numpy():
    from rtw_drive.scoring.passes import open_loop_collisions

    batch, cidx, _, plans, poses = _wild_tracked(seed=5)
    fast, ref = _both(open_loop_collisions, batch, cidx, plans, poses)
    np.testing.assert_array_equal(fast, ref)
    assert ref.any() and not ref.all()


def _polygon_table(polys):
    import shapely
    from rtw_drive.scoring.geometry import edge_bands, ring_segments

    polys = np.array(polys, dtype=object)
    bands = edge_bands(*ring_segments(polys))
    return (polys, shapely.bounds(polys), np.zeros(1, dtype=np.int64), np.array([len(polys)]), bands)


def _many_edges(seed: int = 0):
    """A star-shaped ring of 600 jittered vertices with a hole of 90: many bands, edges of every slope."""
    import shapely

    rng = np.random.default_rng(seed)
    a = np.sort(rng.uniform(0, 2 * np.pi, 600))
    r = 10.0 + rng.uniform(-2.0, 2.0, 600)
    shell = np.stack([30 + r * np.cos(a), 10 + r * np.sin(a)], axis=1)
    b = np.linspace(0, 2 * np.pi, 90, endpoint=False)
    hole = np.stack([30 + 3 * np.cos(b), 10 + 3 * np.sin(b)], axis=1)
    return shapely.Polygon(shell, holes=[hole])


def test_edge_bands_list_every_edge_a_height_meets():
    """Every edge whose closed y-range holds a height is among that height's band's rows (so the crossing test
    sees every edge that can count), at band boundaries, vertices and the polygon's extremes too."""
    import shapely
    from rtw_drive.scoring.geometry import concat_edge_bands, edge_bands, ring_segments

    polys = [_many_edges(1), shapely.box(0, 0, 1, 1), shapely.Polygon([(0, 5), (4, 5), (2, 5.001)])]
    segs, start = ring_segments(np.array(polys, dtype=object))
    one = edge_bands(segs, start)
    both = concat_edge_bands([edge_bands(*ring_segments(np.array([p], dtype=object))) for p in polys])
    for field in one._fields:
        np.testing.assert_array_equal(getattr(one, field), getattr(both, field))
    assert one.first[1] - one.first[0] > 50  # the large polygon has many bands
    rng = np.random.default_rng(2)
    for p in range(len(polys)):
        rows = segs[start[p] : start[p + 1]]
        n = one.first[p + 1] - one.first[p]
        edges_y = np.concatenate([rows[:, 1], rows[:, 3]])
        band_edges = one.y0[p] + np.arange(n + 1) / one.inv[p] if one.inv[p] > 0 else one.y0[p : p + 1]
        ys = np.concatenate([edges_y, band_edges, rng.uniform(edges_y.min(), edges_y.max(), 200)])
        for y in ys:
            b = int(min(max(np.floor((y - one.y0[p]) * one.inv[p]), 0.0), n - 1))
            g = one.first[p] + b
            listed = {tuple(r) for r in one.segs[one.ptr[g] : one.ptr[g + 1]]}
            meets = rows[(np.minimum(rows[:, 1], rows[:, 3]) <= y) & (np.maximum(rows[:, 1], rows[:, 3]) >= y)]
            assert {tuple(r) for r in meets} <= listed


def test_point_in_polygon_kernel_matches_shapely():
    """Strictly inside one of the polygons, as shapely's ``contains_xy``: holes, several parts, concave and collinear
    vertices, and points on vertices, on edges and on rays through vertices (the kernel leaves those it cannot decide
    exactly to shapely)."""
    import shapely
    from rtw_drive.scoring.geometry import _inside_any, _inside_kernel

    polys = [
        shapely.Polygon([(0, 0), (10, 0), (10, 10), (0, 10)], holes=[[(3, 3), (6, 3), (6, 6), (3, 6)]]),
        shapely.Polygon([(12, 0), (20, 0), (20, 2), (14, 2), (14, 8), (12, 8), (12, 4)]),  # concave, collinear vertex
        shapely.MultiPolygon([shapely.Polygon([(0, 12), (4, 12), (2, 15)]), shapely.Polygon([(5, 12), (9, 12), (7, 15.5)])]),
        shapely.Polygon([(0.1, 20.3), (7.7, 20.1), (9.9, 27.3), (3.3, 25.9)]),  # edges no float lies on exactly
        _many_edges(),  # many bands
    ]
    table = _polygon_table(polys)
    rng = np.random.default_rng(0)
    pts = [rng.uniform(-1, 21, (4000, 2)) * [1, 1.4], rng.uniform([18, -2], [42, 22], (4000, 2))]
    coords = shapely.get_coordinates(np.array(polys, dtype=object))
    pts.append(coords)  # every vertex
    pts.append((coords[:-1] + coords[1:]) / 2.0)  # edge midpoints (and some chords)
    pts.append(np.stack([rng.uniform(-1, 21, len(coords)), coords[:, 1]], axis=1))  # rays through vertices
    pts.append(coords + rng.normal(0.0, 1e-12, coords.shape))  # within rounding of the vertices
    x, y = np.concatenate(pts).T.copy()
    want = np.zeros(len(x), dtype=bool)
    for p in polys:
        want |= shapely.contains_xy(p, x, y)
    sidx = np.zeros(len(x), dtype=np.int64)
    state = np.empty(len(x), dtype=np.int8)
    _inside_kernel(sidx, x, y, table[2], table[3], table[1], table[4], state)
    decided = state >= 0
    np.testing.assert_array_equal(state[decided] == 1, want[decided])
    assert (~decided).sum() >= len(coords) and decided.mean() > 0.5  # boundary points deferred, the rest decided
    fast, ref = _both(_inside_any, table, sidx, x, y)
    np.testing.assert_array_equal(fast, want)
    np.testing.assert_array_equal(ref, want)


def test_route_band_kernel_matches_numpy():
    """The compiled "within 0.5 m of the route" test, inside, near and outside the scenes' grids."""
    scenes = make_scenes("navtest", suite_seeds("navtest")[:5])
    bank = scoring.batch.Batch([scoring.get_cache(s) for s in scenes]).near_route
    rng = np.random.default_rng(6)
    rows = np.repeat(np.arange(5), 400)
    p0 = bank.p0[bank.piece_offset[rows] + rng.integers(0, 50, len(rows))]
    x = p0[:, 0] + rng.normal(0.0, 0.6, len(rows))
    y = p0[:, 1] + rng.normal(0.0, 0.6, len(rows))
    x[:20] = bank.x0[rows[:20]] - 5.0  # outside the grid: the shapely path
    fast, ref = _both(bank.contains, rows, x, y)
    np.testing.assert_array_equal(fast, ref)
    assert ref.any() and not ref.all()


def test_lane_keeping_kernel_matches_numpy():
    from rtw_drive.scoring.batch import INTERSECTION
    from rtw_drive.scoring.geometry import ego_box
    from rtw_drive.scoring.passes import _Geo, _lane_keeping

    batch, cidx, states, _, _ = _wild_tracked(seed=7)
    centers = ego_box(states)[0]
    codes = batch.masks.codes(cidx[:, None], centers[..., 0], centers[..., 1])
    inter = batch.masks.contains(cidx[:, None], centers[..., 0], centers[..., 1], which=INTERSECTION, codes=codes)
    geo = _Geo(off_road=np.zeros_like(inter), in_inter=inter)
    fast, ref = _both(_lane_keeping, batch, cidx, centers, codes, geo)
    np.testing.assert_array_equal(fast, ref)
    assert 0.05 < (ref == 0.0).mean() < 0.95


def test_kernels_compile_without_reference_counting():
    """Every kernel but those that grow tables compiles without numba's reference counting (each array handed to a
    compiled helper would otherwise cost atomic count updates per call), and still gives the numpy code's answers."""
    pytest.importorskip("numba")
    from rtw_drive.scoring import batch, contacts, geometry, passes, tracking

    if not kernels._NO_NRT:
        pytest.skip("this numba has no _nrt option")
    lean = [
        geometry.segment_point,
        geometry._segment_kernel,
        geometry._contains_kernel,
        geometry._inside_point,
        passes._lane_keeping_kernel,
        tracking._track_kernel,
        comfort._comfort_kernel,
        contacts._waypoint_kernel,
        batch._multi_lane_kernel,
    ]
    assert all(k.targetoptions.get("_nrt") is False for k in lean)
    assert contacts._hits_kernel.targetoptions.get("_nrt", True) is not False  # it allocates its hit tables
