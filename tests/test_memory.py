"""The memory design: levels are streamed, meshes kept compact, the volume shared with workers.

Small and untimed: each test fails if a stage goes back to holding every
level's meshes in memory, to float64 / int64 meshes, or to a copy of the
volume per worker call. (Peak RSS at 512^3 is measured by
``benchmarks/bench_e2e.py``, not here.)
"""

from __future__ import annotations

import json
import mmap
import os
import weakref

import numpy as np
import pytest

import pcsel
from pcsel import executor, inputs, isosurface, pipeline, stages
from pcsel.components import split_components
from pcsel.isosurface import Volume, extract_isosurface, isosurface_mesh
from pcsel.level import MeshSpill, SpilledLevel

from .conftest import sphere_field

KW = dict(levels=6, coarse_points=32, dense_points=128, jobs=1)


def _field(n: int = 28) -> np.ndarray:
    """Two blobs: levels with one and with two components."""
    ax = np.arange(n, dtype=np.float32)
    x, y, z = np.meshgrid(ax, ax, ax, indexing="ij")
    a = np.exp(-((x - 9) ** 2 + (y - 13) ** 2 + (z - 13) ** 2) / 30.0)
    b = np.exp(-((x - 19) ** 2 + (y - 14) ** 2 + (z - 13) ** 2) / 20.0)
    return (a + 0.8 * b).astype(np.float32)


def _base_is_mmap(a: np.ndarray) -> bool:
    while isinstance(a, (np.ndarray, memoryview)):
        a = a.base if isinstance(a, np.ndarray) else a.obj
    return isinstance(a, mmap.mmap)


def test_meshes_are_compact_and_give_the_float64_results():
    verts, tris = isosurface_mesh(Volume(sphere_field(24)), 7.0)
    assert verts.dtype == np.float32 and tris.dtype == np.int32
    comps, _ = split_components(verts, tris)
    assert comps[0].vertices.dtype == np.float32 and comps[0].triangles.dtype == np.int32
    wide, _ = split_components(verts.astype(np.float64), tris.astype(np.int64))
    assert [c.area for c in comps] == [c.area for c in wide]
    assert all(np.array_equal(a.centroid, b.centroid) and np.array_equal(a.vertices, b.vertices)
               for a, b in zip(comps, wide))
    # the public extraction keeps its float64 contract; a shifted origin is not float32-exact
    assert extract_isosurface(Volume(sphere_field(24)), 7.0)[0].dtype == np.float64
    shifted, _ = isosurface_mesh(Volume(sphere_field(24), origin=(0.1, 0.0, 0.0)), 7.0)
    assert shifted.dtype == np.float64


def test_levels_are_streamed_to_the_mesh_file_one_at_a_time(monkeypatch):
    """When a level is built, no earlier level's meshes are still in memory."""
    made: list[list] = []  # weak references to the arrays each level's split produced
    alive_at_build: list[int] = []
    real = inputs.split_components

    def spy(verts, tris, min_area=0.0):
        alive_at_build.append(sum(r() is not None for refs in made for r in refs))
        comps, dropped = real(verts, tris, min_area)
        made.append([weakref.ref(a) for c in comps for a in (c.vertices, c.triangles)])
        return comps, dropped

    monkeypatch.setattr(inputs, "split_components", spy)
    sl = pipeline.sampled_levels(_field(), **KW)
    assert len(made) == 6 and sum(map(len, made)) > 0
    assert alive_at_build == [0] * 6
    assert all(r() is None for refs in made for r in refs)  # only the file's views are left
    comps = [c for lv in sl.levels for c in lv.components]
    assert comps and all(_base_is_mmap(c.vertices) and _base_is_mmap(c.triangles) for c in comps)
    assert all(c.vertices.flags.writeable for c in comps)  # copy-on-write: Open3D takes them as they are


@pytest.mark.parametrize("jobs", [1, 2])
def test_streamed_run_matches_the_in_memory_run(monkeypatch, jobs):
    """The mesh file changes nothing: same selection and clouds as with the levels kept in memory."""
    vol = _field()
    streamed = pcsel.select(vol, epsilon=1.0, **{**KW, "jobs": jobs})
    monkeypatch.setattr(executor.Executor, "scratch", lambda self: None)
    kept = pcsel.select(vol, epsilon=1.0, **{**KW, "jobs": jobs})
    assert not any(_base_is_mmap(c.vertices) for c in kept.surfaces.values())
    assert json.dumps(streamed.to_dict(), sort_keys=True) == json.dumps(kept.to_dict(), sort_keys=True)
    for n, c in kept.surfaces.items():
        s = streamed.surfaces[n]
        assert np.array_equal(s.vertices, c.vertices) and np.array_equal(s.triangles, c.triangles)
        assert np.array_equal(streamed.dense[n], kept.dense[n])


def test_a_full_disk_keeps_the_levels_in_memory(tmp_path, monkeypatch):
    comps, _ = split_components(*isosurface_mesh(Volume(sphere_field(20)), 6.0))
    spill = MeshSpill(tmp_path)
    first = spill.put(comps)
    assert isinstance(first, SpilledLevel)

    def full(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(spill, "_write", full)
    second = spill.put(comps)
    assert second == comps  # the components themselves, untouched
    back = spill.components(first)
    assert all(np.array_equal(a.vertices, b.vertices) and a.area == b.area for a, b in zip(back, comps))
    assert MeshSpill(None).put(comps) == comps


def test_released_pages_are_read_again_from_the_file(tmp_path):
    comps, _ = split_components(*isosurface_mesh(Volume(sphere_field(40)), 12.0))
    spill = MeshSpill(tmp_path)
    back = spill.components(spill.put(comps))
    assert float(back[0].vertices.sum()) == float(comps[0].vertices.sum())  # touch every page
    spill.release()
    (tmp_path / "meshes.bin").unlink()  # as when the run's scratch folder is removed
    assert all(np.array_equal(a.vertices, b.vertices) and np.array_equal(a.triangles, b.triangles)
               for a, b in zip(back, comps))


def test_workers_share_one_file_backed_volume_and_the_scratch_folder_goes_away(tmp_path, monkeypatch):
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path))
    vol = Volume(sphere_field(16))
    with executor.Executor(None, 2) as ctx:
        shared = ctx.share(vol)
        assert ctx.share(vol) is shared
        assert isinstance(shared.data, np.memmap) and not shared.data.flags.writeable
        assert os.path.dirname(shared.data.filename) == str(ctx.scratch())
        assert np.array_equal(shared.data, vol.data) and shared.finite_range == vol.finite_range
        assert ctx.remote(2) and not ctx.remote(1)
    assert list(tmp_path.iterdir()) == []
    level = inputs.VolumeLevel(vol, 7.0)
    comps, dropped = stages._run_level(level.on(None), 0.0, shared)[:2]
    direct = level(0.0)
    assert [c.area for c in comps] == [c.area for c in direct[0]] and dropped == direct[1]


def test_parallel_run_sends_levels_by_reference(tmp_path, monkeypatch):
    """jobs=2: the volume is written once, sampling tasks get the level's place in the mesh file."""
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path))
    written, sent = [], []
    real_backed, real_map = isosurface.file_backed, executor.Executor._map
    monkeypatch.setattr(isosurface, "file_backed", lambda v, p: written.append(p) or real_backed(v, p))

    def spy_map(self, calls, ncalls):
        calls = list(calls)
        sent.extend((c[0], type(c[3][0]).__name__, c[3][-1] if c[0] == "levels" else None) for c in calls)
        return real_map(self, calls, ncalls)

    monkeypatch.setattr(executor.Executor, "_map", spy_map)
    sel = pcsel.select(_field(), epsilon=1.0, **{**KW, "jobs": 2})
    assert len(written) == 1
    levels = [s for s in sent if s[0] == "levels"]
    assert len(levels) == 6 and all(isinstance(v, Volume) and isinstance(v.data, np.memmap) for *_, v in levels)
    clouds = [s for s in sent if s[0] == "clouds"]
    assert clouds and all(kind == "SpilledLevel" for _, kind, _ in clouds)
    assert list(tmp_path.iterdir()) == []  # scratch removed; the selection still reads its meshes
    assert all(c.vertices.shape[0] > 0 for c in sel.surfaces.values())


def test_scratch_of_a_killed_run_is_removed(tmp_path, monkeypatch):
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path))
    dead = tmp_path / f"{executor.SCRATCH_PREFIX}999999999-abc"
    live = tmp_path / f"{executor.SCRATCH_PREFIX}{os.getppid()}-abc"
    for d in (dead, live):
        d.mkdir()
        (d / "meshes.bin").write_bytes(b"x")
    with executor.Executor(None, 1) as ctx:
        assert ctx.scratch() is not None
    assert not dead.exists() and live.exists()


@pytest.mark.parametrize("dtype", [np.uint8, np.float64])
def test_file_backed_volume_is_what_vtk_reads(tmp_path, dtype):
    data = (sphere_field(12) * 10).astype(dtype)
    from pcsel.isosurface import file_backed, vtk_field

    vol = Volume(data, (1.0, 2.0, 3.0))
    shared = file_backed(vol, tmp_path / "v.npy")
    assert shared.data.dtype == vtk_field(data).dtype and np.array_equal(shared.data, vtk_field(data))
    a, b = isosurface_mesh(vol, 40.0), isosurface_mesh(shared, 40.0)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
