"""``levels="auto"``, drawn: where the adaptive search puts its levels, and why.

Left, the Gauss blob (three Gaussians that merge): its component count over
the isovalue, the levels ``levels="auto"`` chose -- the uniform grid it
starts from (16 levels), the ones inserted because matched surfaces of two
neighbours differed by more than epsilon (change), and the ones bisecting a
change in the count (event) -- and the merge values of the Gaussians derived
from their formula (the saddle between two peaks: Newton on the analytic
gradient from the lowest point of the segment between them). Every merge
lies between two levels at most ``event_tolerance`` (0.5 % of the range)
apart.

Right, the distorted sphere started from 8 levels: the x half-axis of its
surfaces over the isovalue (``pcsel.datasets``), the levels auto chose, the
representatives pcsel keeps on them, against the uniform 8 levels and theirs.
The kink (the salient surface, the last sphere) is kept within the
tolerance by auto, missed by the uniform grid.

It writes ``auto-levels.png`` under ``--out`` (default ``docs/``; the README
shows that file) and prints what both cost against a uniform grid (levels
extracted, wall time). ``--quick`` runs smaller volumes (what CI runs).
"""

# %% options
import argparse
import os
import time
from pathlib import Path

import numpy as np

import pcsel
import pcsel.pipeline  # noqa: F401 - imported before anything is timed
from pcsel import datasets
from pcsel.adaptive import auto_levels

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--quick", action="store_true", help="smaller volumes and clouds (what CI runs)")
parser.add_argument("--out", type=Path, default=Path("docs"))
args = parser.parse_args()
quick = args.quick or os.environ.get("PCSEL_QUICK") == "1"
n_blob, n_sphere, points = (32, 32, 512) if quick else (64, 64, 4096)
coarse = 64 if quick else 256

# %% the Gauss blob: auto levels, and the merges derived from the Gaussians
blob = datasets.gauss_blob(n_blob)
t0 = time.perf_counter()
auto = auto_levels(blob, epsilon=2)
t_auto = time.perf_counter() - t0
values, counts, why = auto.values, [len(b[0]) for b in auto.built], auto.why

merges = datasets.gauss_blob_merges(n_blob)  # the saddles of the peaks' maximum spanning tree
brackets = [(a, b) for a, b, ca, cb in zip(values, values[1:], counts, counts[1:]) if ca != cb]
for s in merges:  # at 64^3 inside its bracket; coarser grids move the trilinear field's saddle a little
    a, b = min(brackets, key=lambda ab: max(ab[0] - s, s - ab[1], 0.0))
    print(f"merge at {s:.4f} (analytic): count changes between levels {a:.4f} and {b:.4f} "
          f"(width {b - a:.4f}{'' if a <= s <= b else f', {max(a - s, s - b):.4f} outside'})")

# %% what it costs against uniform grids: levels extracted, select wall time (full size only)
kw = dict(epsilon=2, jobs=1, dense_points=points, coarse_points=coarse)
print(f"gauss blob: the search alone {t_auto:.1f} s for {len(values)} levels ({auto.rounds} rounds)")
if not quick:
    print("gauss blob, pcsel.select: levels extracted / wall / representatives")
    for label, lv in (("auto (16 -> max 128)", dict(levels="auto")), ("uniform 32", dict(levels=32)),
                      ("uniform 64", dict(levels=64))):
        t0 = time.perf_counter()
        sel = pcsel.select(blob, **lv, **kw)
        print(f"  {label:22s} {len(sel.levels):4d} levels  {time.perf_counter() - t0:6.1f} s  "
              f"{len(sel.representatives):3d} kept")

# %% the distorted sphere from 8 levels: auto vs the uniform 8
sphere = datasets.distorted_sphere(n_sphere)
kink = datasets.distorted_sphere_kink(n_sphere)
t0 = time.perf_counter()
sel_auto = pcsel.select(sphere, levels="auto", grid_levels=8, **kw)
t_sphere_auto = time.perf_counter() - t0
sel_uni = pcsel.select(sphere, levels=8, **kw)
t_sphere_uni = time.perf_counter() - t0 - t_sphere_auto
print(f"distorted sphere, pcsel.select: auto from 8 {t_sphere_auto:.1f} s, uniform 8 {t_sphere_uni:.1f} s")
lo, hi = sphere.finite_range
tol = 0.005 * (hi - lo)
for name, sel in (("auto from 8", sel_auto), ("uniform 8", sel_uni)):
    kept = sorted({sel.levels[lv]["value"] for lv, _ in sel.representatives})
    near = min(abs(v - kink) for v in kept)
    print(f"distorted sphere, {name}: {len(sel.levels)} levels, kept {', '.join(f'{v:.3g}' for v in kept)}; "
          f"nearest to the kink {kink:g}: {near:.3g} ({'within' if near <= tol else 'outside'} {tol:.3g})")

# %% the figure
import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

COLOURS = {"grid": "0.35", "change": "tab:blue", "event": "tab:orange"}
MARKERS = {"grid": "o", "change": "s", "event": "D"}
fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4.4), dpi=110 if quick else 150)
a1.step(values, counts, where="post", color="0.7", lw=1, zorder=1)
for w in ("grid", "change", "event"):
    xs = [v for v, y in zip(values, why) if y == w]
    a1.plot(xs, [c for c, y in zip(counts, why) if y == w], MARKERS[w], color=COLOURS[w], ms=4.5,
            ls="none", label=f"{w} ({len(xs)})", zorder=3)
for k, s in enumerate(merges):
    a1.axvline(s, color="tab:red", ls=":", lw=1.2, label="merge of two Gaussians (analytic)" if k == 0 else None)
a1.set_xlabel("isovalue")
a1.set_ylabel("components")
a1.set_yticks(range(0, max(counts) + 2))
a1.set_title(f"Gauss blob {n_blob}^3, levels='auto', epsilon 2: {len(values)} levels", fontsize=10)
a1.legend(fontsize=7, loc="upper right", frameon=False)

v = np.linspace(lo, hi, 2000)
R = n_sphere / 2.0  # the surfaces' x half-axis (pcsel.datasets.distorted_sphere's docstring)
a_half = v + datasets.SPHERE_JUMP * R * np.clip((v - kink) / (datasets.SPHERE_RAMP * R), 0.0, 1.0)
a2.plot(v, a_half, color="0.6", lw=1.2, label="x half-axis of the surface at v")
row = 0.09 * float(a_half.max())  # the two rows of levels under the curve
for y, (name, sel) in ((-row, ("auto from 8", sel_auto)), (-2.6 * row, ("uniform 8", sel_uni))):
    vals = [lvl["value"] for lvl in sel.levels]
    reasons = [lvl.get("why", "grid") for lvl in sel.levels]
    for w in ("grid", "change", "event"):
        xs = [x for x, r in zip(vals, reasons) if r == w]
        if xs:
            a2.plot(xs, [y] * len(xs), MARKERS[w], color=COLOURS[w], ms=4.5, ls="none")
    kept = sorted({vals[lv] for lv, _ in sel.representatives})
    a2.plot(kept, [y] * len(kept), "o", mfc="none", mec="tab:red", ms=10, mew=1.6, ls="none")
    a2.text(lo, y + 0.45 * row, f"{name}: {len(vals)} levels, {len(kept)} kept", fontsize=7)
a2.axvline(kink, color="tab:red", ls=":", lw=1.2, label=f"kink (salient surface) v = {kink:g}")
zoom = a2.inset_axes([0.58, 0.27, 0.4, 0.4])  # the auto levels around the kink
near = [(lvl["value"], lvl["why"]) for lvl in sel_auto.levels if abs(lvl["value"] - kink) < 12 * tol]
zv = np.linspace(kink - 12 * tol, kink + 12 * tol, 400)
zoom.plot(zv, zv + datasets.SPHERE_JUMP * R * np.clip((zv - kink) / (datasets.SPHERE_RAMP * R), 0.0, 1.0),
          color="0.6", lw=1.2)
for x, w in near:
    zoom.plot([x], [x + datasets.SPHERE_JUMP * R * np.clip((x - kink) / (datasets.SPHERE_RAMP * R), 0.0, 1.0)],
              MARKERS[w], color=COLOURS[w], ms=4.5)
kept_auto = {sel_auto.levels[lv]["value"] for lv, _ in sel_auto.representatives}
for x in kept_auto:
    if abs(x - kink) < 12 * tol:
        zoom.plot([x], [x + datasets.SPHERE_JUMP * R * np.clip((x - kink) / (datasets.SPHERE_RAMP * R), 0, 1)],
                  "o", mfc="none", mec="tab:red", ms=10, mew=1.6)
zoom.axvline(kink, color="tab:red", ls=":", lw=1.0)
zoom.axvspan(kink - tol, kink + tol, color="tab:red", alpha=0.08)
zoom.set_title(f"auto levels near the kink (shaded: +-{tol:.2g})", fontsize=7)
zoom.tick_params(labelsize=6)
for w in ("grid", "change", "event"):
    a2.plot([], [], MARKERS[w], color=COLOURS[w], ms=4.5, ls="none", label=f"level: {w}")
a2.plot([], [], "o", mfc="none", mec="tab:red", ms=10, mew=1.6, ls="none", label="kept by pcsel")
a2.set_xlabel("isovalue v")
a2.set_ylabel("cells")
a2.set_ylim(-3.4 * row, None)
a2.set_title(f"distorted sphere {n_sphere}^3 from 8 levels, epsilon 2", fontsize=10)
a2.legend(fontsize=7, loc="upper left", frameon=False)
args.out.mkdir(parents=True, exist_ok=True)
path = args.out / "auto-levels.png"
fig.tight_layout()
fig.savefig(path)
print(f"written to {path}")
