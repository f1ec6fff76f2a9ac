"""The stages of a run: one registry entry each, and what each computes and stores.

A stage is one memoizable step of :func:`pcsel.select`. Its :class:`Stage`
entry in :data:`STAGES` says everything the rest of pcsel needs to know about
it, and every other table is derived from it:

- ``version``: bumped by hand to invalidate the stage's cache entries;
- ``code`` and ``libs``: the modules whose source it runs and the libraries
  it calls, hashed into its cache keys (:func:`pcsel.cache.code_fingerprint`),
  so an edited module or an upgraded library never serves a stale entry;
- ``task``: the function a worker runs for one call (a level, a pair of
  levels, a path), or None for stages memoized inside another one (a
  window's plan, a deviation) or outside the driver (thumbnails);
- ``codec``: how a result becomes a cache entry's ``(arrays, values)`` and back.

Registering a new stage is one entry here. Tasks and codecs are module-level
functions of numpy data and frozen dataclasses (they run in other processes);
the heavy libraries are imported where a task first needs them, so that the
registry itself is cheap to import.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["Stage", "STAGES", "offsets_of", "ragged", "unragged"]


@dataclass(frozen=True)
class Stage:
    """One cached stage.

    Attributes
    ----------
    name : str
        Its name in cache keys, folders and reuse reports.
    version : int
        Explicit version; bump it to invalidate the stage's entries.
    doc : str
        What one entry holds.
    code : tuple of str
        Modules whose source the stage runs (hashed into its keys).
    libs : tuple of str
        Libraries it calls (their versions are hashed into its keys).
    task : callable, optional
        ``task(*args) -> result``, one call of the stage (run in any process).
    encode, decode : callable, optional
        ``encode(result) -> (arrays, values)``; ``decode(entry or None) -> result or None``.
    """

    name: str
    version: int
    doc: str
    code: tuple[str, ...]
    libs: tuple[str, ...]
    task: Callable | None = None
    encode: Callable | None = None
    decode: Callable | None = None


# ----------------------------------------------------------------------------- ragged layout

def offsets_of(items: Sequence[np.ndarray]) -> np.ndarray:
    """(K + 1,) int64 CSR offsets of a list of arrays: item ``k`` is rows ``offsets[k]:offsets[k + 1]``."""
    offsets = np.zeros(len(items) + 1, dtype=np.int64)
    offsets[1:] = np.cumsum([a.shape[0] for a in items])
    return offsets


def ragged(items: Sequence[np.ndarray], width: int, dtype) -> tuple[np.ndarray, np.ndarray]:
    """CSR layout of a list of (N_k, width) arrays: ``(data, offsets)`` with ``offsets`` (K + 1,)."""
    offsets = offsets_of(items)
    data = np.concatenate(items) if items else np.zeros((0, width), dtype)
    return np.ascontiguousarray(data), offsets


def unragged(data: np.ndarray, offsets: np.ndarray) -> list[np.ndarray]:
    """The list of arrays of a CSR layout (views of ``data``)."""
    return [data[offsets[k]:offsets[k + 1]] for k in range(offsets.shape[0] - 1)]


# ----------------------------------------------------------------------------- tasks

def _writeable(obj):
    """``obj`` with read-only arrays copied (joblib memory-maps, Dask and the cache give arrays
    read-only; Open3D only takes writeable buffers)."""
    from .components import Component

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


def run(stage: str, args: tuple):
    """One call of ``stage``'s task on ``args`` (read-only arrays made writeable first)."""
    return STAGES[stage].task(*_writeable(args))


def _run_level(build, area_floor: float, volume=None):
    """Components of one level, their dropped areas and the builder's notes.

    ``volume``: the volume of a :class:`~pcsel.inputs.VolumeLevel` shipped on
    its own (one shared copy for all levels, see :meth:`pcsel.executor.Executor.share`).
    """
    if volume is not None:
        build = build.on(volume)
    comps, dropped, notes = build(area_floor)
    return list(comps), [float(a) for a in dropped], list(notes)


def _run_clouds(components, counts, seed: int, stage: str, sampling: str):
    from .level import SpilledLevel
    from .sampling import level_clouds

    if isinstance(components, SpilledLevel):  # sent by reference: read from the run's mesh file
        components = components.components()
    return level_clouds(components, counts, seed=seed, stage=stage, sampling=sampling)


def _run_table(coarse_a, coarse_b, measure: str, seed: int):
    from .matching import distance_table

    return distance_table(coarse_a, coarse_b, measure=measure, seed=seed)


def _run_refinement(clouds, areas, epsilon, method, measure, seed, cache, cloud_ids, deviation="samples",
                    meshes=None, mesh_ids=None, radius=None, start=0, until=None):
    from .cache import Reuse
    from .refinement import refine

    inner = Reuse()
    segments = refine(clouds, areas, epsilon, method=method, measure=measure, seed=seed,
                      cache=cache, cloud_ids=cloud_ids, reuse=inner, deviation=deviation, meshes=meshes,
                      mesh_ids=mesh_ids, radius=radius, start=start, until=until)
    return segments, inner


# ----------------------------------------------------------------------------- codecs
# Stage results <-> (arrays, values) of a cache entry; ragged data in CSR layout.

def _level_encode(result) -> tuple[dict, dict]:
    comps, dropped, notes = result
    vdata, voff = ragged([c.vertices for c in comps], 3, np.float64)
    tdata, toff = ragged([c.triangles for c in comps], 3, np.int32)
    return (dict(vertices=vdata, vertex_offsets=voff, triangles=tdata, triangle_offsets=toff,
                 areas=np.array([c.area for c in comps], dtype=np.float64),
                 centroids=np.array([c.centroid for c in comps], dtype=np.float64).reshape(-1, 3),
                 dropped=np.array(dropped, dtype=np.float64)), {"notes": list(notes)})


def _level_decode(entry):
    from .components import Component

    if entry is None:
        return None
    a = entry.arrays
    verts = unragged(a["vertices"], a["vertex_offsets"])
    tris = unragged(a["triangles"], a["triangle_offsets"])
    comps = [Component(v, t, float(area)) for v, t, area in zip(verts, tris, a["areas"].tolist())]
    for comp, centroid in zip(comps, a["centroids"]):
        # the level stage may compute centroids its own way (bincount): keep its exact value
        comp.__dict__["centroid"] = np.array(centroid)
    return comps, [float(x) for x in a["dropped"].tolist()], list(entry.values.get("notes", []))


def _clouds_encode(clouds) -> tuple[dict, dict]:
    data, off = ragged(list(clouds), 3, np.float64)
    return dict(points=data, offsets=off), {}


def _clouds_decode(entry):
    return None if entry is None else unragged(entry.arrays["points"], entry.arrays["offsets"])


def _table_encode(table) -> tuple[dict, dict]:
    return dict(table=np.asarray(table, dtype=np.float64)), {}


def _table_decode(entry):
    return None if entry is None else entry.arrays["table"]


def plan_encode(plan) -> tuple[dict, dict]:
    """A :class:`~pcsel.transport.TransportPlan` as a cache entry's ``(arrays, values)``."""
    arrays = dict(rows=plan.rows, cols=plan.cols, mass=plan.mass)
    if plan.u is not None:
        arrays["u"] = plan.u
    if plan.v is not None:
        arrays["v"] = plan.v
    return arrays, dict(cost=plan.cost, n=plan.n, m=plan.m, method=plan.method, certified=plan.certified,
                        gap=plan.gap)


def plan_decode(entry):
    """The :class:`~pcsel.transport.TransportPlan` of a cache entry (None for a miss)."""
    from .transport import TransportPlan

    if entry is None:
        return None
    a, v = entry.arrays, entry.values
    return TransportPlan(a["rows"], a["cols"], a["mass"], float(v["cost"]), int(v["n"]), int(v["m"]),
                         str(v["method"]), bool(v["certified"]), a.get("u"), a.get("v"),
                         float(v.get("gap", 0.0)))


def deviation_encode(d: float) -> tuple[dict, dict]:
    return {}, {"d": float(d)}


def deviation_decode(entry):
    if entry is None or not isinstance(entry.values.get("d"), float):
        return None
    return entry.values["d"]


def motion_encode(motion) -> tuple[dict, dict]:
    """A window's :class:`~pcsel.deviation.Motion` as a cache entry (every field; None ones left out)."""
    arrays = dict(targets_f=motion.targets_f, targets_l=motion.targets_l)
    for name in ("bend_f", "bend_l", "long_f", "long_l"):
        if getattr(motion, name) is not None:
            arrays[name] = getattr(motion, name)
    return arrays, {"reach": None if motion.reach is None else float(motion.reach)}


def motion_decode(entry):
    from .deviation import Motion

    if entry is None:
        return None
    a, reach = entry.arrays, entry.values.get("reach")
    if reach is not None and not isinstance(reach, float):
        return None
    return Motion(a["targets_f"], a["targets_l"], a.get("bend_f"), a.get("bend_l"), reach,
                  a.get("long_f"), a.get("long_l"))


def surface_deviation_encode(d) -> tuple[dict, dict]:
    return {}, {"d": float(d.value), "exact": bool(d.exact)}


def surface_deviation_decode(entry):
    from .deviation import Deviation

    if entry is None:
        return None
    d, exact = entry.values.get("d"), entry.values.get("exact")
    if not isinstance(d, float) or not isinstance(exact, bool) or not d >= 0.0:
        return None
    return Deviation(d, exact)


def _segments_encode(result) -> tuple[dict, dict]:
    segments, _inner = result
    return {}, dict(segments=[[s.start, s.end, list(s.deviations)] for s in segments])


def _segments_decode(entry):
    from .refinement import Segment

    if entry is None:
        return None
    return [Segment(int(a), int(b), tuple(float(x) for x in d)) for a, b, d in entry.values["segments"]], None


# ----------------------------------------------------------------------------- the registry

_TRANSPORT = ("pcsel.transport", "pcsel._sparse_mcf", "pcsel._primal_dual")

STAGES: dict[str, Stage] = {s.name: s for s in (
    Stage("levels", 2, "isosurface + components of one level (meshes, CSR) and its notes",
          code=("pcsel.isosurface", "pcsel.components", "pcsel.inputs", "pcsel.io"),
          libs=("numpy", "scipy", "skimage", "vtk", "open3d"),
          task=_run_level, encode=_level_encode, decode=_level_decode),
    Stage("clouds", 1, "coarse or dense clouds of one level (CSR)",
          code=("pcsel.sampling",), libs=("numpy", "open3d"),
          task=_run_clouds, encode=_clouds_encode, decode=_clouds_decode),
    Stage("table", 1, "coarse MCF distances between two consecutive levels",
          code=("pcsel.matching",) + _TRANSPORT, libs=("numpy", "scipy", "ot"),
          task=_run_table, encode=_table_encode, decode=_table_decode),
    Stage("refinement", 1, "segments of one path at one epsilon",
          code=("pcsel.refinement", "pcsel.interpolation", "pcsel.hausdorff", "pcsel.deviation") + _TRANSPORT,
          libs=("numpy", "scipy", "ot", "open3d"),
          task=_run_refinement, encode=_segments_encode, decode=_segments_decode),
    Stage("plan", 2, "transport plan of one refinement window (f, l); 2: stores the gap bound",
          code=_TRANSPORT, libs=("numpy", "scipy", "ot"), encode=plan_encode, decode=plan_decode),
    Stage("deviation", 1, "Hausdorff distance of one node to one interpolate",
          code=("pcsel.hausdorff",), libs=("numpy", "scipy", "open3d"),
          encode=deviation_encode, decode=deviation_decode),
    Stage("motion", 1, "where both ends' vertices of one refinement window go (surface deviation)",
          code=("pcsel.deviation",) + _TRANSPORT, libs=("numpy", "scipy", "open3d"),
          encode=motion_encode, decode=motion_decode),
    Stage("surface-deviation", 1, "surface deviation of one node from one window's interpolate at t "
          "(exact, or a lower bound above the epsilon it was tested against)",
          code=("pcsel.deviation",), libs=("numpy", "scipy", "open3d"),
          encode=surface_deviation_encode, decode=surface_deviation_decode),
    Stage("baselines", 1, "contour tree and similarity map of the levels (pcsel.baselines)",
          code=("pcsel.baselines", "pcsel.inputs", "pcsel.io", "pcsel.isosurface"),
          libs=("numpy", "scipy", "skimage")),
    Stage("thumbnail", 1, "off-screen render of one component (PNG bytes; pcsel.viz.render)",
          code=("pcsel.viz.render",), libs=("open3d", "PIL")),
)}
