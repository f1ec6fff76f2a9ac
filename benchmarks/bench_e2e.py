"""End to end: ``pcsel.select`` wall time per stage and peak memory, and how they grow.

Runs, each in a fresh process (so peak memory is the run's own):

- the paper's size: 128x128x256, 32 levels, 4096 dense points (the cost to
  beat: a straightforward pipeline took 412 s here, 92 % in dense exact OT),
  on the synthetic smooth field and on the built-in Rayleigh-Taylor-like
  data set (the paper's Fig. 4c volume, at its size);
- 256^3 and 512^3 at 32 levels;
- growth: volume size (64^3 .. 256^3), level count (8 .. 32), dense point
  count (1024 .. 8192), each fitted as ``time ~ x^k``.

``--quick`` runs small sizes only. No cache is used (cold runs). epsilon is
2 cells: above the ~1.4-cell resolution of 4096 dense points (below it every
deviation is sampling noise and nothing can be dropped), so the refinement
grows real windows.
"""

from __future__ import annotations

import argparse

from _common import fit_exponent, run_isolated, write_results

#: Hausdorff tolerance of every run (cells).
EPSILON = 2.0

CHILD = r"""
import inspect, json, sys, time
sys.path.insert(0, {bench!r})
from _common import StageClock, TreeMemory, smooth_field
import pcsel, pcsel.datasets
EPSILON = {epsilon!r}
shape, levels, dense, data = {shape!r}, {levels!r}, {dense!r}, {data!r}
if data == "smooth":
    vol = smooth_field(tuple(shape))
else:
    vol = pcsel.datasets.load(data)
    shape = list(vol.data.shape)
clock = StageClock()
kw = dict(epsilon=EPSILON, levels=levels, dense_points=dense, progress=clock)
if "cache" in inspect.signature(pcsel.select).parameters:
    kw["cache"] = None
t = time.perf_counter()
with TreeMemory() as mem:  # from here on: the run's own memory, workers included
    sel = pcsel.select(vol, **kw)
wall = time.perf_counter() - t
spans = clock.spans(wall, start=t - clock.t0)
print(json.dumps(dict(data=data, shape=list(shape), levels=levels, dense_points=dense, wall_s=round(wall, 2),
                      stages=spans,
                      components=len(sel.components), paths=len(sel.paths),
                      representatives=len(sel.representatives),
                      tree_peak_mib=round(mem.peak / 2**20, 1))))
"""


#: Address-space cap of each run (GiB): the issue's budget is 8 GB peak at 512^3 /
#: 32 levels; the cap sits above it (virtual > resident) and protects the shared
#: machine. A run over it is recorded as failed, with its error.
GUARD_GIB = 12


def run(shape, levels=32, dense=4096, data="smooth") -> dict:
    import os
    bench = os.path.dirname(os.path.abspath(__file__))
    try:
        r = run_isolated(CHILD.format(bench=bench, shape=list(shape), levels=levels, dense=dense,
                                      data=data, epsilon=EPSILON), guard_gib=GUARD_GIB)
    except RuntimeError as exc:
        r = dict(data=data, shape=list(shape), levels=levels, dense_points=dense, wall_s=float("nan"), stages={},
                 components=0, paths=0, representatives=0, peak_rss_mib=float("nan"),
                 tree_peak_mib=float("nan"), error=str(exc)[:300])
    print(r, flush=True)
    return r


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--main-only", action="store_true", help="only the three main sizes, no growth fits")
    args = ap.parse_args()
    if args.quick:
        sizes = [(32, 32, 32), (48, 48, 48), (64, 64, 64)]
        level_counts, dense_counts, main_shapes = [4, 8, 16], [256, 512, 1024], [(64, 64, 64)]
        base = (32, 32, 32)
    else:
        sizes = [(64, 64, 64), (128, 128, 128), (256, 256, 256)]
        level_counts, dense_counts = [8, 16, 32], [1024, 2048, 4096, 8192]
        main_shapes = [(256, 128, 128), (256, 256, 256), (512, 512, 512)]
        base = (128, 128, 128)
    main_rows = [run(s) for s in main_shapes]
    if not args.quick:  # the paper's Rayleigh-Taylor volume at its size
        main_rows.insert(1, run((128, 128, 256), data="rayleigh-taylor"))
    if args.main_only:
        sizes, level_counts, dense_counts = [], [], []
    size_rows = [run(s, levels=16) for s in sizes]
    level_rows = [run(base, levels=n) for n in level_counts]
    dense_rows = [run(base, levels=16, dense=d) for d in dense_counts]

    def fit(xs, ys):
        ok = [(x, y) for x, y in zip(xs, ys) if y == y]  # drop failed (NaN) runs
        return fit_exponent(*zip(*ok)) if len(ok) >= 2 else float("nan")

    def voxels(rows):
        return [r["shape"][0] * r["shape"][1] * r["shape"][2] for r in rows]

    growth = {}
    for name, xs, rows in (("voxels", voxels(size_rows), size_rows), ("levels", level_counts, level_rows),
                           ("dense_points", dense_counts, dense_rows)):
        growth[f"time_vs_{name}"] = fit(xs, [r["wall_s"] for r in rows])
        growth[f"memory_vs_{name}"] = fit(xs, [r.get("tree_peak_mib", float("nan")) for r in rows])
        for stage in ("surfaces", "sampling", "matching", "refinement"):
            growth[f"{stage}_time_vs_{name}"] = fit(xs, [r["stages"].get(stage, float("nan")) or float("nan")
                                                         for r in rows])
    lines = [f"epsilon {EPSILON} cells, cold, no cache, default jobs. Peak MiB: the largest single "
             "process over the whole child (building the input included) / the summed RSS of the process "
             "tree (workers included) while `select` runs.", "",
             "| data | volume | levels | dense pts | wall s | stages s | peak MiB (process / tree) | comps | reps |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in main_rows + size_rows + level_rows + dense_rows:
        st = ", ".join(f"{k} {v}" for k, v in r["stages"].items()) or f"FAILED: {r.get('error', '')}"
        lines.append(f"| {r.get('data', 'smooth')} | {'x'.join(map(str, r['shape']))} | {r['levels']} | {r['dense_points']} | {r['wall_s']} | "
                     f"{st} | {r['peak_rss_mib']} / {r.get('tree_peak_mib', float('nan'))} | {r['components']} | {r['representatives']} |")
    if not args.main_only:  # (--main-only fits nothing: no table of NaNs)
        lines.append("")
        lines.append("Growth exponents (y ~ x^k, least squares in log-log):")
        lines.append("")
        lines.append("| quantity | vs voxels | vs levels | vs dense points |")
        lines.append("| --- | --- | --- | --- |")
        for q in ["time", "memory", "surfaces_time", "sampling_time", "matching_time", "refinement_time"]:
            lines.append(f"| {q.replace('_', ' ')} | " + " | ".join(
                f"{growth[f'{q}_vs_{x}']:.2f}" for x in ("voxels", "levels", "dense_points")) + " |")
    write_results("e2e", {"main": main_rows, "sizes": size_rows, "levels": level_rows,
                          "dense": dense_rows, "growth": growth}, "\n".join(lines))


if __name__ == "__main__":
    main()
