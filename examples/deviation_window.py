"""The surface deviation of one window, drawn: the two ends, the advected meshes, the node.

A window of a path runs from a sphere (``c_f``, r = 12) to an ellipsoid
(``c_l``, semi-axes 20, 12, 12). The node ``o`` in between is an ellipsoid
(16, 13, 12): the interpolation misses its bulge in y by about 1 cell. The
figure cuts everything with the plane z = 0 and shows

- the two ends (grey), the node ``o`` (red);
- both end meshes advected to the node's ``t`` along the smoothed transport
  plan (blue: ``c_f`` moved forward, orange: ``c_l`` moved back) -- what
  ``deviation="surface"`` compares ``o`` with;
- the interpolated cloud of ``deviation="samples"`` near the plane (dots):
  the noise of two samplings, which that measure reads as deviation.

It writes ``deviation-window.png`` under ``--out`` (default ``docs/``; the
README shows that file) and prints both deviations. ``--quick`` renders a
smaller, faster version (what CI runs).
"""

# %% options
import argparse
import os
from pathlib import Path

import numpy as np

from pcsel.components import Component
from pcsel.deviation import Surfaces, default_radius, surface_deviation, window_motion
from pcsel.hausdorff import hausdorff
from pcsel.interpolation import interpolate, interpolation_parameter
from pcsel.isosurface import Volume, isosurface_mesh
from pcsel.sampling import sample_component
from pcsel.transport import transport_plan

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--quick", action="store_true", help="smaller grid and clouds (what CI runs)")
parser.add_argument("--out", type=Path, default=Path("docs"))
args = parser.parse_args()
quick = args.quick or os.environ.get("PCSEL_QUICK") == "1"
n, points = (40, 1024) if quick else (56, 4096)

# %% the window: three analytic surfaces, marching cubes of ellipsoid fields
ax = np.arange(n, dtype=np.float64) - (n - 1) / 2.0
x, y, z = np.meshgrid(ax, ax, ax, indexing="ij")


def ellipsoid(a: float, b: float, c: float) -> Component:
    field = np.sqrt((x / a) ** 2 + (y / b) ** 2 + (z / c) ** 2)
    v, t = isosurface_mesh(Volume(field, origin=(-(n - 1) / 2.0,) * 3), 1.0)
    v = np.asarray(v, dtype=np.float64)
    d = v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]]
    return Component(v, t.astype(np.int32), float(0.5 * np.linalg.norm(np.cross(*d), axis=1).sum()))


scale = (n - 8) / 2.0 / 20.0
first, node, last = ellipsoid(12 * scale, 12 * scale, 12 * scale), ellipsoid(16 * scale, 13 * scale, 12 * scale), \
    ellipsoid(20 * scale, 12 * scale, 12 * scale)
h = np.sqrt(last.area / points)
A, O, B = (sample_component(c, int(points * c.area / last.area), seed=k) for k, c in enumerate((first, node, last)))

# %% both measures
plan = transport_plan(A, B)
t = interpolation_parameter(first.area, node.area, last.area, 0.5)
surfaces = Surfaces([first, node, last])
motion = window_motion(surfaces[0], surfaces[2], A, B, plan, radius=default_radius(h))
surface = surface_deviation(surfaces, 1, 0, 2, motion, t).value
cloud = interpolate(A, B, plan, t)
samples = hausdorff(O, cloud)
print(f"t = {t:.3f}; surface deviation {surface:.2f} cells, samples deviation {samples:.2f} cells "
      f"(sample spacing {h:.2f})")

# %% the cut z = 0 of every mesh


def cut(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(S, 2, 2): the segments where the triangles cross z = 0, in (x, y)."""
    p = vertices[triangles]                      # (T, 3, 3)
    zs = p[:, :, 2]
    cross = (zs.min(axis=1) < 0) & (zs.max(axis=1) >= 0)
    p, zs = p[cross], zs[cross]
    segs = []
    for i, j in ((0, 1), (1, 2), (2, 0)):
        a, b = p[:, i], p[:, j]
        za, zb = zs[:, i], zs[:, j]
        hit = (za < 0) != (zb < 0)
        w = np.where(hit, za / np.where(hit, za - zb, 1.0), 0.0)
        segs.append(np.where(hit[:, None], (a + w[:, None] * (b - a))[:, :2], np.nan))
    s = np.stack(segs, axis=1)                   # (T, 3, 2), two of three edges hit
    out = [row[~np.isnan(row[:, 0])][:2] for row in s]
    return np.array([o for o in out if len(o) == 2])


import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402

fig, axes = plt.subplots(1, 1, figsize=(7.2, 5.2), dpi=110 if quick else 150)
a = axes
for comp, colour, ls, label in ((first, "0.55", "-", "$c_f$ (t = 0)"), (last, "0.55", "--", "$c_l$ (t = 1)")):
    a.add_collection(LineCollection(cut(comp.vertices, comp.triangles), colors=colour, linestyles=ls, lw=1.2,
                                    label=label))
adv_f = motion.positions_f(surfaces[0].vertices, t)
adv_l = motion.positions_l(surfaces[2].vertices, t)
a.add_collection(LineCollection(cut(adv_f, first.triangles), colors="tab:blue", lw=1.6,
                                label=f"$c_f$ advected to t = {t:.2f}"))
a.add_collection(LineCollection(cut(adv_l, last.triangles), colors="tab:orange", lw=1.6, linestyles=":",
                                label=f"$c_l$ advected back to t = {t:.2f}"))
a.add_collection(LineCollection(cut(node.vertices, node.triangles), colors="tab:red", lw=1.8,
                                label="node $o$"))
near = np.abs(cloud[:, 2]) < 0.5 * h
a.scatter(cloud[near, 0], cloud[near, 1], s=4, c="k", alpha=0.5, label="interpolated cloud (samples)")
a.set_aspect("equal")
a.autoscale()
a.set_xlabel("x (cells)")
a.set_ylabel("y (cells)")
a.set_title(f"surface deviation of o: {surface:.2f} cells;  samples deviation: {samples:.2f} cells", fontsize=10)
a.legend(loc="lower left", fontsize=7, frameon=False)
args.out.mkdir(parents=True, exist_ok=True)
path = args.out / "deviation-window.png"
fig.tight_layout()
fig.savefig(path)
print(f"written to {path}")
