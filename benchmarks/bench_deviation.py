"""Surface deviation (``pcsel.deviation``) against today's sample Hausdorff (``pcsel.hausdorff``).

Two questions, each answered for both methods in the same run:

1. **Floor** -- a component against a re-sampled copy of itself. The window
   runs from the component (dense cloud ``A``) to itself (cloud ``B``, another
   seed); the node is the component again. Samples: Hausdorff distance between
   a third sampling ``C`` and the MCF interpolate of ``A`` and ``B`` (what
   refinement measures today). Surface: :func:`pcsel.deviation.surface_deviation`.
   Both maximised over ``t`` in {0.25, 0.5, 0.75}; in cells (smallest voxel
   spacing). Data sets: the distorted sphere, the CT skull (skipped when
   ``/work/shared/data`` lacks it) and the Rayleigh-Taylor volume.
2. **Time** per (window, node) and per window at realistic sizes: the
   Rayleigh-Taylor mixing layer (128x128x256; ``--quick``: 64x64x128). Per
   window: the transport plan (shared by both methods, for scale) and the
   motion (surface only). Per node: the sample Hausdorff (interpolate + k-d
   tree query, the node's tree kept as refinement keeps it), the surface
   deviation without a bound (exact value) and with ``bound = 1 cell`` (the
   refinement's early reject); node scenes already built (built once per node
   and reused by every window: timed separately).

Usage::

    python benchmarks/bench_deviation.py           # full sizes (several minutes)
    python benchmarks/bench_deviation.py --quick   # small sizes (about a minute)

Writes ``benchmarks/results/deviation.json`` and ``deviation.md``. The
machine may be shared: compare the ratios within one run, not seconds across
runs (the load average is recorded).
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import time

import numpy as np

from pcsel import datasets
from pcsel import deviation as dv
from pcsel.components import split_components
from pcsel.hausdorff import CloudTrees, hausdorff
from pcsel.interpolation import interpolate, interpolation_parameter
from pcsel.isosurface import isosurface_mesh
from pcsel.sampling import points_for_area, sample_component
from pcsel.transport import transport_plan

from _common import write_results

DENSE = 4096
TS = (0.25, 0.5, 0.75)


def _load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def _largest(volume, iso: float, cell: float):
    v, t = isosurface_mesh(volume, iso)
    comps, _ = split_components(v, t, 4.0 * cell * cell)
    return comps[0] if comps else None


def _timed(fn, repeats: int):
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


# ----------------------------------------------------------------------------- 1. floor

def floor(name: str, volume, isovalues, cell: float) -> dict:
    comps = [c for c in (_largest(volume, iso, cell) for iso in isovalues) if c is not None]
    largest = max(c.area for c in comps)
    h = math.sqrt(largest / DENSE)
    rows = []
    for iso, comp in zip(isovalues, comps):
        n = points_for_area(comp.area, largest, DENSE)
        A, B, C = (sample_component(comp, n, seed=s) for s in (1, 2, 3))
        plan = transport_plan(A, B)
        surfaces = dv.Surfaces([comp])
        t0 = time.perf_counter()
        motion = dv.window_motion(surfaces[0], surfaces[0], A, B, plan, radius=dv.default_radius(h))
        t_motion = time.perf_counter() - t0
        t0 = time.perf_counter()
        surface = max(dv.surface_deviation(surfaces, 0, 0, 0, motion, t).value for t in TS)
        t_dev = (time.perf_counter() - t0) / len(TS)
        samples = max(hausdorff(C, interpolate(A, B, plan, t)) for t in TS)
        rows.append({"isovalue": iso, "vertices": int(comp.vertices.shape[0]), "points": n,
                     "surface_cells": surface / cell, "samples_cells": samples / cell,
                     "motion_s": round(t_motion, 3), "deviation_s": round(t_dev, 3)})
        print(f"floor {name:17s} iso {iso:<7.4g} V={comp.vertices.shape[0]:7d} n={n:5d}: "
              f"surface {surface / cell:.3f} cells, samples {samples / cell:.3f} cells", flush=True)
    surf = [r["surface_cells"] for r in rows]
    samp = [r["samples_cells"] for r in rows]
    return {"data": name, "h_cells": h / cell, "components": rows,
            "surface_median": statistics.median(surf), "surface_max": max(surf),
            "samples_median": statistics.median(samp), "samples_max": max(samp)}


# ----------------------------------------------------------------------------- 2. time

def window_timing(label: str, comps, cell: float, repeats: int, *, copy: bool = False) -> dict:
    """Time one window: ``comps`` = [f, nodes..., l] (``copy``: f = o = l, ``B`` re-sampled)."""
    largest = max(c.area for c in comps)
    h = math.sqrt(largest / DENSE)
    counts = [points_for_area(c.area, largest, DENSE) for c in comps]
    clouds = [sample_component(c, n, seed=10 + k) for k, (c, n) in enumerate(zip(comps, counts))]
    if copy:
        clouds[-1] = sample_component(comps[-1], counts[-1], seed=99)
        clouds[1:-1] = [sample_component(c, n, seed=77) for c, n in zip(comps[1:-1], counts[1:-1])]
    surfaces = dv.Surfaces(comps)
    t0 = time.perf_counter()
    for k in range(len(comps)):
        surfaces[k].scene
        surfaces[k].distances(comps[k].vertices[:1])  # Open3D builds the BVH on the first query
        surfaces[k].groups()
    scenes = (time.perf_counter() - t0) / len(comps)
    f, l = 0, len(comps) - 1
    t_plan, plan = _timed(lambda: transport_plan(clouds[f], clouds[l]), 1)
    t_motion, motion = _timed(lambda: dv.window_motion(surfaces[f], surfaces[l], clouds[f], clouds[l], plan,
                                                       radius=dv.default_radius(h)), 1)
    trees = CloudTrees(clouds)
    nodes = []
    for o in range(1, l):
        t = interpolation_parameter(comps[f].area, comps[o].area, comps[l].area, o / l)
        trees[o].tree  # refinement keeps the node's tree across windows
        t_cloud, hd = _timed(lambda: trees.hausdorff(o, interpolate(clouds[f], clouds[l], plan, t)), repeats)
        t_full, full = _timed(lambda: dv.surface_deviation(surfaces, o, f, l, motion, t), repeats)
        t_bound, early = _timed(lambda: dv.surface_deviation(surfaces, o, f, l, motion, t, bound=cell), repeats)
        assert (early.value > cell) == (full.value > cell)
        nodes.append({"node": o, "t": round(t, 4), "vertices": int(comps[o].vertices.shape[0]),
                      "samples_cells": hd / cell, "surface_cells": full.value / cell,
                      "samples_s": t_cloud, "surface_s": t_full, "surface_bound_s": t_bound,
                      "bound_exact": early.exact,
                      "ratio_surface_vs_samples": t_full / t_cloud,
                      "ratio_bound_vs_samples": t_bound / t_cloud})
        print(f"time  {label:28s} node {o} (t={t:.3f}, V={comps[o].vertices.shape[0]}): "
              f"samples {hd / cell:7.3f} cells {t_cloud * 1e3:8.1f} ms | surface {full.value / cell:7.3f} cells "
              f"{t_full * 1e3:8.1f} ms, bound 1 cell {t_bound * 1e3:8.1f} ms ({'pass' if early.exact else 'reject'})",
              flush=True)
    print(f"time  {label:28s} window: plan {t_plan:.2f} s, motion {t_motion:.2f} s, "
          f"scenes {scenes:.2f} s per node (once)", flush=True)
    return {"window": label, "vertices": [int(c.vertices.shape[0]) for c in comps], "points": counts,
            "h_cells": h / cell, "plan_s": t_plan, "motion_s": t_motion, "scene_s_per_node": scenes,
            "nodes": nodes, "load": _load()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes (about a minute)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    repeats = 1 if args.quick else args.repeats
    load_before = _load()

    # 1. floors
    floors = []
    n_sphere = 64
    ds = datasets.distorted_sphere(n_sphere)
    top = datasets.SPHERE_TOP * n_sphere / 2
    isos = [4.0, 8.0, 11.0, 14.0, 17.0] if args.quick else list(np.round(np.linspace(4.0, top - 1.0, 8), 3))
    floors.append(floor("distorted-sphere", ds, isos, 1.0))
    try:
        sk = datasets.skull()
    except Exception as exc:  # the CT skull is optional
        print(f"note: skull skipped ({exc})")
    else:
        cell = min(datasets.SKULL_SPACING)
        floors.append(floor("skull", sk, [2.9], cell))
    rt_shape = (64, 64, 128) if args.quick else (128, 128, 256)
    rt = datasets.rayleigh_taylor(rt_shape)
    isos = [0.3, 0.5, 0.7] if args.quick else [0.1, 0.3, 0.5, 0.7, 0.9]
    floors.append(floor(f"rayleigh-taylor {'x'.join(map(str, rt_shape))}", rt, isos, 1.0))

    # 2. time per (window, node)
    windows = []
    mid = [_largest(rt, iso, 1.0) for iso in (0.6, 0.65, 0.7, 0.75, 0.8)]
    windows.append(window_timing(f"RT {'x'.join(map(str, rt_shape))} [0.6, 0.8]", mid, 1.0, repeats))
    if not args.quick:
        big = [_largest(rt, iso, 1.0) for iso in (0.93, 0.95, 0.97)]
        windows.append(window_timing("RT 128x128x256 [0.93, 0.97]", big, 1.0, repeats))
        windows.append(window_timing("RT 128x128x256 copy of 0.97", [big[2]] * 3, 1.0, repeats, copy=True))
    else:
        windows.append(window_timing("RT 64x64x128 copy of 0.7", [mid[2]] * 3, 1.0, repeats, copy=True))

    lines = ["## Floor: a component against a re-sampled copy of itself (cells, max over t)", "",
             "| data | h (cells) | components | surface median | surface max | samples median | samples max |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for fl in floors:
        lines.append(f"| {fl['data']} | {fl['h_cells']:.2f} | {len(fl['components'])} | "
                     f"{fl['surface_median']:.3f} | {fl['surface_max']:.3f} | "
                     f"{fl['samples_median']:.3f} | {fl['samples_max']:.3f} |")
    lines += ["", "## Time per (window, node); node scenes built once (column 'scene')", "",
              "| window | vertices | node | samples (cells) | surface (cells) | samples ms | surface ms | "
              "surface, bound 1 cell, ms | surface / samples | bound / samples |",
              "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for w in windows:
        for nd in w["nodes"]:
            lines.append(f"| {w['window']} | {'/'.join(map(str, w['vertices']))} | {nd['node']} | "
                         f"{nd['samples_cells']:.3f} | {nd['surface_cells']:.3f} | {nd['samples_s'] * 1e3:.1f} | "
                         f"{nd['surface_s'] * 1e3:.1f} | {nd['surface_bound_s'] * 1e3:.1f} "
                         f"({'pass' if nd['bound_exact'] else 'reject'}) | {nd['ratio_surface_vs_samples']:.0f}x | "
                         f"{nd['ratio_bound_vs_samples']:.1f}x |")
    lines += ["", "| window | plan s | motion s | scene s per node (once) | load (1/5/15 min) |",
              "| --- | --- | --- | --- | --- |"]
    for w in windows:
        lines.append(f"| {w['window']} | {w['plan_s']:.2f} | {w['motion_s']:.2f} | {w['scene_s_per_node']:.2f} | "
                     f"{w['load']} |")
    write_results("deviation", {"quick": args.quick, "repeats": repeats, "dense_points": DENSE,
                                "load_before": load_before, "load_after": _load(),
                                "floors": floors, "windows": windows}, "\n".join(lines))


if __name__ == "__main__":
    main()
