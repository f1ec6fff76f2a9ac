"""Built-in data sets rebuilt from the paper's descriptions (Sec. 7, Fig. 2).

A name that is not a path selects one of these: ``pcsel select
distorted-sphere --epsilon 1 --out res/``. Every generator is deterministic
(procedural noise is seeded) and returns a :class:`~pcsel.isosurface.Volume`
with unit voxel spacing -- or, for the time series ``5jets``, a list of
them -- so epsilon is in cells, as in the paper's Fig. 3.

:data:`DEFAULTS` holds per-data-set default parameters of :func:`pcsel.select`
(the Bucky Ball's sub-range of isovalues, the 5jets' fixed isovalue), used
when the caller gives none. The real CT skull of the benchmarks is read by
:func:`skull` (it is not generated, so it is not in :data:`DATASETS`).
"""

from __future__ import annotations

import functools
import math
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .errors import InputError, ParameterError, check_int
from .isosurface import Volume

__all__ = ["distorted_sphere", "gauss_blob", "gauss_blob_merges", "GAUSS_BLOB", "bucky_ball", "rayleigh_taylor", "five_jets", "skull",
           "c60_vertices", "load", "names", "defaults", "DATASETS", "DEFAULTS", "SKULL_PATH"]

#: The founders' real inputs: ``$PCSEL_SHARED_DATA``, else ``../shared/data`` beside the checkout
#: (tests and benchmarks only; they skip what is absent).
SHARED_DATA = Path(os.environ.get("PCSEL_SHARED_DATA") or Path(__file__).resolve().parents[2] / "shared" / "data")
#: Where the real 64^3 CT skull lives.
SKULL_PATH = SHARED_DATA / "skull_64x64x64_float32.raw"
SKULL_SPACING = (3.94305, 3.94305, 3.65079)


def _grid(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    c = (n - 1) / 2.0
    ax = np.arange(n, dtype=np.float64) - c
    return np.meshgrid(ax, ax, ax, indexing="ij")


def _frozen(data: np.ndarray, source: str) -> Volume:
    arr = np.ascontiguousarray(data, dtype=np.float32)
    arr.flags.writeable = False  # generated volumes are cached and shared
    return Volume(arr, source=source)


# ----------------------------------------------------------------------------- distorted sphere

#: Shape of the distorted sphere's family of surfaces, in units of R = n / 2.
SPHERE_KINK = 0.34375     # v_k: radius of the last sphere (11 cells at n = 64)
SPHERE_JUMP = 0.3125      # J: x half-axis jump just past the kink (10 cells at n = 64)
SPHERE_RAMP = 0.004       # isovalue width over which the jump happens
SPHERE_SIDE = 0.2         # growth of the y, z half-axes per unit of v past the kink
SPHERE_TOP = 0.625        # v_max: the field is clipped here (x half-axis 0.9375 R)


def _sphere_axes(v: np.ndarray, R: float) -> tuple[np.ndarray, np.ndarray]:
    """Half-axes ``(a, b)`` (x, and y = z) of the distorted sphere's surface at value ``v``."""
    vk, J, d = SPHERE_KINK * R, SPHERE_JUMP * R, SPHERE_RAMP * R
    past = np.clip(v - vk, 0.0, None)
    a = v + J * np.clip(past / d, 0.0, 1.0)
    b = np.minimum(v, vk) + SPHERE_SIDE * past
    return a, b


def distorted_sphere(n: int = 64) -> Volume:
    """Radially increasing field whose spheres turn elliptical part-way (Fig. 2a, 3).

    The field is defined by its family of surfaces: the isosurface at value
    ``v`` (cells) is the ellipsoid about the centre of the box with half-axes
    ``a(v)`` in x (array axis 0) and ``b(v)`` in y and z, where (``R = n / 2``)

    - ``a(v) = b(v) = v`` for ``v <= v_k = 0.34375 R`` (11 cells at
      n = 64): spheres growing linearly with the isovalue;
    - past the kink the x half-axis jumps out by ``J = 0.3125 R`` within
      ``0.004 R`` of isovalue, ``a(v) = v + J min(1, (v - v_k) / 0.004 R)``,
      while y and z grow five times slower, ``b(v) = v_k + 0.2 (v - v_k)``:
      the spheres turn into ellipsoids stretched in x.

    Both half-axes increase with ``v``, so the surfaces nest and a voxel's
    value is the unique ``v`` whose ellipsoid passes through it (bisection).
    The field is clipped at ``v_max = 0.625 R``, where the x half-axis
    reaches ``0.9375 R``, so every isosurface strictly inside the data range
    is one closed surface.

    What this gives (the paper's Fig. 3): one component on every level, so a
    contour tree has only the two ends. Every sphere is the interpolation of
    any two others, but the last sphere before the jump -- the salient
    surface at ``v_k``, mid-range (level 16 of 32 at the default sweep) --
    deviates by ~6 cells from any interpolation across the jump, so every
    epsilon up to ~5 cells keeps it. Past the kink the ellipsoids' aspect
    ratio keeps changing (1.9 to 2.3), so small epsilons keep a few more
    surfaces there than large ones.
    """
    n = check_int("n", n, "distorted_sphere", minimum=8)
    R = n / 2.0
    x, y, z = _grid(n)
    rho2 = y * y + z * z
    x2 = x * x
    lo = np.zeros_like(x)
    hi = np.full_like(x, 2.0 * R)
    for _ in range(48):  # g(v) = x^2/a^2 + rho^2/b^2 - 1 decreases in v
        mid = 0.5 * (lo + hi)
        a, b = _sphere_axes(mid, R)
        inside = x2 / np.maximum(a, 1e-12) ** 2 + rho2 / np.maximum(b, 1e-12) ** 2 <= 1.0
        hi = np.where(inside, mid, hi)
        lo = np.where(inside, lo, mid)
    f = np.minimum(0.5 * (lo + hi), SPHERE_TOP * R)
    return _frozen(f, "distorted-sphere")


def distorted_sphere_kink(n: int = 64) -> float:
    """Isovalue ``v_k`` of the salient surface (the last sphere before the jump)."""
    return SPHERE_KINK * n / 2.0


# ----------------------------------------------------------------------------- gauss blob

#: The Gauss blob's Gaussians, in units of the box (centred at 0): centre, amplitude, width.
GAUSS_BLOB = (((-0.2, -0.15, 0.0), 1.0, 0.14),
              ((0.22, -0.12, 0.05), 0.75, 0.12),
              ((0.0, 0.25, -0.05), 0.5, 0.10))


def gauss_blob(n: int = 64) -> Volume:
    """Three Gaussians of different strength summed (Fig. 2b, 4a).

    Amplitudes 1.0, 0.75 and 0.5, widths 0.14, 0.12 and 0.10 of the box, at
    three corners of a triangle (:data:`GAUSS_BLOB`): sweeping the isovalue
    down, the blobs appear one by one (strongest first), all three are apart
    for a while, then they merge into one surface (1 -> 2 -> 3 -> 2 -> 1
    components going up).
    """
    n = check_int("n", n, "gauss_blob", minimum=8)
    x, y, z = _grid(n)
    f = np.zeros_like(x)
    for (cx, cy, cz), amp, width in GAUSS_BLOB:
        d2 = (x - cx * n) ** 2 + (y - cy * n) ** 2 + (z - cz * n) ** 2
        f += amp * np.exp(-d2 / (2.0 * (width * n) ** 2))
    return _frozen(f, "gauss-blob")


def _gaussians(n: int) -> list:
    """:data:`GAUSS_BLOB` in grid coordinates of :func:`gauss_blob` ``(n)``: centres, amplitudes, widths."""
    return [(np.array(c) * n, a, w * n) for c, a, w in GAUSS_BLOB]


def _blob_field(x: np.ndarray, gs) -> np.ndarray:
    return sum(a * np.exp(-((x - c) ** 2).sum(-1) / (2 * s * s)) for c, a, s in gs)


def _blob_saddle(i: int, j: int, gs) -> float | None:
    """The field's value at the saddle between Gaussians i and j: the lowest point of the segment
    between their centres, then Newton on the analytic gradient (the field's critical point there).
    None when there is none."""
    t = np.linspace(0.0, 1.0, 2001)[:, None]
    seg = gs[i][0] + (gs[j][0] - gs[i][0]) * t
    x = seg[np.argmin(_blob_field(seg, gs))].copy()
    for _ in range(60):
        g, H = np.zeros(3), np.zeros((3, 3))
        for c, a, s in gs:
            d = x - c
            e = a * np.exp(-d @ d / (2 * s * s))
            g -= e * d / s ** 2
            H += e * (np.outer(d, d) / s ** 4 - np.eye(3) / s ** 2)
        x = x - np.linalg.solve(H, g)
    eig = np.linalg.eigvalsh(H)
    if np.abs(g).max() > 1e-12 or not (eig[0] < 0 < eig[-1]) or _blob_field(x, gs) < 1e-6:
        return None
    return float(_blob_field(x, gs))


def gauss_blob_merges(n: int = 64) -> list[float]:
    """Isovalues where :func:`gauss_blob` ``(n)``'s components merge, ascending, from its formula.

    The saddles of the maximum spanning tree of the three peaks (two merges:
    a component joins the others at the highest saddle that connects it).
    The truth ``levels="auto"`` is tested against; the sampled (trilinear)
    field of a coarse grid moves its saddles a little.
    """
    gs = _gaussians(check_int("n", n, "gauss_blob_merges", minimum=8))
    pairs = sorted(((s, i, j) for i in range(3) for j in range(i + 1, 3)
                    if (s := _blob_saddle(i, j, gs)) is not None), reverse=True)
    group, out = list(range(3)), []
    for s, i, j in pairs:
        if group[i] != group[j]:
            old = group[j]
            group = [group[i] if g == old else g for g in group]
            out.append(s)
    return sorted(out)


# ----------------------------------------------------------------------------- bucky ball

def c60_vertices() -> np.ndarray:
    """The 60 vertices of a truncated icosahedron with edge length 2, (60, 3) float64.

    All even (cyclic) permutations of ``(0, +-1, +-3 phi)``,
    ``(+-1, +-(2 + phi), +-2 phi)`` and ``(+-phi, +-2, +-(2 phi + 1))``
    (``phi`` the golden ratio); circumradius ``sqrt(9 phi + 10) ~ 4.956``.
    """
    phi = (1.0 + math.sqrt(5.0)) / 2.0
    pts = set()
    for base in ((0.0, 1.0, 3 * phi), (1.0, 2 + phi, 2 * phi), (phi, 2.0, 2 * phi + 1)):
        for sx in (-1, 1):
            for sy in (-1, 1):
                for sz in (-1, 1):
                    p = (sx * base[0], sy * base[1], sz * base[2])
                    for k in range(3):
                        q = p[k:] + p[:k]
                        pts.add(tuple(round(c, 12) + 0.0 for c in q))
    out = np.array(sorted(pts), dtype=np.float64)
    assert out.shape == (60, 3)
    return out


#: Bucky ball geometry, in units of n: circumradius of the cage, Gaussian width.
BUCKY_RADIUS = 0.33
BUCKY_SIGMA = 0.35  # of the bond length


def bucky_ball(n: int = 64) -> Volume:
    """A C60 density: one Gaussian per atom at the vertices of a truncated icosahedron (Fig. 2d, 4b).

    The cage (circumradius ``0.33 n``, bond length ``~0.133 n``, 8.5 cells
    at n = 64) carries a Gaussian of width ``0.35`` bond lengths at each of
    its 60 vertices; values are scaled so the maximum is 1. Sweeping the
    isovalue up, the closed shell (an outer and an inner surface) opens at
    the hexagons (~0.11) and the pentagons (~0.28) into one cage surface,
    which falls apart into the 60 atoms when the bonds break (~0.74); the
    atoms then shrink. The data set's default sub-range
    (:data:`DEFAULTS`: 0.3 - 0.95) is the part where the shell falls apart,
    as in the paper.
    """
    n = check_int("n", n, "bucky_ball", minimum=8)
    x, y, z = _grid(n)
    verts = c60_vertices() * (BUCKY_RADIUS * n / math.sqrt(9 * ((1 + math.sqrt(5)) / 2) + 10))
    bond = 2.0 * BUCKY_RADIUS * n / math.sqrt(9 * ((1 + math.sqrt(5)) / 2) + 10)
    s2 = 2.0 * (BUCKY_SIGMA * bond) ** 2
    f = np.zeros_like(x)
    for cx, cy, cz in verts:
        f += np.exp(-((x - cx) ** 2 + (y - cy) ** 2 + (z - cz) ** 2) / s2)
    f /= f.max()
    return _frozen(f, "bucky-ball")


# ----------------------------------------------------------------------------- rayleigh-taylor

def _smooth_noise(shape, scale: float, rng: np.random.Generator) -> np.ndarray:
    """Gaussian-filtered white noise, unit standard deviation."""
    from scipy.ndimage import gaussian_filter

    g = gaussian_filter(rng.standard_normal(shape), sigma=scale, mode="wrap")
    return g / (g.std() + 1e-12)


def rayleigh_taylor(shape: tuple[int, int, int] = (128, 128, 256), *, seed: int = 14) -> Volume:
    """A procedural Rayleigh-Taylor mixing layer with rising and falling fingers (Fig. 2c, 4c).

    Array axes are ``(x, y, z)``, z (the long axis) pointing up; the heavy
    fluid (value 1) sits on top of the light one (value 0). The interface
    ``z = h(x, y)`` is displaced by a few periodic modes plus seeded smooth
    noise, with a skewed profile -- narrow heavy spikes falling, broad light
    bubbles rising -- and the field across it is a smoothed step whose
    width varies with the position in the layer, with small-scale seeded
    noise mixed in inside the layer. The paper's data set is 128x128x256;
    ``shape`` may be smaller for tests (every length scales with it).
    """
    if len(tuple(shape)) != 3:
        raise ParameterError(f"The 'shape' parameter of rayleigh_taylor must be three integers. Got {shape!r} instead.")
    nx, ny, nz = (check_int("shape", s, "rayleigh_taylor", minimum=8) for s in shape)
    rng = np.random.default_rng(seed)
    u = (np.arange(nx) + 0.5) / nx
    v = (np.arange(ny) + 0.5) / ny
    U, V = np.meshgrid(u, v, indexing="ij")
    h = np.zeros_like(U)
    for kx, ky, amp in ((2, 2, 1.0), (3, 1, 0.6), (1, 3, 0.6), (4, 4, 0.35), (5, 2, 0.25)):
        ph1, ph2 = rng.uniform(0, 2 * np.pi, 2)
        h += amp * np.cos(2 * np.pi * kx * U + ph1) * np.cos(2 * np.pi * ky * V + ph2)
    h += 0.5 * _smooth_noise((nx, ny), 0.04 * nx, rng)
    h /= np.abs(h).max()
    # skew: spikes (h < 0, heavy falling) long and narrow, bubbles (h > 0) broad and short
    disp = np.where(h < 0, -np.abs(h) ** 0.6, 0.6 * np.abs(h) ** 1.5)
    amplitude = 0.28 * nz
    zc = 0.5 * nz + amplitude * disp  # interface height, cells
    z = np.arange(nz, dtype=np.float64)[None, None, :]
    width = 0.02 * nz * (1.0 + 1.5 * np.abs(h))[:, :, None]
    f = 0.5 * (1.0 + np.tanh((z - zc[:, :, None]) / width))
    layer = np.exp(-((z - 0.5 * nz) / (0.3 * nz)) ** 2)
    f = f + 0.12 * layer * _smooth_noise((nx, ny, nz), 0.015 * nz + 0.5, rng)
    f = np.clip(f, 0.0, 1.0)
    return _frozen(f, "rayleigh-taylor")


# ----------------------------------------------------------------------------- 5jets

#: Jet nozzles on the z = 0 face (fractions of the box) and their tilt (x, y per unit z).
JETS = (((0.5, 0.5), (0.0, 0.0), 1.15),
        ((0.27, 0.27), (-0.12, -0.1), 1.0),
        ((0.73, 0.27), (0.1, -0.12), 0.9),
        ((0.27, 0.73), (-0.1, 0.12), 0.95),
        ((0.73, 0.73), (0.12, 0.1), 0.85))


def five_jets(n: int = 64, steps: int = 21) -> list[Volume]:
    """A time series of five jets advancing and widening (Fig. 2e-h, 4d).

    ``steps`` volumes (the paper used every tenth of time steps 100 - 300:
    21). Five round jets enter through the ``z = 0`` face (axis 2) -- one in
    the middle, four around it, slightly tilted outwards -- each a Gaussian
    cross-section of radius ``r(z, t) = r_0 (1 + 1.2 z / n)(1 + t)`` times a
    smooth front at ``z = L(t) = (0.15 + 0.75 s t) n`` (``t`` in [0, 1],
    ``s`` the jet's speed), with a mushroom-like head where the front is.
    At the fixed isovalue of :data:`DEFAULTS` (0.5) the jets grow from five
    stubs into long widening plumes with a bulging head (five components on
    every step; their areas grow ~11-fold).
    """
    n = check_int("n", n, "five_jets", minimum=8)
    steps = check_int("steps", steps, "five_jets", minimum=2)
    idx = np.arange(n, dtype=np.float64)
    X, Y, Z = np.meshgrid(idx, idx, idx, indexing="ij")
    out = []
    for s in range(steps):
        t = s / (steps - 1)
        f = np.zeros_like(X)
        for (fx, fy), (tx, ty), speed in JETS:
            cx = fx * n + tx * Z
            cy = fy * n + ty * Z
            front = (0.15 + 0.75 * speed * t) * n
            r = 0.045 * n * (1.0 + 1.2 * Z / n) * (1.0 + 0.6 * t)
            head = 1.0 + 0.5 * np.exp(-((Z - front + 0.06 * n) / (0.06 * n)) ** 2)
            rad2 = ((X - cx) ** 2 + (Y - cy) ** 2) / (r * head) ** 2
            along = 0.5 * (1.0 - np.tanh((Z - front) / (0.03 * n)))
            f = np.maximum(f, np.exp(-0.5 * rad2) * along)
        out.append(_frozen(f, f"5jets[{s}]"))
    return out


# ----------------------------------------------------------------------------- skull

def skull(path=None) -> Volume:
    """The real 64^3 float32 CT skull (:data:`SKULL_PATH`), spacing 3.94305 x 3.94305 x 3.65079.

    Raises
    ------
    InputError
        When the file is absent (tests skip then).
    """
    from .io import read_volume

    p = Path(path) if path is not None else SKULL_PATH
    if not p.is_file():
        raise InputError(f"{p}: the skull volume is not there (it is only used by tests and benchmarks).")
    return read_volume(p, shape=(64, 64, 64), dtype="float32", spacing=SKULL_SPACING)


# ----------------------------------------------------------------------------- registry

#: Registry of built-in data sets: name -> (generator, one-line description).
DATASETS: dict[str, tuple[Callable, str]] = {
    "distorted-sphere": (distorted_sphere, "64^3 radial field, spheres turning elliptical at mid-range (Fig. 3)"),
    "gauss-blob": (gauss_blob, "64^3 sum of three Gaussians that merge (Fig. 4a)"),
    "bucky-ball": (bucky_ball, "64^3 C60 density, swept where the shell falls apart into atoms (Fig. 4b)"),
    "rayleigh-taylor": (rayleigh_taylor, "128x128x256 procedural mixing layer, rising/falling fingers (Fig. 4c)"),
    "5jets": (five_jets, "time series, 21 steps of 64^3: five jets advancing and widening, isovalue 0.5 (Fig. 4d)"),
}

#: Default select() parameters per data set, used when the caller gives none.
DEFAULTS: dict[str, dict] = {
    "bucky-ball": {"value_range": (0.3, 0.95)},
    "5jets": {"isovalue": 0.5},
}


def names() -> list[str]:
    """Names of the built-in data sets."""
    return list(DATASETS)


def defaults(name: str) -> dict:
    """Default :func:`pcsel.select` parameters of data set ``name`` (may be empty)."""
    return dict(DEFAULTS.get(name, {}))


@functools.lru_cache(maxsize=4)
def _cached(name: str, items: tuple):
    return DATASETS[name][0](**dict(items))


def load(name: str, **kwargs):
    """Generate the built-in data set ``name`` (see :data:`DATASETS`).

    Returns a :class:`~pcsel.isosurface.Volume` (a list of them for the time
    series ``5jets``). Results are cached (the arrays are read-only).
    """
    if name not in DATASETS:
        raise ParameterError(f"Unknown data set {name!r}; built-in data sets: {', '.join(DATASETS)}.")
    try:
        return _cached(name, tuple(sorted(kwargs.items())))
    except TypeError as exc:  # unhashable or unknown keyword
        raise ParameterError(f"Data set {name!r}: bad parameters {kwargs!r} ({exc}).") from None
