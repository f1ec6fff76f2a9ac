"""The driver: input set -> levels -> clouds -> paths -> representatives.

:func:`select` validates its options once (:mod:`pcsel.options`), resolves
the input once (:mod:`pcsel.inputs`), and wires the stages of
:data:`pcsel.stages.STAGES` by explicit calls, each run through the run's
:class:`~pcsel.executor.Executor` (cache hits read back, misses computed in
this process, in worker processes or on a Dask cluster):

1. ``levels`` -- isosurface of one level split into components (or the
   components of one level's files), small ones dropped and reported;
2. ``clouds`` -- coarse and dense Poisson-disk clouds at one density per
   stage, set by the largest component of the whole set;
3. ``table`` -- coarse MCF distances between consecutive levels, matched
   greedily into paths (Sec. 5, :mod:`pcsel.matching`);
4. ``refinement`` -- each path subdivided against epsilon (Sec. 6,
   :mod:`pcsel.refinement`), its windows' ``plan`` and ``deviation`` memoized;
5. ``baselines`` -- the contour tree and similarity map on the same components.

Stages 1-2 together are :func:`sampled_levels` (the levels of an input with
their clouds), which other selection methods reuse. Results are
bit-identical with or without cache, for any ``jobs``.

Memory: levels are streamed. Each level's meshes (float32 vertices where
exact, int32 triangles) are appended to a file in the run's scratch folder
as soon as the level is built and dropped from memory; after the surfaces
stage the file is mapped once, copy-on-write, and every component is a view
of it (resident only while read, reclaimable). Local workers get the volume
as one read-only map of a ``.npy`` written once, and sampling tasks get a
level's place in the mesh file: nothing large is copied per call. Without a
scratch folder (no space, not POSIX) the same run keeps the meshes in memory.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from . import __version__
from . import cache as _cache
from .cache import Reuse, stage_key
from .errors import InputError
from .executor import Executor, Progress
from .inputs import FrameLevel, InputSet, VolumeLevel, resolve_input
from .level import Level, MeshSpill, SpilledLevel
from .matching import Edge, Node, build_paths, match_levels
from .options import Options, RunOptions
from .refinement import chunk_starts, join_chunks
from .sampling import cloud_counts
from .selection import ComponentRecord, SegmentRecord, Selection
from .stages import _run_refinement

__all__ = ["Progress", "SampledLevels", "sampled_levels", "sampling_resolution", "select"]

#: Default minimum component area for volumes, in cell areas (smallest spacing squared).
MIN_AREA_CELLS = 4.0

_RUN_FIELDS = ("cache", "jobs", "scheduler", "progress", "reuse")


def _options(kw: dict) -> tuple[Options, RunOptions]:
    """:func:`select`'s keyword arguments as validated option groups (the run's own group last)."""
    kw.pop("source")
    run = {k: kw.pop(k) for k in _RUN_FIELDS if k in kw}
    return Options.from_kwargs(**kw), RunOptions(**run)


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
    notes : list of str
        What the user should know about the input and its levels.
    why : list of str
        ``levels="auto"``: why each level is there (``grid``, ``change``, ``event``,
        :mod:`pcsel.adaptive`); empty otherwise.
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
    notes: list = field(default_factory=list)
    why: list = field(default_factory=list)

    def clouds(self, stage: str, level: int) -> list[np.ndarray]:
        """Clouds of one level's components, in component order."""
        store = self.coarse if stage == "coarse" else self.dense
        return [store[(level, k)] for k in range(len(self.levels[level].components))]


def sampled_levels(source, *, levels: int | str | None = None, isovalues=None, value_range=None,
                   isovalue: float | None = None, max_levels: int | None = None, grid_levels: int | None = None,
                   event_tolerance: float | None = None, spacing=None, shape=None, dtype=None,
                   byteorder: str = "little", max_memory=None, coarse_points: int = 256, dense_points: int = 4096,
                   sampling: str = "poisson", min_area: float | None = None, seed: int = 0,
                   cache=None, jobs: int | None = None, scheduler=None,
                   progress: Progress | None = None, reuse: Reuse | None = None) -> SampledLevels:
    """The levels of an input (components) and their coarse and dense clouds.

    The part of :func:`select` that any selection method needs; parameters
    as in :func:`select`.
    """
    opts, run = _options(dict(locals(), epsilon=1.0))
    with run.executor() as ex:
        return _sampled_levels(ex, source, opts)


def _sampled_levels(ex: Executor, source, opts: Options) -> SampledLevels:
    sa = opts.sampling

    def floor_of(inp: InputSet) -> float:
        return MIN_AREA_CELLS * inp.cell_area if opts.levels.min_area is None else opts.levels.min_area

    def ship_level(i, args):  # a volume level's volume goes once to all workers, not once per call
        build = args[0]
        if isinstance(build, FrameLevel):  # a series' file: read here once, shared like any volume
            return (build.on(None), *args[1:], ex.share(build.volume()))
        return (build.on(None), *args[1:], ex.share(build.volume)) if isinstance(build, VolumeLevel) else args

    # each level's meshes go to the run's mesh file as the level arrives: never all of them in memory
    spill = MeshSpill(ex.scratch())
    ex.keep(spill)
    why: list = []
    if opts.levels.levels == "auto":  # 1. levels chosen adaptively (pcsel.adaptive), then spilled in order
        from .adaptive import search

        auto = search(ex, source, opts, floor_of, ship=ship_level)
        inp, area_floor, level_keys, why = auto.input, auto.area_floor, auto.level_keys, auto.why
        built = [(spill.put(c), d, n) for c, d, n in auto.built]
        del auto
    else:
        inp = resolve_input(source, opts.levels, opts.read)
        area_floor = floor_of(inp)

        # 1. levels and components
        level_fps = inp.fingerprints() if ex.cache is not None else [None] * len(inp.builders)
        level_keys = [stage_key("levels", level=fp, min_area=area_floor) if fp else None for fp in level_fps]
        built = ex.memo_map("levels", "surfaces", level_keys, [(b, area_floor) for b in inp.builders],
                            ship=ship_level, keep=lambda res: (spill.put(res[0]), res[1], res[2]))
    notes = list(inp.notes)  # the builders' notes after the input's, in level order
    for _c, _d, level_notes in built:
        notes += [n for n in level_notes if n not in notes]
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
    resolution = sampling_resolution(largest, sa.dense_points) if sa.sampling == "poisson" else None

    # 2. clouds: the density is global, so a key holds the per-component counts
    jobs, keys = [], []
    for i, lv in enumerate(level_list):
        comps = list(lv.components)
        for stage, size in (("coarse", sa.coarse_points), ("dense", sa.dense_points)):
            counts = cloud_counts(comps, size, largest, largest_points)
            jobs.append((comps, counts, sa.seed, stage, sa.sampling))
            keys.append(stage_key("clouds", level=level_keys[i], stage=stage, counts=counts, seed=sa.seed,
                                  sampling=sa.sampling) if level_keys[i] else None)

    scattered: dict = {}  # Dask: each level's components once for both stages, released after them

    def ship_clouds(j, args):
        if ex.on_dask:  # one scattered copy of the level for both stages
            return (ex.share(args[0], scattered), *args[1:])
        level = stored[j // 2]  # local workers: the level's place in the mesh file
        return (level, *args[1:]) if isinstance(level, SpilledLevel) else args

    clouds = ex.memo_map("clouds", "sampling", keys, jobs, ship=ship_clouds)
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
                         coarse_ids, dense_ids, level_keys, notes, why)


# ----------------------------------------------------------------------------- driver

def select(source, *, epsilon: float, levels: int | str | None = None, isovalues=None, value_range=None,
           isovalue: float | None = None, max_levels: int | None = None, grid_levels: int | None = None,
           event_tolerance: float | None = None, spacing=None, shape=None, dtype=None, byteorder: str = "little",
           max_memory=None,
           coarse_points: int = 256, dense_points: int = 4096, sampling: str = "poisson",
           min_area: float | None = None, measure: str = "uniform", refinement: str = "greedy",
           seed: int = 0, progress: Progress | None = None, cache=None, jobs: int | None = None,
           scheduler=None, reuse: Reuse | None = None, method: str = "pcsel",
           deviation: str = "surface") -> Selection:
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
    levels : int or "auto", optional
        Number of isovalues evenly spaced strictly inside the data range (or
        ``value_range``): ``lo + (i + 1)(hi - lo)/(levels + 1)``. Default 32.
        ``"auto"`` (volumes swept over isovalues): a uniform grid of
        ``grid_levels`` refined where matched components of consecutive levels
        differ by more than epsilon and around every change in the component
        count (:mod:`pcsel.adaptive`); ``levels[].why`` records each level's reason.
    max_levels, grid_levels, event_tolerance : optional
        ``levels="auto"`` only: the budget of levels in all (default 128), the
        starting grid (default 16) and the width events are bracketed to, as a
        fraction of the value range (default 0.005).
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
    refinement : {"greedy", "split", "optimal"}
        Path subdivision scheme (see :mod:`pcsel.refinement`): the paper's
        growing windows, splitting at the worst node, or the fewest
        representatives (a shortest path over the feasible windows).
    deviation : {"surface", "samples"}
        How a node's deviation from an interpolate is measured. ``surface``
        (default): between the surfaces themselves -- the end meshes advected
        along the smoothed transport plan against the node's mesh, exact
        point-to-triangle distances (:mod:`pcsel.deviation`), a noise floor
        far below a cell. ``samples``: Hausdorff distance between the node's
        dense cloud and the interpolated cloud (the paper's literal reading),
        whose floor is the dense sample spacing ``parameters.resolution``.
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
    opts, run = _options(dict(locals()))
    with run.executor() as ex:
        sl = _sampled_levels(ex, source, opts)
        sel = _select(ex, sl, opts)
        return _baselines_stage(ex, sl, sel, opts.refine.method)


def _baselines_stage(ex: Executor, sl: SampledLevels, sel: Selection, method: str) -> Selection:
    """:func:`pcsel.baselines.with_baselines` (contour tree, similarity map), memoized.

    They depend on the levels (whose keys hold the input's content hash, the
    isovalues and min_area), pcsel's representatives (the similarity map's
    budget) and the method; the entry keeps what ``with_baselines`` changed.
    """
    from .baselines import with_baselines  # contour tree and similarity map on the same components

    key = None
    if ex.cache is not None and sl.level_keys and all(sl.level_keys):
        # method "pcsel" reads pcsel's representatives only for the similarity map's budget (the
        # number of levels they lie on); a baseline method also records them as baselines["pcsel"]
        needs = ({"budget": len({lv for lv, _ in sel.representatives})} if method == "pcsel" else
                 {"representatives": [list(n) for n in sel.representatives]})
        key = stage_key("baselines", levels=sl.level_keys, method=method, **needs)
        entry = ex.cache.load("baselines", key)
        if entry is not None:
            v = entry.values
            ex.reuse.add("baselines", reused=1)
            return replace(sel, parameters={**sel.parameters, **v["parameters"]},
                           baselines={k: [tuple(n) for n in ns] for k, ns in v["baselines"].items()},
                           representatives=[tuple(n) for n in v.get("representatives", sel.representatives)])
    out = with_baselines(sel, method, sl.input.volumes, sl.input.isovalues)
    _cache.COMPUTED["baselines"] += 1
    ex.reuse.add("baselines", computed=1)
    if key is not None and out.notes == sel.notes:  # a recorded failure is not kept
        values = {"parameters": {k: x for k, x in out.parameters.items() if sel.parameters.get(k, object()) != x},
                  "baselines": {k: [list(n) for n in ns] for k, ns in out.baselines.items()}}
        if out.representatives != sel.representatives:
            values["representatives"] = [list(n) for n in out.representatives]
        ex.cache.store("baselines", key, values=values)
    return out


def _select(ex: Executor, sl: SampledLevels, opts: Options) -> Selection:
    inp, level_list = sl.input, sl.levels
    rf, sa = opts.refine, opts.sampling
    n = len(level_list)
    eps_world = rf.epsilon * inp.unit
    notes: list[str] = list(sl.notes)  # masked NaN voxels, dropped NaN points, empty isovalues
    if rf.deviation == "samples" and sl.resolution is not None and eps_world < sl.resolution:
        notes.append(f"epsilon {eps_world:.3g} (world units) is below the dense sampling resolution "
                     f"~{sl.resolution:.3g}: deviations that small are sampling noise; raise dense_points "
                     f"or use deviation 'surface'.")
    if rf.deviation == "surface" and any(c.is_cloud for lv in level_list for c in lv.components):
        notes.append("deviation 'surface' on point clouds: a cloud is its own surface (point-to-point "
                     "distances to the input points), so deviations below ~1.5 input point spacings are "
                     "sampling noise.")
    tseed = opts.transport_seed

    # 3. matching
    args, keys = [], []
    for i in range(n - 1):
        a, b = sl.clouds("coarse", i), sl.clouds("coarse", i + 1)
        args.append((a, b, rf.measure, sa.seed))
        ids = [sl.coarse_ids.get((j, k)) for j in (i, i + 1) for k in range(len(level_list[j].components))]
        keys.append(stage_key("table", a=[sl.coarse_ids[(i, k)] for k in range(len(a))],
                              b=[sl.coarse_ids[(i + 1, k)] for k in range(len(b))], measure=rf.measure,
                              seed=tseed) if ex.cache is not None and all(ids) else None)
    ex.report("matching", 0, max(n - 1, 0))
    tables = ex.memo_map("table", "matching", keys, args) if args else []
    edges: list[Edge] = []
    for i, table in enumerate(tables):
        edges += match_levels(i, table)
    ex.report("matching", max(n - 1, 0), max(n - 1, 0))
    paths = build_paths([len(lv.components) for lv in level_list], edges)

    # 4. refinement: one task per path, or per chunk of a path's greedy walk (refinement.join_chunks)
    surface = rf.deviation == "surface"
    radius = deviation_radius(sl.resolution) if surface else None
    tasks = []  # per path: (its task arguments but the chunk, its key parts or None)
    for path in paths:
        clouds = [sl.dense[node] for node in path]
        areas = [_area_of(level_list, node) for node in path]
        ids = [sl.dense_ids.get(node) for node in path] if ex.cache is not None else None
        extra, key_extra = ("samples", None, None, None), {}
        if surface:
            mesh_ids = ([f"{sl.level_keys[lv]}:{k}" if sl.level_keys[lv] else None for lv, k in path]
                        if ex.cache is not None else None)
            extra = ("surface", [level_list[lv].components[k] for lv, k in path], mesh_ids, radius)
            key_extra = dict(deviation="surface", meshes=mesh_ids, radius=radius)
        key = (dict(clouds=ids, areas=areas, epsilon=eps_world, method=rf.refinement, measure=rf.measure,
                    seed=tseed, **key_extra)
               if ids and all(ids) and (not surface or all(key_extra["meshes"])) else None)
        tasks.append(((clouds, areas, eps_world, rf.refinement, rf.measure, sa.seed, ex.cache, ids, *extra), key))
    starts = _chunks(ex, paths, level_list, sl.dense, rf.refinement, surface)
    args, keys, owner = [], [], []
    for p, ((base, key), st) in enumerate(zip(tasks, starts)):
        for c, start in enumerate(st):
            until = st[c + 1] if c + 1 < len(st) else None
            args.append((*base, start, until))
            chunk = {} if len(st) == 1 else dict(start=start, until=until)
            keys.append(stage_key("refinement", **key, **chunk) if key is not None else None)
            owner.append((p, start))
    refined = ex.memo_map("refinement", "refinement", keys, args)
    segments: list[SegmentRecord] = []
    fallbacks = 0

    def account(inner) -> None:
        nonlocal fallbacks
        if inner is not None:
            ex.reuse.merge(inner)
            fallbacks += inner.computed["dense-fallback"]

    by_path: dict[int, list] = {}
    for (p, start), (segs, inner) in zip(owner, refined):
        account(inner)
        by_path.setdefault(p, []).append((start, segs))
    for p, path in enumerate(paths):
        chunks = by_path[p]
        if len(chunks) == 1:
            segs = chunks[0][1]
        else:
            base = tasks[p][0]

            def resume(pos, targets, base=base):  # a walk that met no later chunk: on, here
                got, inner = _run_refinement(*base, pos, targets)
                account(inner)
                return got

            segs = join_chunks(len(path), chunks, resume)
        for seg in segs:
            segments.append(SegmentRecord(p, tuple(path[seg.start: seg.end + 1]), seg.deviations))
    ex.report("refinement", len(args), len(args))
    if fallbacks:
        notes.append(f"{fallbacks} interpolation plan(s) could not be certified by the sparse transport solver "
                     f"and were re-solved exactly by the dense solver (method 'dense-fallback').")
    reps = sorted({s.nodes[0] for s in segments} | {s.nodes[-1] for s in segments})

    coarse, dense = sl.coarse, sl.dense
    components = [ComponentRecord(lv.index, k, float(c.area), int(coarse[(lv.index, k)].shape[0]),
                                  int(dense[(lv.index, k)].shape[0]), tuple(float(x) for x in c.centroid))
                  for lv in level_list for k, c in enumerate(lv.components)]
    parameters = opts.parameters(source=inp.source, kind=inp.kind, unit=inp.unit, min_area=sl.min_area,
                                 resolution=sl.resolution)
    return Selection(
        version=__version__, parameters=parameters,
        levels=[dict(index=lv.index, value=lv.value, source=lv.source, components=len(lv.components),
                     dropped=[float(a) for a in lv.dropped_areas], **({"why": sl.why[lv.index]} if sl.why else {}))
                for lv in level_list],
        components=components, edges=edges, paths=paths, segments=segments, representatives=reps,
        surfaces={(lv.index, k): c for lv in level_list for k, c in enumerate(lv.components)},
        coarse=coarse, dense=dense, notes=notes,
    )


# ----------------------------------------------------------------------------- helpers

def sampling_resolution(largest_area: float, dense_points: int) -> float | None:
    """Typical spacing ``sqrt(area / n)`` of the dense samples, in world units.

    The Hausdorff distance between two independent samplings of one surface
    is of this order, so deviations below it are sampling noise.
    """
    if largest_area <= 0:
        return None
    return math.sqrt(largest_area / dense_points)


def deviation_radius(resolution: float | None) -> float | None:
    """Median radius of the surface deviation (world units, :func:`pcsel.deviation.default_radius`).

    From the dense sample spacing (``resolution``): Poisson sampling puts one
    density on every component. None where there is none (point clouds,
    ``sampling="vertices"``): each window then derives its own from its clouds.
    """
    from .deviation import default_radius

    return default_radius(resolution) if resolution is not None and resolution > 0 else None


def _chunks(ex: Executor, paths, levels: list[Level], dense, method: str, surface: bool) -> list[list[int]]:
    """Where each path's refinement tasks start: ``[0]``, or several chunks of its greedy walk.

    With several workers, a path holding more than one worker's share of the
    work (its nodes' vertex counts, surface deviation; dense points, samples)
    is walked from ``round(share)`` starts at once (:func:`pcsel.refinement.join_chunks`
    joins them into the one walk from 0): one long path no longer holds the
    whole stage on one worker. Never changes a result: only where it runs.
    """
    workers = ex.jobs if not ex.on_dask else max(ex.jobs, 2)
    if method != "greedy" or workers < 2 or not paths:
        return [[0] for _ in paths]

    def weight(node) -> float:
        if surface:
            return float(levels[node[0]].components[node[1]].vertices.shape[0])
        return float(dense[node].shape[0])

    weights = [[weight(node) for node in path] for path in paths]
    total = sum(sum(w) for w in weights)
    out = []
    for path, w in zip(paths, weights):
        share = workers * sum(w) / total if total > 0 else 0.0
        out.append(chunk_starts(len(path), round(share), w) if share >= 1.5 else [0])
    return out


def _area_of(levels: list[Level], node: Node) -> float:
    return levels[node[0]].components[node[1]].area


_cache.code_fingerprints()  # hash the stages' code as loaded, not as it may be on disk later
