"""pcsel among its neighbours: Open3D geometry in and out, analytic and higher-order surfaces (issue 16).

- Open3D ``TriangleMesh`` / ``PointCloud`` (legacy and ``open3d.t``) are levels, mixed with numpy,
  converted at the boundary: the same data as numpy gives the same cache keys and a bit-identical
  selection; broken geometry is one ``InputError`` naming the level.
- ``Selection.mesh`` / ``cloud`` / ``representative_meshes`` give Open3D geometry, fresh from
  ``select`` and loaded from a results folder.
- ``pcsel.surfaces``: parametric, implicit and Bézier surfaces, and user objects with only
  ``area`` and ``sample``, are levels; areas against closed forms and independent quadrature.
"""

from __future__ import annotations

import json

import numpy as np
import open3d as o3d
import pytest

import pcsel
from pcsel.cache import Reuse
from pcsel.errors import InputError, ParameterError
from pcsel.inputs import resolve_input
from pcsel.surfaces import BezierPatch, BezierTriangle, Implicit, Parametric

FAST = dict(coarse_points=32, dense_points=128, jobs=1)


def _spheres(count=4, resolution=8):
    out = []
    for k in range(count):
        m = o3d.geometry.TriangleMesh.create_sphere(radius=1.0 + 0.15 * k, resolution=resolution)
        m.translate((0.05 * k, 0.0, 0.0))
        out.append(m)
    return out


def _numpy(mesh, vdtype=np.float64):
    return (np.asarray(mesh.vertices).astype(vdtype), np.asarray(mesh.triangles).astype(np.int64))


def _tensor(mesh, dtype=o3d.core.float64):
    t = o3d.t.geometry.TriangleMesh.from_legacy(mesh, vertex_dtype=dtype)
    return t


def _same_selection(a, b):
    assert json.dumps(a.to_dict(), sort_keys=True) == json.dumps(b.to_dict(), sort_keys=True)
    assert a.dense.keys() == b.dense.keys()
    for n in a.dense:
        assert np.array_equal(a.dense[n], b.dense[n]) and np.array_equal(a.coarse[n], b.coarse[n])
        assert np.array_equal(a.surfaces[n].vertices, b.surfaces[n].vertices)
        assert np.array_equal(a.surfaces[n].triangles, b.surfaces[n].triangles)


def _sphere(r, resolution=24):
    return Parametric(lambda u, v: np.stack([r * np.cos(u) * np.sin(v), r * np.sin(u) * np.sin(v),
                                             r * np.cos(v)], axis=-1),
                      u=(0, 2 * np.pi), v=(0, np.pi), resolution=resolution)


# ----------------------------------------------------------------------------- Open3D in

def test_open3d_meshes_legacy_and_tensor_mixed_with_numpy_are_bit_identical_to_numpy(tmp_path):
    meshes = _spheres()
    numpy_levels = [_numpy(m) for m in meshes]
    mixed = [meshes[0], numpy_levels[1], _tensor(meshes[2]), [meshes[3]]]
    # the same content, the same cache keys
    assert resolve_input(mixed).fingerprints() == resolve_input(numpy_levels[:3] + [numpy_levels[3:]]).fingerprints()
    reuse = Reuse()
    a = pcsel.select(numpy_levels[:3] + [numpy_levels[3:]], epsilon=0.05, cache=tmp_path / "cache", **FAST)
    b = pcsel.select(mixed, epsilon=0.05, cache=tmp_path / "cache", reuse=reuse, **FAST)
    assert reuse.reused["levels"] == 4 and reuse.computed["levels"] == 0
    _same_selection(a, b)
    c = pcsel.select(mixed, epsilon=0.05, **FAST)  # no cache: computed, still the same
    _same_selection(a, c)
    # a float32 tensor mesh is its float32 numpy copy
    t32 = [_tensor(m, o3d.core.float32) for m in meshes]
    assert resolve_input(t32).fingerprints() == resolve_input([_numpy(m, np.float32) for m in meshes]).fingerprints()


def test_open3d_point_clouds_legacy_and_tensor_mixed_with_numpy():
    rng = np.random.default_rng(3)
    clouds = [rng.normal(size=(80, 3)) * (1 + 0.1 * k) for k in range(3)]
    legacy = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(clouds[0]))
    tensor = o3d.t.geometry.PointCloud(o3d.core.Tensor(clouds[1]))
    mixed = [legacy, tensor, clouds[2]]
    assert resolve_input(mixed).fingerprints() == resolve_input(clouds).fingerprints()
    _same_selection(pcsel.select(clouds, epsilon=0.3, **FAST), pcsel.select(mixed, epsilon=0.3, **FAST))


def test_open3d_geometry_is_validated_like_files_naming_the_level():
    good = o3d.geometry.TriangleMesh.create_sphere(1.0, 6)
    some_nan = o3d.geometry.TriangleMesh(good)
    np.asarray(some_nan.vertices)[3] = np.nan
    sel = pcsel.select([good, some_nan], epsilon=0.5, **FAST)  # as numpy and files: dropped and noted
    assert any(n.startswith("<level 1>: 1 of") and "NaN/inf coordinates dropped" in n for n in sel.notes)
    all_nan = o3d.geometry.TriangleMesh(good)
    np.asarray(all_nan.vertices)[:] = np.nan
    bad_index = o3d.geometry.TriangleMesh(good)
    np.asarray(bad_index.triangles)[0, 0] = 999
    cases = [
        (all_nan, "<level 1>: every triangle has a vertex with NaN"),
        (bad_index, "<level 1>: a triangle refers to vertex 999"),
        (o3d.geometry.TriangleMesh(), "<level 1>: the Open3D TriangleMesh is empty"),
        (o3d.geometry.PointCloud(), "<level 1>: the Open3D PointCloud is empty"),
        (o3d.t.geometry.TriangleMesh(), "<level 1>: the Open3D t.geometry.TriangleMesh is empty"),
        (o3d.t.geometry.PointCloud(), "<level 1>: the Open3D t.geometry.PointCloud is empty"),
        (o3d.geometry.LineSet(), "<level 1>: an Open3D LineSet is not a level"),
    ]
    for geometry, message in cases:
        with pytest.raises(InputError) as err:
            pcsel.select([good, geometry], epsilon=0.5, **FAST)
        assert str(err.value).startswith(message) and "\n" not in str(err.value), str(err.value)


# ----------------------------------------------------------------------------- Open3D out

def test_open3d_out_fresh_and_loaded(tmp_path):
    sel = pcsel.select(_spheres(3), epsilon=0.05, **FAST)
    loaded = pcsel.Selection.load(sel.save(tmp_path / "res"))
    for s in (sel, loaded):
        node = s.representatives[-1]
        mesh = s.mesh(node)
        assert isinstance(mesh, o3d.geometry.TriangleMesh)
        assert np.array_equal(np.asarray(mesh.vertices), s.surfaces[node].vertices.astype(np.float64))
        assert np.array_equal(np.asarray(mesh.triangles), s.surfaces[node].triangles)
        for stage, store in (("dense", s.dense), ("coarse", s.coarse)):
            pcd = s.cloud(node, stage=stage)
            assert isinstance(pcd, o3d.geometry.PointCloud) and np.array_equal(np.asarray(pcd.points), store[node])
        assert len(np.asarray(s.cloud(node, stage="vertices").points)) == s.surfaces[node].vertices.shape[0]
        reps = s.representative_meshes()
        assert [len(m.triangles) for m in reps] == [s.surfaces[n].triangles.shape[0] for n in s.representatives]
        np.asarray(mesh.vertices)[:] = 0.0  # a copy: the selection is untouched
        assert s.surfaces[node].vertices.any()
    with pytest.raises(ParameterError, match="'node' parameter of Selection.mesh"):
        sel.mesh((7, 0))
    with pytest.raises(ParameterError, match="'stage' parameter of Selection.cloud"):
        sel.cloud(sel.representatives[0], stage="fine")
    clouds = pcsel.select([np.random.default_rng(k).random((40, 3)) for k in range(2)], epsilon=1, **FAST)
    with pytest.raises(InputError, match="point cloud .* has no mesh"):
        clouds.mesh((0, 0))
    assert len(clouds.cloud((0, 0), stage="vertices").points) == 40


# ----------------------------------------------------------------------------- analytic surfaces

def test_parametric_sphere_family_areas_and_its_tessellation_as_meshes():
    radii = [1.0, 1.2, 1.4, 1.6, 1.8]
    spheres = [_sphere(r) for r in radii]
    for s, r in zip(spheres, radii):
        assert s.area == pytest.approx(4 * np.pi * r * r, rel=1e-8)
    sel = pcsel.select(spheres, epsilon=0.05, **FAST)
    assert [c.area for c in sel.components] == pytest.approx([4 * np.pi * r * r for r in radii], rel=5e-3)
    meshes = pcsel.select([s.tessellate() for s in spheres], epsilon=0.05, **FAST)
    assert sel.representatives == meshes.representatives == [(0, 0), (4, 0)]
    # the tessellation is welded: closed, manifold
    mesh = sel.mesh((2, 0))
    assert mesh.is_watertight() and mesh.is_vertex_manifold()
    # samples lie on the exact surface, bit-identical for a seed
    pts = spheres[2].sample(200, seed=5)
    assert pts.shape == (200, 3) and np.abs(np.linalg.norm(pts, axis=1) - 1.4).max() < 1e-12
    assert np.array_equal(pts, spheres[2].sample(200, seed=5))
    # fingerprinted by the tessellated arrays: another function object with the same surface, the same key
    again = [_sphere(r) for r in radii]
    assert resolve_input(again).fingerprints() == resolve_input(spheres).fingerprints()
    assert resolve_input([_sphere(1.0, 12)]).fingerprints() != resolve_input([_sphere(1.0)]).fingerprints()


def _bilinear(grid):
    """The bilinear map of a 2x2 control grid, as a plain Parametric (central differences)."""
    g = np.asarray(grid, float)

    def f(u, v):
        u, v = u[..., None], v[..., None]
        return (1 - u) * (1 - v) * g[0, 0] + u * (1 - v) * g[1, 0] + (1 - u) * v * g[0, 1] + u * v * g[1, 1]
    return Parametric(f)


def test_bezier_patch_areas_against_independent_quadrature():
    # degree (1, 1) flat quadrilateral (0,0) (3,0) (4,3) (0,2): shoelace area 8.5
    quad = [[[0, 0, 0], [0, 2, 0]], [[3, 0, 0], [4, 3, 0]]]
    assert BezierPatch(quad).area == pytest.approx(8.5, rel=1e-12)
    assert BezierPatch(quad).area == pytest.approx(_bilinear(quad).area, rel=1e-9)
    # a saddle (hyperbolic paraboloid): exact derivatives against central differences of the same map
    saddle = [[[0, 0, 0], [0, 1, 1]], [[1, 0, 1], [1, 1, 0]]]
    assert BezierPatch(saddle).area == pytest.approx(_bilinear(saddle).area, rel=1e-9)
    # a curved bicubic patch against its fine tessellation
    rng = np.random.default_rng(7)
    grid = np.stack([*np.meshgrid(np.linspace(0, 3, 4), np.linspace(0, 3, 4), indexing="ij"), np.zeros((4, 4))], -1)
    grid[..., 2] = rng.normal(scale=0.6, size=(4, 4))
    patch = BezierPatch(grid)
    v, t = patch.tessellate(256)
    fine = 0.5 * np.linalg.norm(np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]]), axis=1).sum()
    assert patch.area == pytest.approx(fine, rel=2e-5) and patch.area > 9.0
    # it is a Parametric on [0, 1]^2: corners interpolate the corner control points
    assert isinstance(patch, Parametric)
    assert np.allclose(patch.points([0, 1, 0, 1], [0, 0, 1, 1]), grid[[0, -1, 0, -1], [0, 0, -1, -1]])
    # triangular patches: flat of degree 1 and 2 (area of the triangle), curved against a fine tessellation
    corners = np.array([[2.0, 0, 0], [0, 1.5, 0], [0, 0, 0]])
    assert BezierTriangle(corners, 1).area == pytest.approx(1.5, rel=1e-12)
    mid = {(2, 0, 0): corners[0], (0, 2, 0): corners[1], (0, 0, 2): corners[2],
           (1, 1, 0): (corners[0] + corners[1]) / 2, (1, 0, 1): (corners[0] + corners[2]) / 2,
           (0, 1, 1): (corners[1] + corners[2]) / 2}
    assert BezierTriangle(mid, 2).area == pytest.approx(1.5, rel=1e-12)
    bump = dict(mid)
    bump[(1, 1, 0)] = bump[(1, 1, 0)] + [0, 0, 0.8]
    curved = BezierTriangle(bump)
    v, t = curved.tessellate(256)
    fine = 0.5 * np.linalg.norm(np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]]), axis=1).sum()
    assert curved.area == pytest.approx(fine, rel=2e-5) and curved.area > 1.6
    with pytest.raises(ParameterError, match="degree"):
        BezierTriangle(corners, 2)
    with pytest.raises(ParameterError, match="control_grid"):
        BezierPatch(np.zeros((1, 3, 3)))


def test_implicit_surfaces_areas_components_and_empty_levels():
    def ball(c):
        return lambda x: np.linalg.norm(x - c, axis=1)
    sphere = Implicit(ball(np.zeros(3)), ((-1.5, 1.5),) * 3, level=1.0, resolution=40)
    assert sphere.area == pytest.approx(4 * np.pi, rel=5e-3)
    pts = sphere.sample(300, seed=1)
    assert pts.shape == (300, 3) and np.abs(np.linalg.norm(pts, axis=1) - 1).max() < 1e-6
    two = Implicit(lambda x: np.minimum(ball(np.array([-1.5, 0, 0]))(x), ball(np.array([1.5, 0, 0]))(x)),
                   ((-3, 3), (-1.5, 1.5), (-1.5, 1.5)), level=1.0, resolution=48)
    nothing = Implicit(ball(np.zeros(3)), ((-1.5, 1.5),) * 3, level=5.0, resolution=16)
    sel = pcsel.select([sphere, two, nothing, [sphere, _sphere(0.5)]], epsilon=0.1, **FAST)
    assert [lv["components"] for lv in sel.levels] == [1, 2, 0, 2]
    assert any(n.startswith("<level 2>") and "no surface inside its bounds" in n for n in sel.notes)


def test_user_surface_with_only_area_and_sample():
    class Ball:
        """A sphere brought by the user: an area and a sampler, nothing else."""

        def __init__(self, r):
            self.r = r
            self.area = 4 * np.pi * r * r

        def sample(self, n, seed):
            x = np.random.default_rng(seed).normal(size=(n, 3))
            return self.r * x / np.linalg.norm(x, axis=1, keepdims=True)

    sel = pcsel.select([Ball(1.0), Ball(1.1), Ball(1.2)], epsilon=0.5, **FAST)
    assert [c.area for c in sel.components] == pytest.approx([4 * np.pi * r * r for r in (1.0, 1.1, 1.2)])
    assert [sel.surfaces[c.node].is_cloud for c in sel.components] == [True] * 3
    assert sel.surfaces[(2, 0)].vertices.shape[0] == pcsel.surfaces.CLOUD_POINTS
    assert any("point clouds" in n for n in sel.notes)  # point-to-point deviation, said so
    assert resolve_input([Ball(1.0)]).fingerprints() == resolve_input([Ball(1.0)]).fingerprints()

    class Broken(Ball):
        def sample(self, n, seed):
            return np.zeros((n, 2))

    with pytest.raises(InputError, match=r"<level 1>: the surface's sample\(\d+, seed\) must return an \(n, 3\)"):
        pcsel.select([Ball(1.0), Broken(1.0)], epsilon=0.5, **FAST)
    with pytest.raises(InputError, match=r"<level 1>: the surface's area failed \(ParameterError: .* f must map"):
        pcsel.select([Ball(1.0), Parametric(lambda u, v: u)], epsilon=0.5, **FAST)

    def broken(u, v):
        raise RuntimeError("no such surface")

    with pytest.raises(InputError, match=r"<level 1>: the surface's area failed \(RuntimeError: no such surface"):
        pcsel.select([Ball(1.0), [Parametric(broken)]], epsilon=0.5, **FAST)
