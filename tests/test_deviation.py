"""Surface deviation of a node from its window's interpolate (pcsel.deviation, Sec. 6).

Every truth here is derived, not measured: concentric spheres interpolate to
the sphere in between, an ellipsoid is its pole gap away from the sphere it
contains, a translate is ``|v|`` away, linear vertex morphs of a folded sheet
are the morph. Sizes are modest (64^3 volumes, 2000-4096 dense points).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pcsel import deviation as dv
from pcsel.components import Component, mesh_area, split_components
from pcsel.hausdorff import hausdorff
from pcsel.interpolation import interpolate
from pcsel.isosurface import Volume, isosurface_mesh
from pcsel.sampling import sample_component
from pcsel.transport import transport_plan

N = 64
CELL = 1.5  # world units per voxel: spheres of radius 40 fit a 64^3 grid
CENTRE = (N - 1) / 2.0 * CELL
DENSE = 4096


def _field(scale=(1.0, 1.0, 1.0), shift=(0.0, 0.0, 0.0)) -> np.ndarray:
    """``|((x, y, z) - centre - shift) / scale|``: isovalue r is an ellipsoid with semi-axes r * scale."""
    ax = np.arange(N, dtype=np.float64) * CELL - CENTRE
    x, y, z = np.meshgrid(ax - shift[0], ax - shift[1], ax - shift[2], indexing="ij", sparse=True)
    return np.sqrt((x / scale[0]) ** 2 + (y / scale[1]) ** 2 + (z / scale[2]) ** 2).astype(np.float32)


def _component(field: np.ndarray, iso: float) -> Component:
    verts, tris = isosurface_mesh(Volume(field, spacing=(CELL,) * 3), iso)
    comps, _ = split_components(verts, tris)
    return comps[0]


def _clouds(comps, seed=0, dense=DENSE):
    largest = max(c.area for c in comps)
    return [sample_component(c, max(16, round(dense * c.area / largest)), seed=seed + k)
            for k, c in enumerate(comps)], math.sqrt(largest / dense)


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a)
    a.flags.writeable = False
    return a


@pytest.fixture(scope="module")
def spheres():
    """Components r20, r30, r40 (world units) of one distance field, their dense clouds and motion."""
    f = _field()
    comps = [_component(f, r) for r in (20.0, 30.0, 40.0)]
    clouds, h = _clouds(comps)
    surfaces = dv.Surfaces(comps)
    plan = transport_plan(clouds[0], clouds[2])
    motion = dv.window_motion(surfaces[0], surfaces[2], clouds[0], clouds[2], plan, radius=dv.default_radius(h))
    return comps, clouds, surfaces, plan, motion, h


def test_default_radius_holds_32_points_of_the_dense_density():
    h = 2.0
    r = dv.default_radius(h)
    assert math.pi * r * r / (h * h) == pytest.approx(dv.MEDIAN_NEIGHBOURS)
    with pytest.raises(ValueError):
        dv.default_radius(0.0)


def test_concentric_spheres_interpolate_to_the_middle_sphere(spheres):
    comps, clouds, surfaces, plan, motion, h = spheres
    d = dv.surface_deviation(surfaces, 1, 0, 2, motion, 0.5)
    cloud = hausdorff(clouds[1], interpolate(clouds[0], clouds[2], plan, 0.5))
    print(f"\nconcentric spheres: surface {d.value / CELL:.4f} cells, samples {cloud / CELL:.3f} cells")
    assert d.exact
    assert d.value / CELL < 0.1          # truth 0 (marching cubes + sampling noise only)
    assert cloud / CELL > 0.5            # what the sample Hausdorff reads on the same window
    # every target of the r20 sphere lies on the r40 sphere, radially out
    r = np.linalg.norm(motion.targets_f - CENTRE, axis=1)
    assert np.abs(r - 40.0).max() < 0.05 * CELL


def test_ellipsoid_node_reads_its_pole_gap(spheres):
    """Node = ellipsoid (30 + e, 30, 30) containing the interpolated sphere r30: Hausdorff distance e."""
    comps, clouds, surfaces, plan, motion, h = spheres
    e = 3.0
    node = _component(_field(scale=((30.0 + e) / 30.0, 1.0, 1.0)), 30.0)
    s = dv.Surfaces([comps[0], node, comps[2]])
    s._surfaces[0], s._surfaces[2] = surfaces[0], surfaces[2]  # reuse the built scenes
    d = dv.surface_deviation(s, 1, 0, 2, motion, 0.5)
    print(f"\nellipsoid node: {d.value:.4f} (truth {e}), error {abs(d.value - e) / CELL:.4f} cells")
    assert abs(d.value - e) / CELL < 0.05


def test_t0_and_t1_reproduce_the_ends(spheres):
    comps, clouds, surfaces, plan, motion, h = spheres
    sf, sl = surfaces[0], surfaces[2]
    assert np.array_equal(motion.positions_f(sf.vertices, 0.0), sf.vertices)
    assert np.array_equal(motion.positions_l(sl.vertices, 1.0), sl.vertices)
    assert np.array_equal(motion.positions_f(sf.vertices, 1.0), motion.targets_f)
    assert sl.distances(motion.targets_f).max() < 1e-6  # at t = 1 the advected r20 sphere lies on r40
    assert sf.distances(motion.targets_l).max() < 1e-6
    assert dv.surface_deviation(surfaces, 0, 0, 2, motion, 0.0).value < 1e-6
    assert dv.surface_deviation(surfaces, 2, 0, 2, motion, 1.0).value < 1e-6
    assert dv.surface_deviation(surfaces, 2, 0, 2, motion, 0.0).value == pytest.approx(20.0, abs=0.05)


def test_resampled_copy_reads_below_a_third_of_a_cell():
    """Window from a component to itself, sampled twice: the floor of the method."""
    comp = _component(_field(scale=(1.6, 1.0, 0.8)), 18.0)
    A = sample_component(comp, DENSE, seed=1)
    B = sample_component(comp, DENSE, seed=2)
    h = math.sqrt(comp.area / DENSE)
    surfaces = dv.Surfaces([comp, comp])
    motion = dv.window_motion(surfaces[0], surfaces[1], A, B, transport_plan(A, B), radius=dv.default_radius(h))
    worst = max(dv.surface_deviation(surfaces, 0, 0, 1, motion, t).value for t in (0.25, 0.5, 0.75))
    cloud = hausdorff(A, B)
    print(f"\nre-sampled copy: surface {worst / CELL:.4f} cells, samples {cloud / CELL:.3f} cells")
    assert worst / CELL < 0.3
    assert cloud > 3 * worst


def test_translate_window_interpolates_the_translate_and_reads_the_shift():
    comp = _component(_field(scale=(1.3, 1.0, 1.0)), 16.0)
    v = np.array([4.0, -3.0, 2.0])
    moved = Component(comp.vertices + v, comp.triangles, comp.area)
    half = Component(comp.vertices + 0.5 * v, comp.triangles, comp.area)
    A = sample_component(comp, 3000, seed=3)
    B = sample_component(moved, 3000, seed=4)
    h = math.sqrt(comp.area / 3000)
    surfaces = dv.Surfaces([comp, half, moved])
    motion = dv.window_motion(surfaces[0], surfaces[2], A, B, transport_plan(A, B), radius=dv.default_radius(h))
    d = dv.surface_deviation(surfaces, 1, 0, 2, motion, 0.5)
    print(f"\ntranslate: node at t v reads {d.value / CELL:.4f} cells")
    assert d.value / CELL < 0.15  # truth 0; the sample Hausdorff reads about a sample spacing here
    # no motion at all (same cloud both ends): the deviation of a translate is exactly its shift
    w = np.array([1.5, 0.0, 0.0])
    shifted = Component(comp.vertices + w, comp.triangles, comp.area)
    s = dv.Surfaces([comp, shifted])
    still = dv.window_motion(s[0], s[0], A, A, transport_plan(A, A), radius=dv.default_radius(h))
    np.testing.assert_allclose(still.targets_f, s[0].vertices, atol=1e-9)
    d = dv.surface_deviation(s, 1, 0, 0, still, 0.3)
    # vertex-based: the vertex nearest the pole along w is within a hair of the pole
    print(f"translate by |w| = {np.linalg.norm(w)}: reads {d.value:.4f}")
    assert d.value == pytest.approx(np.linalg.norm(w), abs=0.02 * CELL)
    assert d.value <= np.linalg.norm(w) + 1e-9


def _z_fold(r: float, L=30.0, W=16.0, du=0.35):
    """A strip folded like a Z (three layers at z = 0, 2r, 4r joined by half-cylinders of radius r).

    Parametrised so that every vertex position is linear in ``r``: the
    vertex-wise mix of two folds is the fold of the mixed radius.
    """
    nl = int(round(L / du))
    na = 24
    xs = np.linspace(0.0, L, nl + 1)
    th = np.linspace(0.0, np.pi, na + 1)[1:-1]
    pts = []
    pts += [(x, 0.0) for x in xs]                                        # layer 1, x ->
    pts += [(L + r * np.sin(a), r - r * np.cos(a)) for a in th]         # fold at x = L
    pts += [(x, 2 * r) for x in xs[::-1]]                                # layer 2, <- x
    pts += [(-r * np.sin(a), 3 * r - r * np.cos(a)) for a in th]        # fold at x = 0
    pts += [(x, 4 * r) for x in xs]                                      # layer 3, x ->
    prof = np.array(pts)
    ys = np.linspace(0.0, W, int(round(W / du)) + 1)
    nu, nv = prof.shape[0], ys.shape[0]
    verts = np.zeros((nu * nv, 3))
    verts[:, 0] = np.repeat(prof[:, 0], nv)
    verts[:, 2] = np.repeat(prof[:, 1], nv)
    verts[:, 1] = np.tile(ys, nu)
    i, j = np.meshgrid(np.arange(nu - 1), np.arange(nv - 1), indexing="ij")
    a = (i * nv + j).ravel()
    b, c, d = a + nv, a + 1, a + nv + 1
    tris = np.concatenate([np.stack([a, b, c], 1), np.stack([c, b, d], 1)]).astype(np.int32)
    return Component(verts, tris, mesh_area(verts, tris))


def test_folded_sheet_morph_reads_small_where_samples_read_large():
    f, l = _z_fold(2.0), _z_fold(3.0)
    node = Component(0.5 * (f.vertices + l.vertices), f.triangles, 0.0)
    comps = [f, node, l]
    clouds, h = _clouds(comps, seed=10, dense=2048)
    plan = transport_plan(clouds[0], clouds[2])
    surfaces = dv.Surfaces(comps)
    motion = dv.window_motion(surfaces[0], surfaces[2], clouds[0], clouds[2], plan, radius=dv.default_radius(h))
    d = dv.surface_deviation(surfaces, 1, 0, 2, motion, 0.5)
    cloud = hausdorff(clouds[1], interpolate(clouds[0], clouds[2], plan, 0.5))
    print(f"\nZ-fold morph: surface {d.value:.4f}, samples {cloud:.3f} (h = {h:.3f})")
    assert d.value < 0.3
    assert cloud > 3 * d.value and cloud > 0.6


def test_early_reject_decides_like_the_full_computation(spheres):
    comps, clouds, surfaces, plan, motion, h = spheres
    for o, t in ((1, 0.5), (1, 0.3), (0, 0.6), (2, 0.2)):
        full = dv.surface_deviation(surfaces, o, 0, 2, motion, t)
        assert full.exact
        for bound in (0.0, 0.5 * full.value, full.value * (1 - 1e-9), full.value, 2 * full.value + 1e-3):
            got = dv.surface_deviation(surfaces, o, 0, 2, motion, t, bound=bound)
            assert (got.value > bound) == (full.value > bound)
            if got.exact:
                assert got.value == full.value
            else:
                assert bound < got.value <= full.value


def test_probes_move_their_vertices_like_the_motion_and_bound_the_deviation(spheres):
    """Each probe of :data:`PROBE_STRIDES` sends its vertices exactly where the full motion does (so its
    points are advected vertices), the coarse probe's vertices are among the fine one's, and every
    probe's bound is at most the deviation, the coarse one's at most the fine one's."""
    comps, clouds, surfaces, plan, motion, h = spheres
    assert dv.PROBE_STRIDES[-1] == dv.PROBE_STRIDE and dv.PROBE_STRIDES[0] % dv.PROBE_STRIDE == 0
    cm = dv.cloud_motion(surfaces[0], surfaces[2], clouds[0], clouds[2], plan, radius=dv.default_radius(h))
    for forward, src, targets, bend in ((True, surfaces[0], motion.targets_f, motion.bend_f),
                                        (False, surfaces[2], motion.targets_l, motion.bend_l)):
        at = {tuple(v): i for i, v in enumerate(src.vertices)}
        probes = [dv.window_probe(cm, forward=forward, stride=s) for s in dv.PROBE_STRIDES]
        rows = []
        for stride, probe in zip(dv.PROBE_STRIDES, probes):
            idx = np.array([at[tuple(v)] for v in probe.positions])
            assert idx.size > 0 and np.all(idx % stride == 0)
            assert np.array_equal(probe.targets, targets[idx]) and np.array_equal(probe.bend, bend[idx])
            rows.append(set(idx.tolist()))
        assert rows[0] <= rows[1] and len(rows[0]) < len(rows[1])
        for t in (0.3, 0.5, 0.7):
            full = dv.surface_deviation(surfaces, 1, 0, 2, motion, t).value
            coarse, fine = (dv.probe_bound(surfaces, 1, p, t) for p in probes)
            assert 0 < coarse <= fine <= full


def test_certify_decides_like_the_full_computation_and_bounds_it(spheres):
    """``certify``: the same decision against the bound; an inexact value within the bound is an upper bound."""
    comps, clouds, surfaces, plan, motion, h = spheres
    for o, t in ((1, 0.5), (1, 0.3), (0, 0.6), (2, 0.2), (1, 0.9)):
        full = dv.surface_deviation(surfaces, o, 0, 2, motion, t)
        for bound in (0.0, 0.5 * full.value, full.value, 1.5 * full.value + 1e-3, 3 * full.value + CELL):
            got = dv.surface_deviation(surfaces, o, 0, 2, motion, t, bound=bound, certify=True)
            assert (got.value > bound) == (full.value > bound), (o, t, bound)
            if got.exact:
                assert got.value == full.value
            elif got.value > bound:
                assert bound < got.value <= full.value
            else:
                assert full.value <= got.value <= bound


def test_cube_certificates_are_within_the_bound():
    """_Cubes.near: every certified point is within the bound of the set (brute force), most near ones are."""
    rng = np.random.default_rng(3)
    P = rng.normal(size=(3000, 3)) * [10.0, 10.0, 0.2]  # a noisy sheet
    Q = P[rng.choice(3000, 2000)] + rng.normal(scale=0.6, size=(2000, 3))
    from scipy.spatial import cKDTree

    d = cKDTree(P).query(Q)[0]
    for bound in (0.5, 1.0, 2.0, 4.0):
        for dense in (True, False):
            old = dv._DENSE_CUBES
            dv._DENSE_CUBES = old if dense else 0  # the sorted-codes path of large grids too
            try:
                near = dv._Cubes(P, bound).near(Q)
            finally:
                dv._DENSE_CUBES = old
            assert (d[near] <= bound).all()
            if bound >= 2.0:
                assert near.sum() > 0.5 * (d <= bound).sum()
    assert not dv._Cubes(P, 1.0).near(P + 1000.0).any()  # far away, outside the grid


def test_read_only_inputs_work():
    comp = _component(_field(), 12.0)
    other = _component(_field(), 14.0)
    ro = [Component(_readonly(c.vertices), _readonly(c.triangles), c.area) for c in (comp, other)]
    A = _readonly(sample_component(comp, 1500, seed=5))
    B = _readonly(sample_component(other, 2000, seed=6))
    plan = transport_plan(A, B)
    plan = type(plan)(_readonly(plan.rows), _readonly(plan.cols), _readonly(plan.mass), plan.cost, plan.n, plan.m)
    surfaces = dv.Surfaces(ro)
    motion = dv.window_motion(surfaces[0], surfaces[1], A, B, plan, radius=dv.default_radius(2.0))
    d = dv.surface_deviation(surfaces, 0, 0, 1, motion, 0.0)
    assert d.exact and d.value < 1e-6
    # tuples of arrays are accepted as meshes too
    motion2 = dv.window_motion((ro[0].vertices, ro[0].triangles), (ro[1].vertices, ro[1].triangles), A, B, plan,
                               radius=dv.default_radius(2.0))
    np.testing.assert_array_equal(motion.targets_f, motion2.targets_f)


def _fibonacci_sphere(n: int, r: float) -> np.ndarray:
    k = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * k / n)
    theta = np.pi * (1 + 5 ** 0.5) * k
    return r * np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], axis=1)


def test_point_clouds_use_the_full_cloud_as_surface():
    clouds_in = [_fibonacci_sphere(n, r) for n, r in ((8000, 20.0), (18000, 30.0), (32000, 40.0))]
    comps = [Component(c, np.zeros((0, 3), np.int32), 0.0) for c in clouds_in]
    surfaces = dv.Surfaces(comps)
    assert surfaces[0].is_cloud
    spacing = math.sqrt(4 * math.pi * 40.0 ** 2 / 32000)  # same density on all three
    A = sample_component(comps[0], 1024, seed=0)
    B = sample_component(comps[2], 4096, seed=0)
    h = math.sqrt(4 * math.pi * 40.0 ** 2 / 4096)
    motion = dv.window_motion(surfaces[0], surfaces[2], A, B, transport_plan(A, B), radius=dv.default_radius(h))
    d = dv.surface_deviation(surfaces, 1, 0, 2, motion, 0.5)
    print(f"\nsphere clouds: {d.value:.3f} = {d.value / spacing:.2f} input spacings")
    assert d.value < 2.0 * spacing
    # the ends are reproduced exactly: targets are points of the other cloud
    assert dv.surface_deviation(surfaces, 0, 0, 2, motion, 0.0).value == 0.0
    assert dv.surface_deviation(surfaces, 2, 0, 2, motion, 1.0).value == 0.0
    # and the early reject agrees
    assert not dv.surface_deviation(surfaces, 1, 0, 2, motion, 0.5, bound=0.5 * d.value).exact


def _brute_distances(points: np.ndarray, verts: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Distance from every point to the nearest of all triangles: every (point, triangle) pair, in float64."""
    out = np.empty(points.shape[0])
    for s in range(0, points.shape[0], 64):
        p = points[s:s + 64]
        k = np.repeat(np.arange(p.shape[0]), tris.shape[0])
        d = dv._point_triangle_distances(p[k], verts, dv._columns(np.tile(tris, (p.shape[0], 1))))
        out[s:s + 64] = d.reshape(p.shape[0], tris.shape[0]).min(axis=1)
    return out


def test_exact_deviation_is_the_brute_force_two_sided_vertex_hausdorff():
    """Against every (vertex, triangle) pair: the bounds, groups, cube certificates and float32 candidate
    selection that let surface_deviation skip most vertices never change the exact value."""
    n, cell = 20, 4.5
    ax = np.arange(n, dtype=np.float64) * cell - (n - 1) / 2.0 * cell
    x, y, z = np.meshgrid(ax, ax, ax, indexing="ij", sparse=True)
    sphere = np.sqrt(x ** 2 + y ** 2 + z ** 2).astype(np.float32)
    ellipsoid = np.sqrt((x / 1.25) ** 2 + y ** 2 + (z / 0.8) ** 2).astype(np.float32)

    def comp(field, iso):
        v, t = isosurface_mesh(Volume(field, spacing=(cell,) * 3), iso)
        return split_components(v, t)[0][0]

    comps = [comp(sphere, 16.0), comp(ellipsoid, 27.0), comp(sphere, 34.0)]
    clouds, h = _clouds(comps, dense=1500)
    surfaces = dv.Surfaces(comps)
    motion = dv.window_motion(surfaces[0], surfaces[2], clouds[0], clouds[2],
                              transport_plan(clouds[0], clouds[2]), radius=dv.default_radius(h))
    sf, so, sl = surfaces[0], surfaces[1], surfaces[2]
    for t in (0.2, 0.45, 0.7):
        pf, pl = motion.positions_f(sf.vertices, t), motion.positions_l(sl.vertices, t)
        to_o = _brute_distances(np.concatenate([pf, pl]), so.vertices, so.triangles).max()
        from_o = np.minimum(_brute_distances(so.vertices, pf, sf.triangles),
                            _brute_distances(so.vertices, pl, sl.triangles)).max()
        got = dv.surface_deviation(surfaces, 1, 0, 2, motion, t)
        assert got.exact
        assert got.value == pytest.approx(max(to_o, from_o), abs=1e-9), t


def test_normals_of_a_few_triangles_or_vertices_are_those_of_the_whole_tables(spheres):
    """Surface.unit_normals_of / vertex_normals_of compute only what a few queries touch: the same bits."""
    comps = spheres[0]
    rng = np.random.default_rng(3)
    lazy, full = dv.Surface(comps[1]), dv.Surface(comps[1])
    tri = rng.integers(0, lazy.triangles.shape[0], 500)
    idx = np.concatenate([rng.integers(0, lazy.vertices.shape[0], 300), [0, 0, 5]])
    got_t, got_v = lazy.unit_normals_of(tri), lazy.vertex_normals_of(idx)
    assert lazy._unormals is None and lazy._vnormals is None  # computed for those only
    assert np.array_equal(got_t, full.unit_normals[tri])
    assert np.array_equal(got_v, full.vertex_normals[idx])
    assert np.array_equal(dv._longest_edges(full.vertices, dv._columns(full.triangles)),
                          np.sqrt(np.max([dv._dot(full.vertices[full.triangles[:, j]] - full.vertices[full.triangles[:, i]],
                                                  full.vertices[full.triangles[:, j]] - full.vertices[full.triangles[:, i]])
                                          for i, j in ((0, 1), (1, 2), (2, 0))], axis=0)))


def test_short_axis_reductions_are_numpys_own():
    """The column-by-column helpers give the bits of numpy's own forms: axis= reductions, stable argsort,
    np.cross (face normals), the masked division (unit rows) and einsum (IDW blend)."""
    rng = np.random.default_rng(5)
    X = rng.normal(size=(1000, 3))
    X[7, 1] = np.nan
    assert np.array_equal(dv._col_min(X[:, [0, 2]]), X[:, [0, 2]].min(axis=0))
    assert np.array_equal(dv._col_max(X), X.max(axis=0), equal_nan=True)
    B = rng.random((1000, 4)) < 0.7
    assert np.array_equal(dv._rows_all(B), B.all(axis=1))
    X[3] = 0.0
    assert np.array_equal(dv._rows_any(X), X.any(axis=1))
    W = rng.random((1000, 4))
    assert np.array_equal(dv._rows_sum(W), W.sum(axis=1))
    assert all(c.flags.c_contiguous and np.array_equal(c, W[:, k]) for k, c in enumerate(dv._columns(W)))
    assert np.array_equal(dv._ranks(np.array([2, 0, 3, 1])), [0, 1, 0, 1, 2, 0])
    keys = rng.integers(0, 50, 2000)
    assert np.array_equal(dv._stable_order(keys, 60), np.argsort(keys, kind="stable"))
    T = rng.integers(0, 1000, (700, 3))
    want = np.cross(X[T[:, 1]] - X[T[:, 0]], X[T[:, 2]] - X[T[:, 0]])
    assert np.array_equal(dv._face_normals(X, T), want, equal_nan=True)
    assert np.array_equal(dv._face_normals(X, T, dv._columns(X), dv._columns(T)), want, equal_nan=True)
    want[:5] = 0.0  # zero rows stay zero, the others are divided by their length
    n = np.sqrt((want ** 2).sum(axis=1))
    ok = n > 0
    expect = np.zeros_like(want)
    expect[ok] = want[ok] / n[ok, None]
    assert np.array_equal(dv._unit(want), expect)
    for k in (1, 2, 4):
        dist = rng.random((500, k))
        dist[:40, 0] = 0.0  # on a cloud point: that point alone
        idx, disp = rng.integers(0, 60, (500, k)), rng.normal(size=(60, 3))
        with np.errstate(divide="ignore"):
            w = 1.0 / dist
        on = ~np.isfinite(w).all(axis=1)
        w[on] = (dist[on] == 0).astype(np.float64)
        w /= w.sum(axis=1, keepdims=True)
        assert np.array_equal(dv._idw_weights(dist, idx, disp), np.einsum("ij,ijk->ik", w, disp[idx]))


def test_ball_neighbours_and_median_are_brute_force():
    """ball_neighbours: every point closer than the radius, itself first; the smoothing is their median."""
    rng = np.random.default_rng(8)
    P = rng.normal(size=(400, 3)) * [5.0, 5.0, 0.3]
    P[0], P[1] = [0.25, 0.5, 0.0], [1.75, 0.5, 0.0]  # exactly the radius apart (dyadic): not "closer than"
    radius = 1.5
    nb = dv.ball_neighbours(P, radius)
    n = P.shape[0]
    assert nb.dtype == np.int32 and (nb[:, 0] == np.arange(n)).all()
    gap = np.sqrt(((P[:, None, :] - P[None, :, :]) ** 2).sum(axis=2))
    for i in range(n):
        got = nb[i][nb[i] < n]
        assert len(set(got.tolist())) == got.size and (nb[i][got.size:] == n).all()
        assert set(got.tolist()) == set(np.flatnonzero(gap[i] < radius).tolist())
    assert 1 not in nb[0]
    d = rng.normal(size=(n, 3))
    want = np.array([np.median(d[gap[i] < radius], axis=0) for i in range(n)])
    assert np.allclose(dv._median_smooth(P, d, radius, nb), want, rtol=0, atol=1e-12)
    assert np.array_equal(dv.ball_neighbours(P[:1], radius), [[0]])


def test_voxel_groups_are_the_cubes_with_the_vertex_nearest_the_centre():
    """Groups: one per occupied cube; its representative the nearest the centre, ties the lowest index."""
    rng = np.random.default_rng(11)
    V = rng.integers(-4, 5, (600, 3)) * 0.25 + rng.integers(0, 2, (600, 1)) * 0.125
    V = np.concatenate([V, V[:50]])  # duplicated vertices: equal distances, the lower index wins
    for side in (0.5, 1.0, 3.0):
        g = dv._voxel_groups(V, side)
        cube = [tuple(c) for c in np.floor(V / side).astype(int)]
        d2 = (((V / side - np.floor(V / side) - 0.5) ** 2)).sum(axis=1)
        want = {}
        for i, c in enumerate(cube):
            if c not in want or (d2[i], i) < (d2[want[c]], want[c]):
                want[c] = i
        assert np.array_equal(g.reps, sorted(want.values()))
        assert np.array_equal(np.sort(np.concatenate([g.reps, g.members])), np.arange(V.shape[0]))
        assert all(g.reps[g.rep_of[i]] == want[c] for i, c in enumerate(cube))


def test_rings_are_the_triangles_around_every_vertex_in_order():
    """Surface.rings: per vertex, the triangles that use it, in triangle order (a corner used twice: twice)."""
    rng = np.random.default_rng(12)
    T = rng.integers(0, 40, (300, 3))
    T[:5, 1] = T[:5, 0]  # degenerate triangles list their vertex once per corner
    s = dv.Surface((rng.normal(size=(45, 3)), T))
    indptr, ring = s.rings
    assert ring.dtype == np.int32 and indptr[-1] == T.size
    for v in range(45):
        want = [t for t in range(T.shape[0]) for c in T[t] if c == v]
        assert ring[indptr[v]:indptr[v + 1]].tolist() == want
