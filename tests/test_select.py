"""End to end: pcsel.select on volumes, files, time series and surface folders."""

from __future__ import annotations

import json

import numpy as np
import open3d as o3d
import pytest
import zarr

import pcsel
from pcsel.io import write_ply

from .conftest import sphere_field

SPHERE_ISO = list(np.linspace(3.0, 13.0, 8))
FAST = dict(coarse_points=64, dense_points=1024)


def test_linearly_growing_sphere_selects_only_its_ends():
    sel = pcsel.select(sphere_field(32), epsilon=2.0, isovalues=SPHERE_ISO, **FAST)
    assert len(sel.paths) == 1 and len(sel.paths[0]) == 8
    assert sel.representatives == [(0, 0), (7, 0)]
    assert sel.segments[0].max_deviation <= 2.0
    assert all(c.area == pytest.approx(4 * np.pi * r * r, rel=0.04)  # chordal error ~1/r^2
               for c, r in zip(sel.components, SPHERE_ISO))


def test_tiny_epsilon_keeps_everything_and_says_why():
    """The samples deviation's floor is the sample spacing: below it everything is kept, with a note."""
    sel = pcsel.select(sphere_field(32), epsilon=0.2, isovalues=SPHERE_ISO, deviation="samples", **FAST)
    assert len(sel.representatives) == 8
    assert any("resolution" in n for n in sel.notes)


def test_sweep_levels_are_strictly_inside_the_range():
    f = sphere_field(16)
    sel = pcsel.select(f, epsilon=3, levels=4, **FAST)
    lo, hi = float(f.min()), float(f.max())
    assert [lv["value"] for lv in sel.levels] == pytest.approx(
        [lo + (i + 1) * (hi - lo) / 5 for i in range(4)])
    sel = pcsel.select(f, epsilon=3, levels=3, value_range=(2, 6), **FAST)
    assert [lv["value"] for lv in sel.levels] == pytest.approx([3, 4, 5])


def test_deterministic_for_a_seed(tmp_path):
    a = pcsel.select(_three_gaussians(), epsilon=2, levels=8, coarse_points=64, dense_points=256)
    b = pcsel.select(_three_gaussians(), epsilon=2, levels=8, coarse_points=64, dense_points=256)
    assert a.to_dict() == b.to_dict()
    for node in a.dense:
        assert np.array_equal(a.dense[node], b.dense[node])
    c = pcsel.select(_three_gaussians(), epsilon=2, levels=8, coarse_points=64, dense_points=256, seed=1)
    assert not all(np.array_equal(a.dense[n], c.dense[n]) for n in a.dense)


def _three_gaussians(n=32):
    ax = np.arange(n, dtype=float)
    x, y, z = np.meshgrid(ax, ax, ax, indexing="ij")
    f = np.zeros_like(x)
    for (cx, cy, cz), amp in (((9, 11, 16), 1.0), ((22, 11, 16), 0.8), ((16, 22, 16), 0.6)):
        f += amp * np.exp(-((x - cx) ** 2 + (y - cy) ** 2 + (z - cz) ** 2) / (2 * 3.5**2))
    return f


def test_three_gaussians_give_several_paths_and_merge():
    sel = pcsel.select(_three_gaussians(), epsilon=2, levels=10, coarse_points=64, dense_points=256)
    counts = [lv["components"] for lv in sel.levels]
    assert max(counts) == 3 and counts[0] == 1  # low isovalue: one merged surface
    assert len(sel.paths) >= 3
    # every path end is a representative
    reps = set(sel.representatives)
    assert all(p[0] in reps and p[-1] in reps for p in sel.paths)


def test_results_folder_round_trip(tmp_path):
    sel = pcsel.select(sphere_field(24), epsilon=2.0, isovalues=[3, 5, 7, 9], **FAST)
    out = sel.save(tmp_path / "res")
    doc = json.loads((out / "selection.json").read_text())
    assert {"pcsel_version", "parameters", "levels", "components", "edges", "paths", "segments",
            "representatives"} <= set(doc)
    assert doc["representatives"] == [list(n) for n in sel.representatives]
    assert doc["edges"][0]["from"] == [0, 0] and doc["edges"][0]["to"] == [1, 0]
    assert doc["levels"][2]["value"] == 7 and doc["levels"][2]["source"] == "isovalue 7"
    # representative meshes
    files = sorted(p.name for p in (out / "representatives").iterdir())
    assert files == [f"level{lv:03d}_component{c:03d}.ply" for lv, c in sel.representatives]
    mesh = o3d.io.read_triangle_mesh(str(out / "representatives" / files[0]))
    assert len(mesh.triangles) == sel.surfaces[sel.representatives[0]].triangles.shape[0]
    # clouds used, re-checkable
    g = zarr.open_group(str(out / "clouds.zarr"), mode="r")
    off = g["dense"]["offsets"][...]
    k = [c.node for c in sel.components].index((1, 0))
    assert np.array_equal(g["dense"]["data"][off[k]:off[k + 1]], sel.dense[(1, 0)])
    back = pcsel.Selection.load(out)
    assert back.to_dict() == sel.to_dict()
    assert np.array_equal(back.surfaces[(2, 0)].triangles, sel.surfaces[(2, 0)].triangles)
    with pytest.raises(pcsel.InputError, match="exists"):
        sel.save(out)
    sel.save(out, overwrite=True)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp leftovers


@pytest.mark.parametrize("chunk", [1, 7, 1 << 18])
def test_ragged_arrays_are_written_chunk_by_chunk(tmp_path, monkeypatch, chunk):
    """Stored clouds/meshes equal the inputs whatever the chunking (items spanning
    chunks, empty items), and no write holds more than one chunk."""
    from pcsel import selection

    monkeypatch.setattr(selection, "RAGGED_CHUNK", chunk)
    rng = np.random.default_rng(4)
    nodes = [(0, 0), (0, 1), (1, 0), (2, 0)]
    pts = [rng.normal(size=(k, 3)) for k in (10, 0, 23, 5)]
    tri = [rng.integers(0, 9, size=(k, 3)).astype(np.int32) for k in (4, 0, 11, 1)]
    writes = []
    real = np.concatenate

    def spy(arrays, *a, **kw):
        out = real(arrays, *a, **kw)
        writes.append(out.shape[0])
        return out

    monkeypatch.setattr(selection.np, "concatenate", spy)
    selection._write_ragged(tmp_path / "r.zarr", nodes, {"points": pts, "triangles": tri})
    monkeypatch.setattr(selection.np, "concatenate", real)
    assert max(writes) <= max(chunk, len(nodes) + 1)  # data chunks, or the offsets
    back = selection._read_ragged(tmp_path / "r.zarr", nodes)
    for k, n in enumerate(nodes):
        assert np.array_equal(back["points"][n], pts[k])
        assert np.array_equal(back["triangles"][n], tri[k])
        assert back["triangles"][n].dtype == np.int32


def test_raw_file_x_fastest_with_spacing(tmp_path):
    f = sphere_field(20)
    f = f[:, :, :16]  # [z, y, x] with x = 16
    path = tmp_path / "vol.raw"
    f.astype("<f4").tofile(path)
    vol = pcsel.read_volume(path, shape="16,20,20", dtype="float32", spacing="2,1,1")
    assert vol.data.shape == (20, 20, 16) and vol.spacing == (1.0, 1.0, 2.0)
    sel = pcsel.select(path, shape=(16, 20, 20), dtype="float32", spacing=(2, 1, 1),
                       isovalues=[4, 6], epsilon=3, **FAST)
    ext = np.ptp(sel.surfaces[(1, 0)].vertices, axis=0)  # (x, y, z): x stretched by 2
    assert ext == pytest.approx([24, 12, 12], rel=0.05)
    assert sel.parameters["epsilon_unit"] == 1.0
    with pytest.raises(pcsel.InputError, match="bytes"):
        pcsel.read_volume(path, shape="16,20,21", dtype="float32")


def test_npy_npz_and_zarr_volumes(tmp_path):
    f = sphere_field(16)
    np.save(tmp_path / "v.npy", f)
    np.savez(tmp_path / "v.npz", f)
    zarr.save_array(str(tmp_path / "v.zarr"), f)
    sels = [pcsel.select(tmp_path / name, isovalues=[4, 6], epsilon=3, spacing=(0.5, 0.5, 0.5), **FAST)
            for name in ("v.npy", "v.npz", "v.zarr")]
    assert all(s.to_dict()["components"] == sels[0].to_dict()["components"] for s in sels)
    assert sels[0].parameters["epsilon_unit"] == 0.5
    assert sels[0].components[1].area == pytest.approx(4 * np.pi * 3**2, rel=0.03)


def test_time_series_folder(tmp_path):
    for t in range(4):
        np.save(tmp_path / f"frame_{t * 10}.npy", sphere_field(24, center=8.0 + t))
    sel = pcsel.select(tmp_path, isovalue=4.0, epsilon=2.5, **FAST)
    assert [lv["value"] for lv in sel.levels] == [0, 10, 20, 30]
    assert sel.parameters["kind"] == "time-series"
    assert len(sel.paths) == 1
    # a translating sphere is exactly a linear interpolation
    assert sel.representatives == [(0, 0), (3, 0)]
    with pytest.raises(pcsel.ParameterError, match="isovalue"):
        pcsel.select(tmp_path, epsilon=1)


def _sphere_mesh(r, c):
    m = o3d.geometry.TriangleMesh.create_sphere(radius=r, resolution=20)
    return np.asarray(m.vertices) + c, np.asarray(m.triangles)


def test_surface_folder_with_subfolders_and_flat(tmp_path):
    root = tmp_path / "levels"
    for i, r in enumerate([1.0, 1.5, 2.0, 2.5]):
        d = root / f"t{i}"
        d.mkdir(parents=True)
        v, t = _sphere_mesh(r, (0, 0, 0))
        v2, t2 = _sphere_mesh(0.5, (10, 0, 0))
        write_ply(d / "a.ply", np.concatenate([v, v2]), np.concatenate([t, t2 + len(v)]))
    sel = pcsel.select(root, epsilon=0.3, coarse_points=64, dense_points=512)
    assert [lv["components"] for lv in sel.levels] == [2, 2, 2, 2]
    assert len(sel.paths) == 2 and all(len(p) == 4 for p in sel.paths)
    assert sel.parameters["epsilon_unit"] == 1.0
    assert (0, 0) in sel.representatives and (3, 0) in sel.representatives
    flat = tmp_path / "flat"
    flat.mkdir()
    rng = np.random.default_rng(0)
    for i in range(3):
        u = rng.normal(size=(300, 3))
        np.savetxt(flat / f"cloud{i}.xyz", u / np.linalg.norm(u, axis=1, keepdims=True) * (1 + i))
    sel = pcsel.select(flat, epsilon=0.5, coarse_points=64, dense_points=300)
    assert [lv["source"].endswith(f"cloud{i}.xyz") for i, lv in enumerate(sel.levels)] == [True] * 3
    assert all(c.area == 0 for c in sel.components)


def test_in_memory_levels_and_vertices_sampling():
    rng = np.random.default_rng(0)
    u = rng.normal(size=(200, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    levels = [u * r for r in (1, 2, 3, 4)]
    # the samples deviation: the plan between scaled copies pairs each point with its own copy
    sel = pcsel.select(levels, epsilon=1e-6, sampling="vertices", deviation="samples")
    assert sel.representatives == [(0, 0), (3, 0)]
    assert all(np.array_equal(sel.dense[(i, 0)], levels[i]) for i in range(4))


def test_integer_measure_and_split_refinement_run():
    a = pcsel.select(sphere_field(24), epsilon=2.0, isovalues=SPHERE_ISO[:5], measure="integer",
                     refinement="split", **FAST)
    assert a.parameters["measure"] == "integer" and a.parameters["refinement"] == "split"
    assert a.representatives[0] == (0, 0) and a.representatives[-1] == (4, 0)


@pytest.mark.parametrize("kw,match", [
    (dict(epsilon=0), "'epsilon'"), (dict(epsilon=float("nan")), "'epsilon'"),
    (dict(epsilon=1, levels=0), "'levels'"), (dict(epsilon=1, dense_points=0), "'dense_points'"),
    (dict(epsilon=1, refinement="best"), "'refinement'"), (dict(epsilon=1, measure="x"), "'measure'"),
    (dict(epsilon=1, isovalues=[1, 1]), "'isovalues'"),
])
def test_bad_parameters_name_the_parameter(kw, match):
    with pytest.raises(pcsel.ParameterError, match=match):
        pcsel.select(sphere_field(12), **kw)


def test_built_in_time_series_with_cache(tmp_path):
    """A data-set name that is a time series (5jets) is fingerprinted like in-memory volumes."""
    kw = dict(epsilon=3, coarse_points=32, dense_points=64, cache=tmp_path / "c", jobs=1)
    a = pcsel.select("5jets", **kw)
    assert a.parameters["kind"] == "time-series" and len(a.levels) == 21
    reuse = pcsel.pipeline.Reuse()
    b = pcsel.select("5jets", reuse=reuse, **kw)
    assert b.to_dict() == a.to_dict()
    assert reuse.computed["levels"] == 0 and reuse.reused["levels"] == 21
