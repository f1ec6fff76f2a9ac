"""The driver: input set -> levels -> clouds -> paths -> representatives.

Each stage is a small module-level pure function of numpy data (so it can be
memoized and run in other processes); :func:`select` wires them by explicit
calls:

1. :func:`level_components` -- isosurface of one level split into components
   (or the components of one level's files), small ones dropped and reported.
2. :func:`level_clouds` -- coarse and dense Poisson-disk clouds at one
   density per stage, set by the largest component of the whole set.
3. :func:`distance_table` -- coarse MCF distances between consecutive levels,
   matched greedily into paths (Sec. 5).
4. :func:`refine` -- each path subdivided against epsilon (Sec. 6).

Stages 1-2 together are :func:`sampled_levels` (the levels of an input with
their clouds), which other selection methods reuse. With a ``cache`` (see
:mod:`pcsel.cache`) every stage call -- and, inside refinement, every dense
transport plan of a window and every deviation -- is computed once and read
back on later runs; with ``jobs`` the levels, clouds, level pairs and paths
run in parallel (joblib), and with ``scheduler`` on a Dask cluster. Only
numpy data and frozen dataclasses of numpy cross process boundaries; the
results are bit-identical with or without cache, for any ``jobs``.

Memory: levels are streamed. Each level's meshes (float32 vertices where
exact, int32 triangles) are appended to a file in the run's scratch folder
as soon as the level is built and dropped from memory; after the surfaces
stage the file is mapped once, copy-on-write, and every component is a view
of it (resident only while read, reclaimable). Local workers get the volume
as one read-only map of a ``.npy`` written once, and sampling tasks get a
level's place in the mesh file: nothing large is copied per call. The
scratch folder (under ``$TMPDIR``) is removed when the run ends; without one
(no space, not POSIX) the same run keeps the meshes in memory.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import tempfile
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import __version__
from . import cache as _cache
from .cache import (
    Cache,
    Reuse,
    check_cache,
    fingerprint_array,
    fingerprint_path,
    fingerprint_volume,
    stage_key,
)
from .components import Component
from .errors import (
    InputError,
    ParameterError,
    check_choice,
    check_int,
    check_nonnegative,
    check_positive,
)
from .hausdorff import CloudTrees
from .inputs import InputSet, VolumeLevel, level_components, resolve_input
from .isosurface import Volume, file_backed
from .level import Level, MeshSpill, SpilledLevel
from .matching import Edge, Node, build_paths, match_levels
from .refinement import REFINEMENTS, Segment, refine_path
from .sampling import SAMPLINGS, component_seed, points_for_area, sample_component
from .selection import ComponentRecord, SegmentRecord, Selection
from .transport import TransportPlan, mcf_distance, transport_plan

__all__ = [
    "Progress",
    "SampledLevels",
    "cloud_counts",
    "component_clouds",
    "distance_table",
    "level_clouds",
    "level_components",
    "refine",
    "sampled_levels",
    "sampling_resolution",
    "select",
]

#: progress(stage, done, total) -- called as stages advance.
Progress = Callable[[str, int, int], None]

#: Default minimum component area for volumes, in cell areas (smallest spacing squared).
MIN_AREA_CELLS = 4.0

MEASURES = ("uniform", "integer")

# Open3D's sampling seed is process-global: threads of one process (a Dask worker with
# several threads) must not interleave seed-and-sample.
_SAMPLING_LOCK = threading.Lock()


# ----------------------------------------------------------------------------- stages

def cloud_counts(components: Sequence[Component], n_largest: int, largest: float,
                 largest_points: int) -> list[int]:
    """Points per component at the stage's density.

    Meshes get ``n_largest * area / largest`` points; point clouds keep their
    density relative to the largest cloud (``largest_points``).
    """
    return [points_for_area(c.vertices.shape[0], largest_points, n_largest) if c.is_cloud
            else points_for_area(c.area, largest, n_largest) for c in components]


def level_clouds(components: Sequence[Component], counts: Sequence[int], *, seed: int, stage: str,
                 sampling: str) -> list[np.ndarray]:
    """One cloud per component of a level, ``counts[k]`` points on component ``k``."""
    out = []
    for k, (comp, n) in enumerate(zip(components, counts)):
        with _SAMPLING_LOCK:
            out.append(sample_component(comp, int(n), seed=component_seed(seed, stage, k), sampling=sampling))
    return out


def component_clouds(components: Sequence[Component], n_largest: int, largest: float,
                     largest_points: int, *, seed: int, stage: str, sampling: str) -> list[np.ndarray]:
    """One cloud per component at the stage's density (:func:`cloud_counts` + :func:`level_clouds`)."""
    counts = cloud_counts(components, n_largest, largest, largest_points)
    return level_clouds(components, counts, seed=seed, stage=stage, sampling=sampling)


def distance_table(coarse_a: Sequence[np.ndarray], coarse_b: Sequence[np.ndarray], *,
                   measure: str = "uniform", seed: int = 0) -> np.ndarray:
    """Coarse MCF distance between every component pair of two levels, (n, m)."""
    table = np.empty((len(coarse_a), len(coarse_b)))
    for s, A in enumerate(coarse_a):
        for t, B in enumerate(coarse_b):
            table[s, t] = mcf_distance(A, B, measure=measure, seed=seed)
    return table


def refine(clouds: Sequence[np.ndarray], areas: Sequence[float], epsilon: float, *,
           method: str = "greedy", measure: str = "uniform", seed: int = 0,
           cache: Cache | None = None, cloud_ids: Sequence[str] | None = None,
           reuse: Reuse | None = None) -> list[Segment]:
    """Segments of one path (see :func:`pcsel.refinement.refine_path`).

    With a ``cache`` and the clouds' fingerprints ``cloud_ids``, the dense
    transport plan of every window ``(f, l)`` and the deviation of every node
    from an interpolate are memoized independently of ``epsilon``: a re-run
    with another epsilon solves only the windows it has not seen.
    """
    reuse = reuse if reuse is not None else Reuse()
    use_cache = cache is not None and cloud_ids is not None
    plans: dict = {}
    trees = CloudTrees(clouds)  # one k-d tree per dense cloud, kept across windows

    def plan_fn(f: int, l: int) -> TransportPlan:
        if (f, l) in plans:
            return plans[(f, l)]
        key = stage_key("plan", a=cloud_ids[f], b=cloud_ids[l], measure=measure,
                        seed=seed if measure == "integer" else 0) if use_cache else None
        plan = _plan_decode(cache.load("plan", key)) if use_cache else None
        if plan is None:
            plan = transport_plan(clouds[f], clouds[l], measure=measure, seed=seed)
            _cache.COMPUTED["plan"] += 1
            reuse.add("plan", computed=1)
            if use_cache:
                arrays, values = _plan_encode(plan)
                cache.store("plan", key, arrays=arrays, values=values)
        else:
            reuse.add("plan", reused=1)
        if plan.method == "dense-fallback":  # reported in Selection.notes (issue 6)
            reuse.add("dense-fallback", computed=1)
        plans[(f, l)] = plan
        return plan

    def deviation_fn(o: int, pts: np.ndarray) -> float:
        key = stage_key("deviation", node=cloud_ids[o], points=fingerprint_array(pts)) if use_cache else None
        entry = cache.load("deviation", key) if use_cache else None
        if entry is not None and isinstance(entry.values.get("d"), float):
            reuse.add("deviation", reused=1)
            return entry.values["d"]
        d = float(trees.hausdorff(o, pts))
        _cache.COMPUTED["deviation"] += 1
        reuse.add("deviation", computed=1)
        if use_cache:
            cache.store("deviation", key, values={"d": d})
        return d

    return refine_path(clouds, areas, epsilon, method=method, plan_fn=plan_fn, deviation_fn=deviation_fn)


# ----------------------------------------------------------------------------- codecs
# Stage results <-> (arrays, values) of a cache entry; ragged data in CSR layout.

def _ragged(items: Sequence[np.ndarray], width: int, dtype) -> tuple[np.ndarray, np.ndarray]:
    offsets = np.zeros(len(items) + 1, dtype=np.int64)
    offsets[1:] = np.cumsum([a.shape[0] for a in items])
    data = np.concatenate(items) if items else np.zeros((0, width), dtype)
    return np.ascontiguousarray(data), offsets


def _unragged(data: np.ndarray, offsets: np.ndarray) -> list[np.ndarray]:
    return [data[offsets[k]:offsets[k + 1]] for k in range(offsets.shape[0] - 1)]


def _level_encode(result) -> tuple[dict, dict]:
    comps, dropped, notes = result
    vdata, voff = _ragged([c.vertices for c in comps], 3, np.float64)
    tdata, toff = _ragged([c.triangles for c in comps], 3, np.int32)
    return (dict(vertices=vdata, vertex_offsets=voff, triangles=tdata, triangle_offsets=toff,
                 areas=np.array([c.area for c in comps], dtype=np.float64),
                 centroids=np.array([c.centroid for c in comps], dtype=np.float64).reshape(-1, 3),
                 dropped=np.array(dropped, dtype=np.float64)), {"notes": list(notes)})


def _level_decode(entry):
    if entry is None:
        return None
    a = entry.arrays
    verts = _unragged(a["vertices"], a["vertex_offsets"])
    tris = _unragged(a["triangles"], a["triangle_offsets"])
    comps = [Component(v, t, float(area)) for v, t, area in zip(verts, tris, a["areas"].tolist())]
    for comp, centroid in zip(comps, a["centroids"]):
        # the level stage may compute centroids its own way (bincount): keep its exact value
        comp.__dict__["centroid"] = np.array(centroid)
    return comps, [float(x) for x in a["dropped"].tolist()], list(entry.values.get("notes", []))


def _clouds_encode(clouds) -> tuple[dict, dict]:
    data, off = _ragged(list(clouds), 3, np.float64)
    return dict(points=data, offsets=off), {}


def _clouds_decode(entry):
    return None if entry is None else _unragged(entry.arrays["points"], entry.arrays["offsets"])


def _table_encode(table) -> tuple[dict, dict]:
    return dict(table=np.asarray(table, dtype=np.float64)), {}


def _table_decode(entry):
    return None if entry is None else entry.arrays["table"]


def _plan_encode(plan: TransportPlan) -> tuple[dict, dict]:
    arrays = dict(rows=plan.rows, cols=plan.cols, mass=plan.mass)
    if plan.u is not None:
        arrays["u"] = plan.u
    if plan.v is not None:
        arrays["v"] = plan.v
    return arrays, dict(cost=plan.cost, n=plan.n, m=plan.m, method=plan.method, certified=plan.certified,
                        gap=plan.gap)


def _plan_decode(entry) -> TransportPlan | None:
    if entry is None:
        return None
    a, v = entry.arrays, entry.values
    return TransportPlan(a["rows"], a["cols"], a["mass"], float(v["cost"]), int(v["n"]), int(v["m"]),
                         str(v["method"]), bool(v["certified"]), a.get("u"), a.get("v"),
                         float(v.get("gap", 0.0)))


def _segments_encode(result) -> tuple[dict, dict]:
    segments, _inner = result
    return {}, dict(segments=[[s.start, s.end, list(s.deviations)] for s in segments])


def _segments_decode(entry):
    if entry is None:
        return None
    return [Segment(int(a), int(b), tuple(float(x) for x in d)) for a, b, d in entry.values["segments"]], None


_CODECS = {
    "levels": (_level_encode, _level_decode),
    "clouds": (_clouds_encode, _clouds_decode),
    "table": (_table_encode, _table_decode),
    "refinement": (_segments_encode, _segments_decode),
}


# ----------------------------------------------------------------------------- tasks
# What runs in a worker: compute one stage call, publish it, return it (numpy only).

def _run_level(build, area_floor: float, notes: list, volume=None):
    """Components of one level, and the notes its builder added (``notes`` is the list the
    builder appends to: shipped in the same task, so it is the builder's list in any process).
    ``volume``: the volume of a :class:`VolumeLevel` shipped on its own (shared, see
    :meth:`_Context.share`)."""
    if volume is not None:
        build = build.on(volume)
    before = list(notes)
    comps, dropped = build(area_floor)
    return list(comps), [float(a) for a in dropped], [n for n in notes if n not in before]


def _run_clouds(components, counts, seed: int, stage: str, sampling: str):
    if isinstance(components, SpilledLevel):  # sent by reference: read from the run's mesh file
        components = components.components()
    return level_clouds(components, counts, seed=seed, stage=stage, sampling=sampling)


def _run_table(coarse_a, coarse_b, measure: str, seed: int):
    return distance_table(coarse_a, coarse_b, measure=measure, seed=seed)


def _run_refinement(clouds, areas, epsilon, method, measure, seed, cache, cloud_ids):
    inner = Reuse()
    segments = refine(clouds, areas, epsilon, method=method, measure=measure, seed=seed,
                      cache=cache, cloud_ids=cloud_ids, reuse=inner)
    return segments, inner


_TASKS = {"levels": _run_level, "clouds": _run_clouds, "table": _run_table, "refinement": _run_refinement}


def _writeable(obj):
    """``obj`` with read-only arrays copied (joblib memory-maps and Dask deserialises arrays
    read-only; Open3D only takes writeable buffers)."""
    if isinstance(obj, np.ndarray):
        return obj if obj.flags.writeable else np.array(obj)
    if isinstance(obj, Component):
        if obj.vertices.flags.writeable and obj.triangles.flags.writeable:
            return obj
        comp = Component(_writeable(obj.vertices), _writeable(obj.triangles), obj.area)
        if "centroid" in obj.__dict__:
            comp.__dict__["centroid"] = obj.__dict__["centroid"]
        return comp
    if isinstance(obj, (list, tuple)):  # the same container when nothing changed (keeps shared lists shared)
        items = [_writeable(x) for x in obj]
        if all(a is b for a, b in zip(items, obj)):
            return obj
        return items if isinstance(obj, list) else tuple(items)
    return obj


def _compute_and_store(stage: str, cache: Cache | None, key: str | None, args: tuple):
    """Compute one stage call and publish it to the cache (runs in any process)."""
    result = _TASKS[stage](*_writeable(args))
    _cache.COMPUTED[stage] += 1
    if cache is not None and key is not None:
        arrays, values = _CODECS[stage][0](result)
        cache.store(stage, key, arrays=arrays, values=values)
    return result


@dataclass
class _Context:
    """How one run executes: cache, parallel backend, progress and reuse accounting."""

    cache: Cache | None
    jobs: int
    scheduler: object = None
    report: Progress = field(default=lambda stage, done, total: None)
    reuse: Reuse = field(default_factory=Reuse)
    _client: object = None
    _scratch: Path | None = None
    _shared: dict = field(default_factory=dict)
    _spills: list = field(default_factory=list)

    def __enter__(self):
        if self.scheduler is not None:
            try:
                from distributed import Client
            except ImportError:
                raise ParameterError("The 'scheduler' parameter of select needs Dask: "
                                     "pip install 'pcsel[dask]'.") from None
            if isinstance(self.scheduler, str):
                try:
                    self._client = Client(self.scheduler, timeout=30, set_as_default=False)
                except (OSError, TimeoutError) as exc:
                    raise ParameterError(f"The 'scheduler' parameter of select must name a running Dask "
                                         f"scheduler. Could not reach {self.scheduler!r} ({exc}).") from None
            else:
                self._client = self.scheduler
        return self

    def __exit__(self, *exc):
        self._shared.clear()
        for spill in self._spills:  # what the run read of its meshes need not stay resident
            spill.release()
        self._spills.clear()
        if self._client is not None and isinstance(self.scheduler, str):
            self._client.close()
        self._client = None
        if self._scratch is not None:  # open maps of its files stay valid (POSIX)
            shutil.rmtree(self._scratch, ignore_errors=True)
            self._scratch = None

    def scratch(self) -> Path | None:
        """The run's private temporary folder (created on first use, removed on exit), or None.

        Holds the shared copy of the volume and the level meshes between
        stages; ``$TMPDIR`` chooses where. None where it cannot be created or
        open files cannot be removed while mapped (not POSIX): the run then
        keeps those in memory.
        """
        if self._scratch is None and os.name == "posix":
            try:
                parent = Path(tempfile.gettempdir())
                _clean_stale_scratch(parent)
                self._scratch = Path(tempfile.mkdtemp(prefix=f"{_SCRATCH_PREFIX}{os.getpid()}-", dir=parent))
            except OSError:
                return None
        return self._scratch

    @property
    def on_dask(self) -> bool:
        return self._client is not None

    def remote(self, ncalls: int) -> bool:
        """True when ``ncalls`` calls run in other processes (see :meth:`_map`)."""
        return self.on_dask or (self.jobs > 1 and ncalls > 1)

    def share(self, obj, held: dict | None = None):
        """What to send workers instead of ``obj``: one copy shared by all calls that use it.

        A Dask cluster gets one scattered copy; local workers get a volume
        as a read-only map of a ``.npy`` in :meth:`scratch` (written once;
        joblib passes maps by file name) and anything else as it is. The
        shared copy lives as long as ``held`` (default: the run).
        """
        held = self._shared if held is None else held
        got = held.get(id(obj))
        if got is not None:
            return got[1]
        shared = obj
        if self._client is not None:
            shared = self._client.scatter([obj], hash=False)[0]
        elif isinstance(obj, Volume) and self.scratch() is not None:
            try:
                shared = file_backed(obj, self._scratch / f"volume-{len(held)}.npy")
            except OSError:  # disk full: joblib copies it to its own temporary folder instead
                pass
        held[id(obj)] = (obj, shared)  # obj is kept so its id is not reused
        return shared

    def memo_map(self, stage: str, progress_stage: str, keys: list, args: list, done0: int = 0,
                 total: int | None = None, *, ship: Callable | None = None,
                 keep: Callable | None = None) -> list:
        """Results of ``stage`` for every argument tuple: cache hits read here, misses computed in parallel.

        ``ship(i, args)``: the arguments to send when call ``i`` runs in
        another process (shared data by reference); ``keep(result)``: what to
        hold of each result, applied as each arrives (hits and computed alike).
        """
        total = len(args) if total is None else total
        decode = _CODECS[stage][1]
        keep = keep or (lambda result: result)
        results: list = [None] * len(args)
        if self.cache is not None:
            for i, key in enumerate(keys):
                hit = decode(self.cache.load(stage, key))
                results[i] = None if hit is None else keep(hit)
        miss = [i for i, r in enumerate(results) if r is None]
        self.reuse.add(stage, reused=len(args) - len(miss), computed=len(miss))
        done = done0 + len(args) - len(miss)
        self.report(progress_stage, done, total)
        send = ship if ship is not None and self.remote(len(miss)) else (lambda i, a: a)
        calls = ((stage, self.cache, keys[i] if self.cache is not None else None, send(i, args[i])) for i in miss)
        todo = iter(miss)
        for res in self._map(calls, len(miss)):  # not zip: its reused tuple would hold the last raw result
            results[next(todo)] = keep(res)
            del res  # only what keep() holds outlives the next call
            done += 1
            self.report(progress_stage, done, total)
        return results

    def _map(self, calls, ncalls: int):
        """Results of ``calls`` (an iterable of ``ncalls`` calls, consumed as they are dispatched), in order."""
        if not ncalls:
            return iter(())
        if not self.remote(ncalls):
            return (_compute_and_store(*c) for c in calls)
        if self._client is not None:
            return _dask_generator(self._client, list(calls))
        from joblib import Parallel, delayed

        return Parallel(n_jobs=min(self.jobs, ncalls), return_as="generator")(
            delayed(_compute_and_store)(*c) for c in calls)


_SCRATCH_PREFIX = "pcsel-run-"


def _clean_stale_scratch(parent: Path) -> None:
    """Remove scratch folders of runs that were killed (their process is gone)."""
    from .selection import _pid_alive

    try:
        entries = list(parent.glob(_SCRATCH_PREFIX + "*"))
    except OSError:
        return
    for p in entries:
        pid = p.name[len(_SCRATCH_PREFIX):].split("-", 1)[0]
        try:
            mine = p.is_dir() and p.stat().st_uid == os.getuid()
        except OSError:
            continue
        if mine and pid.isdigit() and int(pid) != os.getpid() and not _pid_alive(int(pid)):
            shutil.rmtree(p, ignore_errors=True)


def _dask_generator(client, calls: list):
    """Run the calls as tasks on ``client``'s cluster; yield their results in order.

    The tasks are submitted through the distributed client directly: joblib's
    dask backend runs everything in this process when the cluster has a
    single worker thread (its effective ``n_jobs`` is then 1).
    """
    futures = [client.submit(_compute_and_store, *c, pure=False) for c in calls]
    try:
        for fut in futures:
            yield fut.result()
    finally:
        client.cancel([f for f in futures if not f.done()])


# ----------------------------------------------------------------------------- stages 1-2

@dataclass(frozen=True, eq=False)
class SampledLevels:
    """The levels of an input set with their coarse and dense clouds (stages 1-2).

    Attributes
    ----------
    input : InputSet
    levels : list of Level
        Their components' arrays are views of the run's mesh file (see the
        module docstring), valid after the run.
    coarse, dense : dict (level, component) -> (N, 3) float64 ndarray
    min_area : float
        The area floor used (world units).
    largest : float
        Area of the largest mesh component over all levels (sets the density).
    largest_points : int
        Points of the largest cloud component over all levels.
    resolution : float or None
        Dense sample spacing ``sqrt(largest / dense_points)`` (Poisson sampling).
    coarse_ids, dense_ids : dict (level, component) -> str
        Cache fingerprint of every coarse / dense cloud (empty without a cache).
    level_keys : list of str or None
        Cache key of every level's components (None without a cache).
    """

    input: InputSet
    levels: list
    coarse: dict
    dense: dict
    min_area: float
    largest: float
    largest_points: int
    resolution: float | None
    coarse_ids: dict = field(default_factory=dict)
    dense_ids: dict = field(default_factory=dict)
    level_keys: list = field(default_factory=list)

    def clouds(self, stage: str, level: int) -> list[np.ndarray]:
        """Clouds of one level's components, in component order."""
        store = self.coarse if stage == "coarse" else self.dense
        return [store[(level, k)] for k in range(len(self.levels[level].components))]


def sampled_levels(source, *, levels: int | None = None, isovalues=None, value_range=None,
                   isovalue: float | None = None, spacing=None, shape=None, dtype=None,
                   byteorder: str = "little", max_memory=None, coarse_points: int = 256, dense_points: int = 4096,
                   sampling: str = "poisson", min_area: float | None = None, seed: int = 0,
                   cache=None, jobs: int | None = None, scheduler=None,
                   progress: Progress | None = None, reuse: Reuse | None = None) -> SampledLevels:
    """The levels of an input (components) and their coarse and dense clouds.

    The part of :func:`select` that any selection method needs; parameters
    as in :func:`select`.
    """
    _check_common(coarse_points=coarse_points, dense_points=dense_points, sampling=sampling,
                  min_area=min_area, seed=seed, levels=levels)
    ctx = _make_context(cache, jobs, scheduler, progress, reuse)
    with ctx:
        return _sampled_levels(ctx, source, levels=levels, isovalues=isovalues, value_range=value_range,
                               isovalue=isovalue, spacing=spacing, shape=shape, dtype=dtype,
                               byteorder=byteorder, max_memory=max_memory, coarse_points=coarse_points,
                               dense_points=dense_points,
                               sampling=sampling, min_area=min_area, seed=seed)


def _sampled_levels(ctx: _Context, source, *, levels, isovalues, value_range, isovalue, spacing, shape,
                    dtype, byteorder, coarse_points, dense_points, sampling, min_area, seed,
                    max_memory=None) -> SampledLevels:
    inp = resolve_input(source, levels=levels, isovalues=isovalues, value_range=value_range,
                        isovalue=isovalue, spacing=spacing, shape=shape, dtype=dtype, byteorder=byteorder,
                        max_memory=max_memory)
    area_floor = MIN_AREA_CELLS * inp.cell_area if min_area is None else min_area
    n = len(inp.builders)

    # 1. levels and components
    level_fps = (_level_fingerprints(source, inp, spacing=spacing, shape=shape, dtype=dtype,
                                     byteorder=byteorder, isovalue=isovalue)
                 if ctx.cache is not None else [None] * n)
    level_keys = [stage_key("levels", level=fp, min_area=area_floor) if fp else None for fp in level_fps]
    notes = getattr(inp, "notes", None)
    before = list(notes) if notes is not None else []

    def ship_level(i, args):  # a volume level's volume goes once to all workers, not once per call
        build = args[0]
        return (build.on(None), *args[1:], ctx.share(build.volume)) if isinstance(build, VolumeLevel) else args

    # each level's meshes go to the run's mesh file as the level arrives: never all of them in memory
    spill = MeshSpill(ctx.scratch())
    ctx._spills.append(spill)
    built = ctx.memo_map("levels", "surfaces", level_keys,
                         [(b, area_floor, notes if notes is not None else []) for b in inp.builders],
                         ship=ship_level, keep=lambda res: (spill.put(res[0]), res[1], res[2]))
    if notes is not None:  # the builders' notes, in level order whichever process or cache made them
        merged = list(before)
        for _c, _d, level_notes in built:
            merged += [n for n in level_notes if n not in merged]
        notes[:] = merged
    stored = [c for c, _d, _n in built]
    level_list = [Level(i, float(inp.values[i]), inp.sources[i], tuple(spill.components(c)), tuple(d))
                  for i, (c, d, _n) in enumerate(built)]
    del built
    all_comps = [c for lv in level_list for c in lv.components]
    if not all_comps:
        raise InputError(f"{inp.source}: no level has a surface (every level is empty"
                         + (f" or below min_area {area_floor:g}" if area_floor > 0 else "") + ").")
    largest = max((c.area for c in all_comps if not c.is_cloud), default=0.0)
    largest_points = max((c.vertices.shape[0] for c in all_comps if c.is_cloud), default=0)
    resolution = sampling_resolution(largest, dense_points) if sampling == "poisson" else None

    # 2. clouds: the density is global, so a key holds the per-component counts
    jobs, keys = [], []
    for i, lv in enumerate(level_list):
        comps = list(lv.components)
        for stage, size in (("coarse", coarse_points), ("dense", dense_points)):
            counts = cloud_counts(comps, size, largest, largest_points)
            jobs.append((comps, counts, seed, stage, sampling))
            keys.append(stage_key("clouds", level=level_keys[i], stage=stage, counts=counts, seed=seed,
                                  sampling=sampling) if level_keys[i] else None)

    scattered: dict = {}  # Dask: each level's components once for both stages, released after them

    def ship_clouds(j, args):
        if ctx.on_dask:  # one scattered copy of the level for both stages
            return (ctx.share(args[0], scattered), *args[1:])
        level = stored[j // 2]  # local workers: the level's place in the mesh file
        return (level, *args[1:]) if isinstance(level, SpilledLevel) else args

    clouds = ctx.memo_map("clouds", "sampling", keys, jobs, ship=ship_clouds)
    del stored, scattered
    spill.release()  # sampling in this process (jobs=1) read every mesh
    coarse, dense, coarse_ids, dense_ids = {}, {}, {}, {}
    for j, (lv_clouds, key) in enumerate(zip(clouds, keys)):
        i, stage = divmod(j, 2)
        store, ids = (coarse, coarse_ids) if stage == 0 else (dense, dense_ids)
        for k, cl in enumerate(lv_clouds):
            store[(i, k)] = cl
            if key:
                ids[(i, k)] = f"{key}:{k}"
    return SampledLevels(inp, level_list, coarse, dense, area_floor, largest, largest_points, resolution,
                         coarse_ids, dense_ids, level_keys)


def _level_fingerprints(source, inp: InputSet, *, spacing, shape, dtype, byteorder, isovalue) -> list[str]:
    """Content fingerprint of every level of an input, each input hashed once.

    Volumes (arrays, files, data sets) -> hash(volume) + isovalue, so adding
    isovalues leaves the other levels' keys alone; folders -> hash of each
    level's own files; in-memory lists -> hash of each item.
    """
    from . import datasets
    from .io import list_folder

    read = dict(spacing=None if spacing is None else [float(s) for s in spacing], shape=shape,
                dtype=None if dtype is None else str(dtype), byteorder=byteorder)
    if inp.kind == "isovalues":
        if isinstance(source, (str, Path)) and Path(source).exists():
            base = "file:" + fingerprint_path(source) + ":" + repr(sorted(read.items()))
        elif isinstance(source, (str, Path)):
            base = "dataset:" + fingerprint_volume(datasets.load(str(source)))
        else:
            from .inputs import _as_volume

            base = "volume:" + fingerprint_volume(_as_volume(source, spacing))
        return [_cache.fingerprint_bytes(base.encode(), repr(float(v)).encode()) for v in inp.values]
    if isinstance(source, (str, Path)) and not Path(source).exists() and inp.kind == "time-series":
        # a built-in time-series data set (5jets): hash its volumes like an in-memory series
        if isovalue is None:
            isovalue = datasets.defaults(str(source)).get("isovalue")
        source = datasets.load(str(source))
    elif isinstance(source, (str, Path)):  # a folder: each level's own files
        folder = list_folder(source)
        fps = []
        for (_value, _where, files), value in zip(folder.levels, inp.values):
            parts = [fingerprint_path(f) for f in files]
            fps.append(_cache.fingerprint_bytes(inp.kind.encode(), repr(float(value)).encode(),
                                                repr(sorted(read.items())).encode(),
                                                repr(isovalue).encode(), *(p.encode() for p in parts)))
        return fps
    items = list(source)
    out = []
    for i, item in enumerate(items):
        if inp.kind == "time-series":
            from .inputs import _as_volume

            h = fingerprint_volume(_as_volume(item, spacing)) + repr(float(isovalue))
        else:
            h = _hash_item(item)
        out.append(_cache.fingerprint_bytes(inp.kind.encode(), str(i).encode(), h.encode()))
    return out


def _hash_item(item) -> str:
    """Content hash of an in-memory level: a cloud, a mesh tuple, a Component or a list of those."""
    if isinstance(item, Component):
        return "C" + fingerprint_array(item.vertices) + fingerprint_array(item.triangles) + repr(item.area)
    if isinstance(item, tuple):
        return "T(" + ",".join(_hash_item(x) for x in item) + ")"
    if isinstance(item, list):
        return "L[" + ",".join(_hash_item(x) for x in item) + "]"
    return "A" + fingerprint_array(np.asarray(item))


# ----------------------------------------------------------------------------- driver

def select(source, *, epsilon: float, levels: int | None = None, isovalues=None, value_range=None,
           isovalue: float | None = None, spacing=None, shape=None, dtype=None, byteorder: str = "little",
           max_memory=None,
           coarse_points: int = 256, dense_points: int = 4096, sampling: str = "poisson",
           min_area: float | None = None, measure: str = "uniform", refinement: str = "greedy",
           seed: int = 0, progress: Progress | None = None, cache=None, jobs: int | None = None,
           scheduler=None, reuse: Reuse | None = None, method: str = "pcsel") -> Selection:
    """Select the representative surfaces of a set of surfaces.

    Parameters
    ----------
    source : ndarray, Volume, str, Path or list
        A 3-D array or :class:`~pcsel.isosurface.Volume` (swept over
        isovalues); a volume file; a built-in data set name; a folder of
        volumes (a time series, with ``isovalue``); a folder of meshes /
        point clouds (one level per sub-folder or per file); or a list of
        levels, each a cloud ``(N, 3)``, a mesh ``(vertices, triangles)`` or
        a list of those (or a list of 3-D arrays: a time series).
    epsilon : float
        Hausdorff tolerance: in units of the smallest voxel spacing for
        volumes (the paper's "cell size"), in world units for surfaces.
    levels : int, optional
        Number of isovalues evenly spaced strictly inside the data range (or
        ``value_range``): ``lo + (i + 1)(hi - lo)/(levels + 1)``. Default 32.
    isovalues : sequence of float, optional
        Explicit isovalues (sorted for you; must not repeat).
    value_range : (lo, hi), optional
        Sub-range swept by ``levels`` instead of the data range.
    isovalue : float, optional
        The one isovalue of a time series of volumes.
    spacing : (3,) floats, optional
        Voxel size; per array axis for arrays, x first for raw files.
    shape, dtype, byteorder
        Layout of ``.raw`` files (shape x first).
    max_memory : int, float or str, optional
        Refuse a volume whose estimated peak memory is larger (bytes, ``"8G"``,
        ``"unlimited"``), before reading it. Default: 80 % of available memory.
    coarse_points, dense_points : int
        Points on the largest component for matching (Sec. 5) and refinement
        (Sec. 6); every other component gets the same density.
    sampling : {"poisson", "vertices"}
        Poisson-disk sampling, or the mesh vertices / cloud points as they are.
    min_area : float, optional
        Components below this area (world units) are dropped and reported.
        Default: 4 cell areas for volumes, 0 for surfaces.
    measure : {"uniform", "integer"}
        Masses of the MCF problem (see :func:`pcsel.transport.transport_plan`).
    refinement : {"greedy", "split"}
        Path subdivision scheme (see :mod:`pcsel.refinement`).
    seed : int
        Seed of all sampling (results are bit-identical for a fixed seed).
    progress : callable (stage, done, total), optional
    cache : None, str, Path, True or Cache, optional
        Stage cache (see :mod:`pcsel.cache`): a folder or fsspec URL; ``True``
        for ``$PCSEL_CACHE`` or ``./cache``; ``None`` (the default) or
        ``False`` for none. Results are bit-identical with and without it.
    jobs : int, optional
        Worker processes for levels, level pairs and paths (joblib); default
        all cores. ``1`` runs everything in this process.
    scheduler : str or distributed.Client, optional
        A Dask scheduler address (``"tcp://host:8786"``): the stages run on
        that cluster (submitted through its distributed client). Give a ``cache`` every
        worker can reach (a shared folder or a URL) to keep their results.
    reuse : Reuse, optional
        Filled with what was reused and computed per stage.
    method : {"pcsel", "contour-tree", "similarity-map"}
        Whose representatives the selection carries: pcsel's, or a baseline's
        on the same levels and components (see :mod:`pcsel.baselines`). The
        baselines are recorded in ``Selection.baselines`` either way.

    Returns
    -------
    Selection
    """
    epsilon = check_positive("epsilon", epsilon, "select")
    _check_common(coarse_points=coarse_points, dense_points=dense_points, sampling=sampling,
                  min_area=min_area, seed=seed, levels=levels)
    check_choice("measure", measure, "select", MEASURES)
    check_choice("refinement", refinement, "select", REFINEMENTS)
    check_choice("method", method, "select", ("pcsel", "contour-tree", "similarity-map"))
    ctx = _make_context(cache, jobs, scheduler, progress, reuse)
    with ctx:
        sl = _sampled_levels(ctx, source, levels=levels, isovalues=isovalues, value_range=value_range,
                             isovalue=isovalue, spacing=spacing, shape=shape, dtype=dtype, byteorder=byteorder,
                             max_memory=max_memory,
                             coarse_points=coarse_points, dense_points=dense_points, sampling=sampling,
                             min_area=min_area, seed=seed)
        sel = _select(ctx, sl, epsilon=epsilon, levels=levels, isovalues=isovalues, value_range=value_range,
                      isovalue=isovalue, spacing=spacing, coarse_points=coarse_points,
                      dense_points=dense_points, sampling=sampling, measure=measure, refinement=refinement,
                      seed=seed)
        return _baselines_stage(ctx, sl, sel, method, source, spacing=spacing, shape=shape, dtype=dtype,
                                byteorder=byteorder)


def _baselines_stage(ctx: _Context, sl: SampledLevels, sel: Selection, method: str, source, **read_kw):
    """:func:`pcsel.baselines.with_baselines` (contour tree, similarity map), memoized.

    They depend on the levels (whose keys hold the input's content hash, the
    isovalues and min_area), pcsel's representatives (the similarity map's
    budget) and the method; the entry keeps what ``with_baselines`` changed.
    """
    from dataclasses import replace

    from .baselines import with_baselines  # contour tree and similarity map on the same components

    key = None
    if ctx.cache is not None and sl.level_keys and all(sl.level_keys):
        # method "pcsel" reads pcsel's representatives only for the similarity map's budget (the
        # number of levels they lie on); a baseline method also records them as baselines["pcsel"]
        needs = ({"budget": len({lv for lv, _ in sel.representatives})} if method == "pcsel" else
                 {"representatives": [list(n) for n in sel.representatives]})
        key = stage_key("baselines", levels=sl.level_keys, method=method, **needs)
        entry = ctx.cache.load("baselines", key)
        if entry is not None:
            v = entry.values
            ctx.reuse.add("baselines", reused=1)
            return replace(sel, parameters={**sel.parameters, **v["parameters"]},
                           baselines={k: [tuple(n) for n in ns] for k, ns in v["baselines"].items()},
                           representatives=[tuple(n) for n in v.get("representatives", sel.representatives)])
    out = with_baselines(sel, method, source, **read_kw)
    _cache.COMPUTED["baselines"] += 1
    ctx.reuse.add("baselines", computed=1)
    if key is not None and out.notes == sel.notes:  # a recorded failure is not kept
        values = {"parameters": {k: x for k, x in out.parameters.items() if sel.parameters.get(k, object()) != x},
                  "baselines": {k: [list(n) for n in ns] for k, ns in out.baselines.items()}}
        if out.representatives != sel.representatives:
            values["representatives"] = [list(n) for n in out.representatives]
        ctx.cache.store("baselines", key, values=values)
    return out


def _select(ctx: _Context, sl: SampledLevels, *, epsilon, levels, isovalues, value_range, isovalue, spacing,
            coarse_points, dense_points, sampling, measure, refinement, seed) -> Selection:
    inp, level_list = sl.input, sl.levels
    n = len(level_list)
    eps_world = epsilon * inp.unit
    notes: list[str] = list(inp.notes)  # masked NaN voxels, dropped NaN points, empty isovalues
    if sl.resolution is not None and eps_world < sl.resolution:
        notes.append(f"epsilon {eps_world:.3g} (world units) is below the dense sampling resolution "
                     f"~{sl.resolution:.3g}: deviations that small are sampling noise; raise dense_points.")
    tseed = seed if measure == "integer" else 0

    # 3. matching
    args, keys = [], []
    for i in range(n - 1):
        a, b = sl.clouds("coarse", i), sl.clouds("coarse", i + 1)
        args.append((a, b, measure, seed))
        ids = [sl.coarse_ids.get((j, k)) for j in (i, i + 1) for k in range(len(level_list[j].components))]
        keys.append(stage_key("table", a=[sl.coarse_ids[(i, k)] for k in range(len(a))],
                              b=[sl.coarse_ids[(i + 1, k)] for k in range(len(b))], measure=measure,
                              seed=tseed) if ctx.cache is not None and all(ids) else None)
    ctx.report("matching", 0, max(n - 1, 0))
    tables = ctx.memo_map("table", "matching", keys, args) if args else []
    edges: list[Edge] = []
    for i, table in enumerate(tables):
        edges += match_levels(i, table)
    ctx.report("matching", max(n - 1, 0), max(n - 1, 0))
    paths = build_paths([len(lv.components) for lv in level_list], edges)

    # 4. refinement
    args, keys = [], []
    for path in paths:
        clouds = [sl.dense[node] for node in path]
        areas = [_area_of(level_list, node) for node in path]
        ids = [sl.dense_ids.get(node) for node in path] if ctx.cache is not None else None
        args.append((clouds, areas, eps_world, refinement, measure, seed, ctx.cache, ids))
        keys.append(stage_key("refinement", clouds=ids, areas=areas, epsilon=eps_world, method=refinement,
                              measure=measure, seed=tseed) if ids and all(ids) else None)
    refined = ctx.memo_map("refinement", "refinement", keys, args)
    segments: list[SegmentRecord] = []
    fallbacks = 0
    for p, (path, (segs, inner)) in enumerate(zip(paths, refined)):
        if inner is not None:
            ctx.reuse.merge(inner)
            fallbacks += inner.computed["dense-fallback"]
        for seg in segs:
            segments.append(SegmentRecord(p, tuple(path[seg.start: seg.end + 1]), seg.deviations))
    ctx.report("refinement", len(paths), len(paths))
    if fallbacks:
        notes.append(f"{fallbacks} interpolation plan(s) could not be certified by the sparse transport solver "
                     f"and were re-solved exactly by the dense solver (method 'dense-fallback').")
    reps = sorted({s.nodes[0] for s in segments} | {s.nodes[-1] for s in segments})

    coarse, dense = sl.coarse, sl.dense
    components = [ComponentRecord(lv.index, k, float(c.area), int(coarse[(lv.index, k)].shape[0]),
                                  int(dense[(lv.index, k)].shape[0]), tuple(float(x) for x in c.centroid))
                  for lv in level_list for k, c in enumerate(lv.components)]
    parameters = dict(
        source=inp.source, kind=inp.kind, epsilon=epsilon, epsilon_unit=inp.unit, epsilon_world=eps_world,
        levels=levels, isovalues=None if isovalues is None else [float(v) for v in isovalues],
        value_range=None if value_range is None else [float(v) for v in value_range],
        isovalue=isovalue, spacing=None if spacing is None else list(spacing),
        coarse_points=coarse_points, dense_points=dense_points, sampling=sampling,
        min_area=sl.min_area, measure=measure, refinement=refinement, seed=seed,
        resolution=sl.resolution,
    )
    return Selection(
        version=__version__, parameters=parameters,
        levels=[dict(index=lv.index, value=lv.value, source=lv.source, components=len(lv.components),
                     dropped=[float(a) for a in lv.dropped_areas]) for lv in level_list],
        components=components, edges=edges, paths=paths, segments=segments, representatives=reps,
        surfaces={(lv.index, k): c for lv in level_list for k, c in enumerate(lv.components)},
        coarse=coarse, dense=dense, notes=notes,
    )


# ----------------------------------------------------------------------------- helpers

def _check_common(*, coarse_points, dense_points, sampling, min_area, seed, levels) -> None:
    check_int("coarse_points", coarse_points, "select")
    check_int("dense_points", dense_points, "select")
    check_choice("sampling", sampling, "select", SAMPLINGS)
    check_int("seed", seed, "select", minimum=0)
    if min_area is not None:
        check_nonnegative("min_area", min_area, "select")
    if levels is not None:
        check_int("levels", levels, "select")


_ADDRESS = re.compile(r"^(tcp|tls|ws|wss|ucx|inproc)://\S+$")


def check_jobs(jobs) -> int:
    """``None`` -> all cores; else an integer >= 1."""
    if jobs is None:
        return max(1, os.cpu_count() or 1)
    if isinstance(jobs, bool) or not isinstance(jobs, int) and not hasattr(jobs, "__index__") or int(jobs) < 1:
        raise ParameterError(f"The 'jobs' parameter of select must be an integer >= 1 (or None for all "
                             f"cores). Got {jobs!r} instead.")
    return int(jobs)


def _make_context(cache, jobs, scheduler, progress, reuse) -> _Context:
    if scheduler is not None and isinstance(scheduler, str) and not _ADDRESS.match(scheduler):
        raise ParameterError(f"The 'scheduler' parameter of select must be a Dask scheduler address like "
                             f"'tcp://host:8786'. Got {scheduler!r} instead.")
    return _Context(check_cache(cache), check_jobs(jobs), scheduler,
                    progress or (lambda stage, done, total: None), reuse if reuse is not None else Reuse())


def sampling_resolution(largest_area: float, dense_points: int) -> float | None:
    """Typical spacing ``sqrt(area / n)`` of the dense samples, in world units.

    The Hausdorff distance between two independent samplings of one surface
    is of this order, so deviations below it are sampling noise.
    """
    if largest_area <= 0:
        return None
    return math.sqrt(largest_area / dense_points)


def _area_of(levels: list[Level], node: Node) -> float:
    return levels[node[0]].components[node[1]].area


_cache.code_fingerprints()  # hash the stages' code as loaded, not as it may be on disk later
