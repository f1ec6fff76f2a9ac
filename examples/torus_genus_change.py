"""A torus whose tube grows until it closes its hole: a genus change, given analytically.

The family: tori of major radius ``R = 1`` and tube radius ``r`` growing from
0.35 to 1.45. While ``r < R`` each level is a :class:`pcsel.Parametric` torus
``((R + r cos v) cos u, (R + r cos v) sin u, r sin v)`` -- exact areas
``4 pi^2 R r`` by quadrature. At ``r = R`` the hole pinches shut; beyond, the
parametric torus intersects itself, so those levels are a
:class:`pcsel.Implicit` surface ``(sqrt(x^2 + y^2) - R)^2 + z^2 - r^2 = 0``
(the points at distance ``r`` from the core circle), a closed genus-0 surface
with two dimples on the axis.

The same family is also given the classic way: the distance to the core
circle sampled on a grid, as a volume, with the tube radii as isovalues
(marching cubes). The script prints the representatives of both, the level
where the genus changes, and the areas against ``4 pi^2 R r``.

``--quick`` (what CI runs) uses fewer samples; either way it takes seconds.
"""

# %% options
import argparse
import os
import time

import numpy as np

import pcsel

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--quick", action="store_true", help="fewer samples (what CI runs)")
parser.add_argument("--levels", type=int, default=12, help="tube radii between 0.35 and 1.45")
parser.add_argument("--epsilon", type=float, default=0.04, help="world units (the major radius is 1)")
args = parser.parse_args()
quick = args.quick or os.environ.get("PCSEL_QUICK") == "1"
R = 1.0
radii = np.linspace(0.35, 1.45, args.levels)
run = dict(coarse_points=48 if quick else 96, dense_points=256 if quick else 768, jobs=1)

# %% the family, analytically


def torus(r: float) -> pcsel.Parametric:
    def f(u, v):
        return ((R + r * np.cos(v)) * np.cos(u), (R + r * np.cos(v)) * np.sin(u), r * np.sin(v))
    return pcsel.Parametric(f, u=(0, 2 * np.pi), v=(0, 2 * np.pi), resolution=48)


def distance_to_core(x: np.ndarray) -> np.ndarray:
    """Distance of every point (N, 3) to the circle of radius R in the z = 0 plane."""
    return np.sqrt((np.hypot(x[:, 0], x[:, 1]) - R) ** 2 + x[:, 2] ** 2)


box = R + radii[-1] + 0.1
bounds = ((-box, box), (-box, box), (-radii[-1] - 0.1, radii[-1] + 0.1))


def implicit(r: float) -> pcsel.Implicit:
    return pcsel.Implicit(lambda x: (np.hypot(x[:, 0], x[:, 1]) - R) ** 2 + x[:, 2] ** 2 - r * r, bounds,
                          resolution=48)


levels = [torus(r) if r < R else implicit(r) for r in radii]
t0 = time.perf_counter()
analytic = pcsel.select(levels, epsilon=args.epsilon, **run)
t_analytic = time.perf_counter() - t0

# %% the same family from a volume: marching cubes of the distance field, isovalues = tube radii
grid = pcsel.Implicit(distance_to_core, bounds, resolution=48)
volume = grid.volume()                     # pcsel.Volume, cubic cells of size h, origin at the box corner
h = volume.cell_size
t0 = time.perf_counter()
marched = pcsel.select(volume, isovalues=list(radii), epsilon=args.epsilon / h, min_area=0, **run)
t_marched = time.perf_counter() - t0

# %% what each keeps
genus = next(i for i, r in enumerate(radii) if r >= R)


def kept(sel) -> list[int]:
    return sorted({lv for lv, _ in sel.representatives})


print(f"tube radius r per level: {', '.join(f'{i}:{r:.2f}' for i, r in enumerate(radii))}")
print(f"genus 1 -> 0 between level {genus - 1} (r = {radii[genus - 1]:.2f}) and level {genus} "
      f"(r = {radii[genus]:.2f}); epsilon {args.epsilon:g} (major radius 1)")
print(f"analytic (Parametric / Implicit): representatives at levels {kept(analytic)}  ({t_analytic:.1f} s)")
print(f"marching cubes of the volume:     representatives at levels {kept(marched)}  ({t_marched:.1f} s)")
for name, sel in (("analytic", analytic), ("marching cubes", marched)):
    crossing = [lv for lv in kept(sel) if genus - 1 <= lv <= genus]
    print(f"  {name}: keeps {'level ' + ', '.join(map(str, crossing)) if crossing else 'no level'} at the genus change")
def exact_area(r: float) -> float:
    """Area of the points at distance r from the core circle: 4 pi^2 R r for r <= R, less the
    self-intersecting inner part of the parametric torus beyond (profile angles with R + r cos v < 0)."""
    vmax = np.pi if r <= R else np.arccos(-R / r)
    return 2 * np.pi * r * (2 * R * vmax + 2 * r * np.sin(vmax))


print("area / exact area per level (analytic | marching cubes):")
for i, r in enumerate(radii):
    a = sum(c.area for c in analytic.components if c.level == i)
    b = sum(c.area for c in marched.components if c.level == i)
    print(f"  level {i:2d} r = {r:.2f} {'Parametric' if r < R else 'Implicit  '}  {a / exact_area(r):.4f} | "
          f"{b / exact_area(r):.4f}")
