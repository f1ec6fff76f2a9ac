"""``refinement="optimal"``, drawn: the windows of one path, the greedy's choice and the optimum.

``optimal`` keeps the fewest representatives such that every dropped node
is within epsilon of the interpolation between the kept nodes around it: a
shortest path over the *feasible* windows ``[f, l]`` (every node inside
within epsilon). The script runs the greedy, ``optimal`` (its default bound) and the exact
optimum (no bound) on every path of a data set (default: the Gauss blob,
32 levels, epsilon 0.5 cells) and draws the path where the optimum saves the
most:

- left: every window ``[f, l]`` (row f, column l) the exact search tested --
  feasible ones shaded by their largest deviation, infeasible ones red,
  windows it never had to test blank -- with the segments the greedy
  (crosses) and the optimum (circles) chose: a path through the matrix from
  the top-left to the last column, one row per segment;
- right: each node's deviation from the interpolation of its segment, for
  both, epsilon drawn, the kept nodes at 0.

The deviations are pcsel's surface measure (``pcsel.deviation``, as
``refine`` computes them: the window's transport plan and motion, the node's
exact distances, stopping at a window's first node above epsilon). It
prints how many windows each scheme tested and what it kept, and writes
``optimal-refinement.png`` under ``--out`` (default ``docs/``; the README
shows that file). ``--quick`` runs a smaller volume (what CI runs).
"""

# %% options
import argparse
import os
from pathlib import Path

import numpy as np

import pcsel
from pcsel import datasets
from pcsel.deviation import Surfaces, surface_deviation, window_motion
from pcsel.pipeline import deviation_radius
from pcsel.refinement import OPTIMAL_MAX_FAILURES, refine_path, window_radius
from pcsel.transport import transport_plan

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--quick", action="store_true", help="smaller volume and clouds (what CI runs)")
parser.add_argument("--out", type=Path, default=Path("docs"))
parser.add_argument("--data", default="gauss-blob", help="a built-in data set (default gauss-blob) or skull")
parser.add_argument("--epsilon", type=float, default=0.5, help="in cells (default 0.5)")
args = parser.parse_args()
quick = args.quick or os.environ.get("PCSEL_QUICK") == "1"

# %% the input and one run of pcsel for its paths
if args.data == "skull":
    source, name = datasets.skull(), "CT skull 64^3"
else:
    source, name = (datasets.load(args.data, n=32) if quick else args.data), args.data
levels, points = (12, 768) if quick else (32, 4096)
sel = pcsel.select(source, epsilon=args.epsilon, levels=levels, jobs=1, dense_points=points,
                   coarse_points=96 if quick else 256)
area = {c.node: c.area for c in sel.components}
radius = deviation_radius(sel.parameters["resolution"])
unit = sel.parameters["epsilon_unit"]
eps = args.epsilon * unit


def schemes(path):
    """greedy, optimal (bounded) and exact on one path, through one window_deviation: their segments,
    the windows each tested, and every deviation seen."""
    clouds = [sel.dense[v] for v in path]
    areas = [area[v] for v in path]
    surfaces = Surfaces([sel.surfaces[v] for v in path])
    motions, seen, tested = {}, {}, set()

    # the surface deviation of node o from window [f, l] at t, each window's motion computed once
    def window_deviation(f, l, o, t, bound):
        if (f, l) not in motions:
            plan = transport_plan(clouds[f], clouds[l])
            motions[(f, l)] = window_motion(surfaces[f], surfaces[l], clouds[f], clouds[l], plan,
                                            radius=window_radius(radius, clouds[f], clouds[l]))
        d = surface_deviation(surfaces, o, f, l, motions[(f, l)], t, bound=bound).value
        tested.add((f, l))
        seen[(f, l, o)] = d  # a lower bound above epsilon where the window stopped early
        return d

    runs = {}
    for scheme, method, bounds in (("greedy", "greedy", {}), ("optimal", "optimal", {}),
                                   ("exact", "optimal", dict(max_failures=None))):
        tested.clear()
        segs = refine_path(clouds, areas, eps, method=method, window_deviation=window_deviation, **bounds)
        runs[scheme] = (segs, set(tested))
    return runs, seen


# every path with two nodes or more; the figure shows the one where the optimum saves the most
results = {k: schemes(p) for k, p in enumerate(sel.paths) if len(p) > 2}
for scheme in ("greedy", "optimal", "exact"):
    kept = sum(len(r[scheme][0]) + 1 for r, _ in results.values())
    tested = sum(len(r[scheme][1]) for r, _ in results.values())
    print(f"{scheme:8s}: {kept} kept on the {len(results)} paths of 3 nodes or more, {tested} windows tested")
best = max(results, key=lambda k: (len(results[k][0]["greedy"][0]) - len(results[k][0]["exact"][0]),
                                   len(sel.paths[k])))
runs, seen = results[best]
path = sel.paths[best]
n = len(path)
values = [sel.levels[lv]["value"] for lv, _ in path]
for scheme in ("greedy", "optimal", "exact"):
    segs, tested = runs[scheme]
    kept = [segs[0].start] + [s.end for s in segs]
    print(f"path {best} {scheme:8s}: {len(kept)} kept of {n} ({', '.join(f'{values[k]:.4g}' for k in kept)}), "
          f"largest deviation {max(s.max_deviation for s in segs) / unit:.3f} cells, {len(tested)} windows tested")
print(f"(optimal: at most {OPTIMAL_MAX_FAILURES} consecutive infeasible windows per start; exact: no bound; "
      f"{n * (n - 1) // 2 - (n - 1)} windows with an interior in all on that path)")

# %% the figure
import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.colors import ListedColormap  # noqa: E402

grid = np.full((n, n), np.nan)
bad = np.zeros((n, n), bool)
for f, l in runs["exact"][1]:
    ds = [seen[(f, l, o)] for o in range(f + 1, l) if (f, l, o) in seen]
    if len(ds) == l - f - 1 and max(ds) <= eps:
        grid[f, l] = max(ds) / unit
    else:
        bad[f, l] = True
for f in range(n - 1):
    grid[f, f + 1] = 0.0  # no interior: always feasible
fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 5.2), dpi=110 if quick else 150,
                             gridspec_kw=dict(width_ratios=[1, 1.25]))
im = a1.imshow(grid, cmap="viridis", vmin=0, vmax=args.epsilon, origin="upper")
a1.imshow(np.where(bad, 1.0, np.nan), cmap=ListedColormap(["#f4a3a3"]), origin="upper")
for scheme, marker, colour in (("greedy", "x", "k"), ("optimal", "o", "tab:red")):
    segs = runs[scheme][0]
    a1.plot([s.end for s in segs], [s.start for s in segs], marker, mfc="none", mec=colour, color=colour,
            ms=9 if marker == "o" else 7, mew=1.8, ls="none", label=f"{scheme}: {len(segs) + 1} kept")
a1.set_xlabel("window end l (node along the path)")
a1.set_ylabel("window start f")
a1.set_title(f"exact search: {len(runs['exact'][1])} of {n * (n - 1) // 2 - (n - 1)} windows tested\n"
             f"(shaded: feasible, red: infeasible, blank: never tested)", fontsize=9)
fig.colorbar(im, ax=a1, fraction=0.046, pad=0.04, label="largest deviation inside (cells)")
a1.legend(fontsize=8, loc="lower left", frameon=True)

for scheme, colour, dy in (("greedy", "k", 0.0), ("optimal", "tab:red", 0.0)):
    segs = runs[scheme][0]
    xs, ys = [], []
    for s in segs:
        for j, d in enumerate(s.deviations):
            xs.append(values[s.start + 1 + j])
            ys.append(d / unit)
    kept = [segs[0].start] + [s.end for s in segs]
    a2.plot(xs, ys, "o" if scheme == "optimal" else "x", color=colour, ms=5, ls="none",
            label=f"{scheme}: deviation of a dropped node")
    a2.plot([values[k] for k in kept], [0.0] * len(kept), "s" if scheme == "optimal" else "D", mfc="none",
            mec=colour, ms=11 if scheme == "optimal" else 7, mew=1.6, ls="none", label=f"{scheme}: kept")
a2.axhline(args.epsilon, color="tab:red", ls="--", lw=1, label=f"epsilon = {args.epsilon:g} cells")
a2.set_xlabel("level value")
a2.set_ylabel("deviation (cells)")
a2.set_ylim(-0.15 * args.epsilon, 1.15 * args.epsilon)
a2.set_title(f"{name}, path {best} ({n} nodes), epsilon {args.epsilon:g} cells", fontsize=10)
a2.legend(fontsize=7, loc="upper right", frameon=False, ncol=2)
args.out.mkdir(parents=True, exist_ok=True)
out = args.out / "optimal-refinement.png"
fig.tight_layout()
fig.savefig(out)
print(f"written to {out}")
