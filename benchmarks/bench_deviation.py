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
3. **Kept** -- representatives kept / components with either measure on
   ``distorted-sphere``, ``gauss-blob``, ``bucky-ball`` (built-in defaults: 32
   levels, the bucky ball over its default range) and the skull (skipped when
   absent), at epsilon 0.5, 1 and 2 cells: one
   ``pcsel.sweep.sweep(name, "0.5,1,2", deviation=d, jobs=1)`` per data set
   and measure, in its own process. Refinement time at 0.5 is the select's
   ``refinement`` stage (cold); at 1 and 2 the sweep's re-refinements (one
   memo per sweep: epsilon 2 reuses the plans, motions and exact deviations of
   epsilon 1). Then one ``pcsel.select(name, epsilon=2, deviation=d,
   jobs=1)`` in another process: its wall time and refinement stage (cold).
   "Path ends" (2 per path, 1 per single-node path) is the least any epsilon
   can keep.
4. **End to end** -- ``pcsel.select(rayleigh_taylor(), epsilon=2, levels=32,
   deviation=d)`` with the default jobs, 128x128x256 (``--quick``:
   64x64x128), samples and surface interleaved, 2 repetitions each (``--quick``:
   1), one process per run: wall time, stage times (from the progress
   callback, as ``bench_e2e.py``), representatives, peak memory (the child's
   ``ru_maxrss``, the larger of itself and its largest waited-for worker, and the
   process tree's summed RSS sampled every 0.1 s), and the ratio of the median
   wall times surface / samples.

Usage::

    python benchmarks/bench_deviation.py           # full sizes (about 15 minutes)
    python benchmarks/bench_deviation.py --quick   # small sizes (a few minutes)
    python benchmarks/bench_deviation.py --parts kept e2e   # only some parts (deviation-e2e-kept.*)

Writes ``benchmarks/results/deviation.json`` and ``deviation.md`` (with ``--parts``: ``deviation-<parts>.*``). The
machine may be shared: compare the ratios within one run, not seconds across
runs (the load average is recorded).
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import time
from pathlib import Path

import numpy as np

from pcsel import datasets
from pcsel import deviation as dv
from pcsel.components import split_components
from pcsel.hausdorff import CloudTrees, hausdorff
from pcsel.interpolation import interpolate, interpolation_parameter
from pcsel.isosurface import isosurface_mesh
from pcsel.sampling import points_for_area, sample_component
from pcsel.transport import transport_plan

from _common import median_time, run_isolated, write_results

DENSE = 4096
TS = (0.25, 0.5, 0.75)


def _load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def _largest(volume, iso: float, cell: float):
    v, t = isosurface_mesh(volume, iso)
    comps, _ = split_components(v, t, 4.0 * cell * cell)
    return comps[0] if comps else None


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
    t_plan, plan = median_time(lambda: transport_plan(clouds[f], clouds[l]), 1)
    t_motion, motion = median_time(lambda: dv.window_motion(surfaces[f], surfaces[l], clouds[f], clouds[l], plan,
                                                       radius=dv.default_radius(h)), 1)
    trees = CloudTrees(clouds)
    nodes = []
    for o in range(1, l):
        t = interpolation_parameter(comps[f].area, comps[o].area, comps[l].area, o / l)
        trees[o].tree  # refinement keeps the node's tree across windows
        t_cloud, hd = median_time(lambda: trees.hausdorff(o, interpolate(clouds[f], clouds[l], plan, t)), repeats)
        t_full, full = median_time(lambda: dv.surface_deviation(surfaces, o, f, l, motion, t), repeats)
        t_bound, early = median_time(lambda: dv.surface_deviation(surfaces, o, f, l, motion, t, bound=cell), repeats)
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


# ----------------------------------------------------------------------------- 3. kept

HERE = Path(__file__).resolve().parent
MEASURES = ("samples", "surface")
KEPT_DATA = ("distorted-sphere", "gauss-blob", "bucky-ball", "skull")
KEPT_EPS = (0.5, 1.0, 2.0)

#: One process per (data set, measure, mode): ``sweep`` over KEPT_EPS or one ``select`` at epsilon 2.
KEPT_CHILD = r"""
import json, time
import pcsel, pcsel.datasets, pcsel.sweep
name, dev, mode, eps = {name!r}, {dev!r}, {mode!r}, {eps!r}
source = pcsel.datasets.skull() if name == "skull" else name  # a name: the data set's own defaults
spans, marks = {{}}, []
t0 = time.perf_counter()
def progress(stage, done, total):
    now = time.perf_counter() - t0
    s = spans.setdefault(stage, [now, now])
    s[1] = now
    if stage == "sweep":
        marks.append(now)
if mode == "sweep":
    sw = pcsel.sweep.sweep(source, ",".join(map(str, eps)), deviation=dev, jobs=1, progress=progress)
    sel = sw.selection
    points = [dict(epsilon=p.epsilon, kept=p.count, greedy=p.greedy_count, carried_from=p.carried_from)
              for p in sw.points]
    steps = [b - a for a, b in zip(marks, marks[1:])]  # steps[j]: re-refinement at eps[j] (0: the select's own)
else:
    sel = pcsel.select(source, epsilon=eps[-1], deviation=dev, jobs=1, progress=progress)
    points, steps = [dict(epsilon=eps[-1], kept=len(sel.representatives))], []
wall = time.perf_counter() - t0
print(json.dumps(dict(data=name, deviation=dev, mode=mode, wall_s=wall,
                      stages={{k: v[1] - v[0] for k, v in spans.items()}}, steps=steps, points=points,
                      levels=len(sel.levels), components=len(sel.components), paths=len(sel.paths),
                      single_paths=sum(len(p) == 1 for p in sel.paths),
                      path_ends=sum(min(2, len(p)) for p in sel.paths))))
"""


def kept(name: str) -> list[dict]:
    """Both measures on one data set: a sweep and a select at epsilon 2 each, one process per run."""
    rows = []
    for dev in MEASURES:
        sw = run_isolated(KEPT_CHILD.format(name=name, dev=dev, mode="sweep", eps=list(KEPT_EPS)))
        one = run_isolated(KEPT_CHILD.format(name=name, dev=dev, mode="select", eps=list(KEPT_EPS)))
        refine_s = [sw["stages"].get("refinement", float("nan"))] + sw["steps"][1:len(KEPT_EPS)]
        row = {"data": name, "deviation": dev, "levels": sw["levels"], "components": sw["components"],
               "paths": sw["paths"], "single_paths": sw["single_paths"], "path_ends": sw["path_ends"],
               "points": sw["points"], "refinement_s": refine_s, "sweep_wall_s": sw["wall_s"],
               "sweep_stages_s": sw["stages"], "sweep_peak_rss_mib": sw["peak_rss_mib"],
               "select_eps2_wall_s": one["wall_s"], "select_eps2_stages_s": one["stages"],
               "select_eps2_refinement_s": one["stages"].get("refinement", float("nan")),
               "select_eps2_kept": one["points"][0]["kept"], "select_eps2_peak_rss_mib": one["peak_rss_mib"],
               "load": _load()}
        rows.append(row)
        print(f"kept  {name:17s} {dev:8s} comps {row['components']:4d} paths {row['paths']:3d} "
              f"ends {row['path_ends']:3d} | kept " + " ".join(f"{p['kept']}" for p in row["points"])
              + " | refine s " + " ".join(f"{x:.2f}" for x in refine_s)
              + f" | select eps 2 {one['wall_s']:.1f} s (refinement {row['select_eps2_refinement_s']:.2f} s, "
              f"kept {row['select_eps2_kept']})", flush=True)
    return rows


# ----------------------------------------------------------------------------- 4. end to end

E2E_CHILD = r"""
import json, sys, time
sys.path.insert(0, {bench!r})
from _common import StageClock, TreeMemory
import pcsel, pcsel.datasets
dev, shape = {dev!r}, tuple({shape!r})
vol = pcsel.datasets.rayleigh_taylor(shape)
clock = StageClock()
with TreeMemory() as mem:
    sel = pcsel.select(vol, epsilon=2, levels=32, deviation=dev, progress=clock)
wall = time.perf_counter() - clock.t0
spans = clock.spans(wall)
print(json.dumps(dict(deviation=dev, shape=list(shape), wall_s=round(wall, 2), stages=spans,
                      components=len(sel.components), paths=len(sel.paths),
                      representatives=len(sel.representatives), tree_peak_mib=round(mem.peak / 2**20, 1))))
"""


def end_to_end(shape, repeats: int) -> dict:
    runs = []
    for rep in range(repeats):
        for dev in MEASURES:  # interleaved: a load change hits both measures alike
            load = _load()
            r = run_isolated(E2E_CHILD.format(bench=str(HERE), dev=dev, shape=list(shape)), guard_gib=12)
            r.update(repetition=rep, load=load)
            runs.append(r)
            print(f"e2e   RT {'x'.join(map(str, shape))} {dev:8s} rep {rep}: {r['wall_s']:.1f} s, "
                  f"reps {r['representatives']}/{r['components']}, stages {r['stages']}, "
                  f"peak {r['peak_rss_mib']:.0f} / {r['tree_peak_mib']:.0f} MiB", flush=True)
    med = {d: statistics.median(r["wall_s"] for r in runs if r["deviation"] == d) for d in MEASURES}
    return {"shape": list(shape), "levels": 32, "epsilon": 2.0, "repetitions": repeats, "runs": runs,
            "median_wall_s": med, "ratio_surface_vs_samples": med["surface"] / med["samples"]}


def _kept_lines(rows) -> list[str]:
    eps = " | ".join(f"kept eps {e:g}" for e in KEPT_EPS)
    ref = " / ".join(f"{e:g}" for e in KEPT_EPS)
    lines = ["## Representatives kept / components, and refinement time (jobs=1)", "",
             "Refinement s: epsilon 0.5 is the sweep's select (cold); 1 and 2 the sweep's re-refinements "
             "(epsilon 2 reuses epsilon 1's plans, motions and deviations). 'select eps 2': a separate cold "
             "`pcsel.select(epsilon=2, jobs=1)` process. '(greedy n)': the refinement chose n, the sweep "
             "reports a smaller epsilon's selection.", "",
             f"| data | levels | components | paths (single-node) | path ends | measure | {eps} | "
             f"refinement s, eps {ref} | select eps 2: wall s | its refinement s | its kept |",
             "| --- | --- | --- | --- | --- | --- | " + "--- | " * len(KEPT_EPS) + "--- | --- | --- | --- |"]
    for r in rows:
        kept_cells = " | ".join(f"{p['kept']} / {r['components']}"
                                + (f" (greedy {p['greedy']})" if p.get("carried_from") is not None else "")
                                for p in r["points"])
        lines.append(f"| {r['data']} | {r['levels']} | {r['components']} | {r['paths']} ({r['single_paths']}) | "
                     f"{r['path_ends']} | {r['deviation']} | {kept_cells} | "
                     f"{' / '.join(f'{x:.2f}' for x in r['refinement_s'])} | {r['select_eps2_wall_s']:.1f} | "
                     f"{r['select_eps2_refinement_s']:.2f} | {r['select_eps2_kept']} |")
    by = {}
    for r in rows:
        by.setdefault(r["data"], {})[r["deviation"]] = r
    lines += ["", "| data | refinement surface / samples, eps " + ref + " | select eps 2 wall surface / samples |",
              "| --- | --- | --- |"]
    for name, d in by.items():
        if set(d) != set(MEASURES):
            continue
        ratios = " / ".join(f"{a / b:.1f}x" if b > 0 else "-" for a, b in
                            zip(d["surface"]["refinement_s"], d["samples"]["refinement_s"]))
        lines.append(f"| {name} | {ratios} | "
                     f"{d['surface']['select_eps2_wall_s'] / d['samples']['select_eps2_wall_s']:.2f}x |")
    return lines


def _e2e_lines(e2e: dict) -> list[str]:
    shape = "x".join(map(str, e2e["shape"]))
    lines = [f"## End to end: Rayleigh-Taylor {shape}, 32 levels, epsilon 2, default jobs "
             "(one process per run, interleaved)", "",
             "| measure | rep | wall s | stages s | kept / components | peak MiB (process / tree) | load |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for r in e2e["runs"]:
        st = ", ".join(f"{k} {v}" for k, v in r["stages"].items())
        lines.append(f"| {r['deviation']} | {r['repetition']} | {r['wall_s']:.1f} | {st} | "
                     f"{r['representatives']} / {r['components']} | {r['peak_rss_mib']:.0f} / "
                     f"{r['tree_peak_mib']:.0f} | {r['load'][0]} |")
    med = e2e["median_wall_s"]
    lines += ["", f"Median wall: samples {med['samples']:.1f} s, surface {med['surface']:.1f} s; "
                  f"surface / samples **{e2e['ratio_surface_vs_samples']:.2f}x**."]
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes (a few minutes)")
    ap.add_argument("--repeats", type=int, default=3, help="repetitions of each per-node timing")
    ap.add_argument("--e2e-repeats", type=int, default=2, help="end-to-end runs per measure (--quick: 1)")
    ap.add_argument("--parts", nargs="*", choices=PARTS, default=list(PARTS), help="which parts to run")
    args = ap.parse_args()
    repeats = 1 if args.quick else args.repeats
    load_before = _load()
    rt_shape = (64, 64, 128) if args.quick else (128, 128, 256)
    lines: list[str] = []
    floors, windows, kept_rows, e2e = [], [], [], None

    if "floor" in args.parts or "time" in args.parts:
        rt = datasets.rayleigh_taylor(rt_shape)
    if "floor" in args.parts:
        floors = run_floors(args.quick, rt, rt_shape)
    if "time" in args.parts:
        windows = run_windows(args.quick, rt, rt_shape, repeats)
    if floors:
        lines += ["## Floor: a component against a re-sampled copy of itself (cells, max over t)", "",
                  "| data | h (cells) | components | surface median | surface max | samples median | samples max |",
                  "| --- | --- | --- | --- | --- | --- | --- |"]
        for fl in floors:
            lines.append(f"| {fl['data']} | {fl['h_cells']:.2f} | {len(fl['components'])} | "
                         f"{fl['surface_median']:.3f} | {fl['surface_max']:.3f} | "
                         f"{fl['samples_median']:.3f} | {fl['samples_max']:.3f} |")
        lines.append("")
    if windows:
        lines += ["## Time per (window, node); node scenes built once (column 'scene')", "",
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
            lines.append(f"| {w['window']} | {w['plan_s']:.2f} | {w['motion_s']:.2f} | "
                         f"{w['scene_s_per_node']:.2f} | {w['load']} |")
        lines.append("")

    if "kept" in args.parts:
        for name in KEPT_DATA:
            if name == "skull" and not datasets.SKULL_PATH.is_file():
                print(f"note: skull skipped ({datasets.SKULL_PATH} absent)")
                continue
            kept_rows += kept(name)
        lines += _kept_lines(kept_rows) + [""]
    if "e2e" in args.parts:
        e2e = end_to_end(rt_shape, 1 if args.quick else args.e2e_repeats)
        lines += _e2e_lines(e2e) + [""]

    # some parts only: their own file, so a partial run never replaces the full tables
    name = "deviation" if set(args.parts) == set(PARTS) else "-".join(["deviation", *sorted(set(args.parts))])
    write_results(name, {"quick": args.quick, "repeats": repeats, "dense_points": DENSE,
                                "parts": args.parts, "load_before": load_before, "load_after": _load(),
                                "floors": floors, "windows": windows, "kept": kept_rows, "end_to_end": e2e},
                  "\n".join(lines).rstrip())


PARTS = ("floor", "time", "kept", "e2e")


def run_floors(quick: bool, rt, rt_shape) -> list[dict]:
    floors = []
    n_sphere = 64
    ds = datasets.distorted_sphere(n_sphere)
    top = datasets.SPHERE_TOP * n_sphere / 2
    isos = [4.0, 8.0, 11.0, 14.0, 17.0] if quick else list(np.round(np.linspace(4.0, top - 1.0, 8), 3))
    floors.append(floor("distorted-sphere", ds, isos, 1.0))
    try:
        sk = datasets.skull()
    except Exception as exc:  # the CT skull is optional
        print(f"note: skull skipped ({exc})")
    else:
        cell = min(datasets.SKULL_SPACING)
        floors.append(floor("skull", sk, [2.9], cell))
    isos = [0.3, 0.5, 0.7] if quick else [0.1, 0.3, 0.5, 0.7, 0.9]
    floors.append(floor(f"rayleigh-taylor {'x'.join(map(str, rt_shape))}", rt, isos, 1.0))
    return floors


def run_windows(quick: bool, rt, rt_shape, repeats: int) -> list[dict]:
    windows = []
    mid = [_largest(rt, iso, 1.0) for iso in (0.6, 0.65, 0.7, 0.75, 0.8)]
    windows.append(window_timing(f"RT {'x'.join(map(str, rt_shape))} [0.6, 0.8]", mid, 1.0, repeats))
    if not quick:
        big = [_largest(rt, iso, 1.0) for iso in (0.93, 0.95, 0.97)]
        windows.append(window_timing("RT 128x128x256 [0.93, 0.97]", big, 1.0, repeats))
        windows.append(window_timing("RT 128x128x256 copy of 0.97", [big[2]] * 3, 1.0, repeats, copy=True))
    else:
        windows.append(window_timing("RT 64x64x128 copy of 0.7", [mid[2]] * 3, 1.0, repeats, copy=True))
    return windows

if __name__ == "__main__":
    main()
