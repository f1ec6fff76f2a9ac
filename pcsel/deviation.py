"""Deviation of a node from the interpolation of its window, measured on the surfaces (Sec. 6).

Refinement drops a node ``o`` of a window ``[f, l]`` when ``o`` is within
epsilon of the interpolation between the window's ends at ``t_o``. Measured
between dense Poisson-disk clouds that distance is decided by sampling noise
(two independent samplings of one surface are about one sample spacing ``h``
apart). This module measures the *surfaces*: its floor on a component
against a re-sampled copy of itself is a small fraction of a cell
(``benchmarks/bench_deviation.py``).

API
---
``default_radius(h) -> float``
    Median radius (world units) from the dense sample spacing ``h``.
``window_motion(mesh_f, mesh_l, A, B, plan, *, radius) -> Motion``
    Once per window. ``mesh_*``: :class:`Surface`, Component-like (``.vertices``
    (V, 3), ``.triangles`` (T, 3)), ``(vertices, triangles)`` tuple, or a (V, 3)
    cloud; ``A`` (n, 3) and ``B`` (m, 3) the dense clouds on them; ``plan`` the
    exact :class:`~pcsel.transport.TransportPlan` from ``A`` to ``B``.
``Motion``
    Frozen dataclass of numpy: ``targets_f`` (Vf, 3) float64 (where ``c_f``'s
    vertices are on ``c_l``), ``targets_l`` (Vl, 3) float64, the paths' Phong
    terms ``bend_f``/``bend_l`` (or ``None``), and an edge bound ``reach`` with the
    triangles ``long_f``/``long_l`` that may exceed it.
``Surfaces(meshes)``
    Per-node :class:`Surface` (Open3D scene, k-d tree, normals, vertex
    groups), each built on first use and reused by every window.
``surface_deviation(surfaces, o, f, l, motion, t, *, bound=None) -> Deviation``
    Per (window, node). ``Deviation(value, exact)``: ``exact=False`` only with a
    ``bound``, when ``value`` is a lower bound already above it, or (with
    ``certify``) an upper bound at most it.

The method
----------
1. The exact transport plan ``P`` between ``A`` (on ``c_f``) and ``B`` (on
   ``c_l``) is kept.
2. Barycentric map: ``a_i`` moves to ``sum_j P_ij b_j / sum_j P_ij``
   (displacement ``d_i``); likewise every ``b_j`` backwards onto ``A``.
3. Robust smoothing: every displacement becomes the component-wise median of
   the displacements of the cloud points within ``radius`` of it (world
   units, about the 32-neighbour radius of the dense density). Exact plans
   carry long-range pairs and split mass whose average leaves the surface;
   the median discards both.
4. Snapping. The cloud points are snapped first: the closest point of the
   other end's mesh to ``a_i + d_i`` on a triangle facing the same way (the
   normals agree; the other mesh may be oriented the other way round as a
   whole), retried from half the displacement, then from the point itself.
   The snapped displacements of the agreeing points are carried to every
   vertex (inverse-distance weights over its 4 nearest such points) and the
   vertices are snapped the same way; a vertex still facing the wrong way
   takes the mean displacement of its resolved mesh neighbours (front by
   front), else keeps its first attempt. So every vertex of ``c_f`` gets a
   target on ``c_l`` and every vertex of ``c_l`` one on ``c_f``.
5. Advection. ``V_f(t) = (1 - t) v + t target + t (1 - t) bend`` (``V_l``
   the same with ``1 - t``): ``t = 0`` and ``t = 1`` reproduce the two ends
   exactly, and ``bend = (1/2) ((c.n1) n1 - (c.n0) n0)`` (``c = target - v``,
   ``n0``/``n1`` the normals at both ends; Phong tessellation with factor
   1/2) removes the sag of a chord between two points of one curved surface
   while translations and motions along the normal (``n0 = n1``) stay
   straight lines. Measured (factor 1/2 against straight lines): floor
   0.30-0.33 against 0.43-0.49 cells on three 128x128x256 Rayleigh-Taylor
   levels; a Z-folded sheet whose folds double in radius, 0.27-0.29 against
   0.44-0.59 (three seeds); unchanged on concentric spheres (radial paths).
6. The deviation of ``o`` is the two-sided Hausdorff distance between ``o``'s
   mesh and the union of the two advected meshes, **vertex-based**, with
   exact point-to-triangle distances: interpolate -> ``o`` is the largest
   distance from an advected vertex to ``o``'s triangles, ``o`` ->
   interpolate the largest distance from a vertex of ``o`` to the nearer
   advected mesh.
7. Point clouds (no triangles) are their own surface: distances are
   point-to-point (scipy ``cKDTree``); the points are advected with their
   displacement and snapped onto the nearest point of the other cloud (no
   normals, no bend). The floor is then about one input spacing. A window
   with a cloud at either end is treated as two clouds.

How the maximum is computed (exactly, without touching most vertices)
---------------------------------------------------------------------
Distances to a surface are 1-Lipschitz. Vertices are grouped by cubes of
:data:`GROUP_EDGES` median edge lengths (:meth:`Surface.groups`); each
group's representative (the vertex nearest the cube's centre) is measured
first and a member only when the representative's distance plus their gap
could beat the largest distance found so far.

* interpolate -> ``o``: Open3D ``RaycastingScene.compute_distance`` on
  ``o``'s scene (built once per node), float32 with coordinates centred;
  the candidates for the maximum are recomputed in float64 on the triangle
  Open3D finds.
* ``o`` -> interpolate: the advected meshes change with every ``t`` and an
  Open3D scene costs ~1.5 us per triangle to build. Instead: upper bounds
  from a k-d tree of the advected representatives, then of all advected
  vertices (exact distance to the triangles around the 2 nearest vertices),
  and an exact search for the points whose bound could still beat the
  maximum: every triangle with a corner within ``bound + rho`` of the point
  (``rho`` = ``reach`` / sqrt(3) bounds the distance from any point of a
  triangle with no edge longer than ``reach`` to its nearest corner; the few
  advected triangles that may be longer, torn apart by the motion, are
  listed per window in :class:`Motion` and checked one by one). Before any
  of that, the vertices of ``o`` that share a cube with an advected vertex
  at the largest distance found so far (:class:`_Cubes`) are within it and
  are not measured: they cannot raise the maximum.

Both directions are interleaved (representatives, then the points with the
largest bounds, then the rest). With a ``bound`` the computation stops at the
first exact distance above it; the run is otherwise the same, so decisions
and exact values are those of the full computation. With ``certify`` as well,
points whose upper bound is within the bound are never measured: a node well
inside epsilon is accepted from its representatives' bounds alone, and the
value returned is then an upper bound (refinement computes the exact values
of the nodes it finally drops, once).

Open3D objects stay inside :class:`Surface` (and read-only inputs are
copied before they reach Open3D); what crosses the module boundary is numpy.
Nothing is random.

Measured (``benchmarks/bench_deviation.py``, 4096 dense points; cells):
floor on a component against a re-sampled copy, median/max, surface vs
samples -- distorted sphere 0.030/0.067 vs 0.96/1.07, CT skull 0.12 vs
2.3, Rayleigh-Taylor 128x128x256 0.34/0.50 vs 15.5/17.2 (``h`` = 4.9 cells).

Notes
-----
Sec. 6 of the paper, "Determine Similarity by Interpolation": this replaces
the Hausdorff distance between the node's cloud and the MCF-interpolated
cloud (Sec. 4, "Minimum Cost Flow Interpolation") by a distance between
surfaces, so that epsilon can be set well below the dense sample spacing.
"""

from __future__ import annotations

import functools
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import open3d as o3d
from scipy import sparse
from scipy.spatial import cKDTree

from ._sparse_mcf import _unique
from .errors import ParameterError
from .transport import TransportPlan

__all__ = ["Deviation", "Motion", "CloudMotion", "Probe", "cloud_motion", "window_probe", "probe_bound",
           "PROBE_STRIDE", "PROBE_STRIDES", "ball_neighbours", "vertex_neighbours",
           "Surface", "Surfaces", "default_radius", "window_motion", "surface_deviation", "closest_on_triangles", "MEDIAN_NEIGHBOURS", "IDW_POINTS", "GROUP_EDGES", "PHONG"]

#: Every ``PROBE_STRIDE``-th vertex of a window's ends is probed before its full motion (:class:`Probe`).
PROBE_STRIDE = 16
#: The probes a window's refinement tries, coarse first: every 256th vertex (a subset of every 16th)
#: rejects most far windows at a sixteenth of the probe's queries; the others go on to every 16th.
PROBE_STRIDES = (16 * PROBE_STRIDE, PROBE_STRIDE)
#: Dense points (at the dense density) that the default median radius holds.
MEDIAN_NEIGHBOURS = 32
#: Cloud points whose displacements are blended onto a mesh vertex (inverse-distance weights).
IDW_POINTS = 4
#: Fronts of wrongly facing vertices that inherit their resolved neighbours' displacement.
MAX_FRONTS = 64
#: Advected triangles longer than this many median edges are checked one by one (see :class:`_Union`).
LONG_EDGES = 4.0
#: Phong factor of the advection paths (0: straight lines); see :func:`window_motion`.
PHONG = 0.5
#: Side of the groups of vertices (in median edge lengths) whose representatives are measured first.
GROUP_EDGES = 3.0
#: Every ``PROBE``-th representative is measured before the others (a quick reject of far nodes).
PROBE = 16
#: ``o -> interpolate`` points refined per chunk, largest bound first.
_CHUNK = 8192
#: Nearest advected vertices whose triangles give the ``o -> interpolate`` upper bounds.
UB_VERTICES = 2
#: Threads of the large k-d tree queries (scipy ``workers``): 1, since pipelines run nodes in parallel processes.
WORKERS = 1
#: Query points resolved exactly per batch in the ``o -> interpolate`` direction (doubling up to it).
_FIRST_BATCH = 16
_BATCH = 512
#: Leaf size of the k-d tree of a window's advected vertices, built for each node's ``o -> interpolate`` search:
#: 17 ms against 25 ms at scipy's default 16 for 160k vertices, and its queries no slower (measured).
_LEAF = 64
#: A query touching fewer than 1/_PART of a node's triangles (vertices) gets their normals alone.
_PART = 8


@functools.cache
def _threads() -> int:
    """Threads of Open3D's scene queries: this process's cores, named (cached).

    Open3D's automatic choice (0) spends ~20 % more CPU for the same work
    (measured: 0.43 against 0.35 CPU s for 250k closest points on 2 cores, and
    0.22 against 0.18 s wall); naming the count gives the one-thread CPU time
    at the two-thread wall time. Every query is answered on its own, so the
    results do not depend on it.
    """
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def default_radius(h: float) -> float:
    """Median radius (world units) holding ~:data:`MEDIAN_NEIGHBOURS` dense points.

    Parameters
    ----------
    h : float
        Dense sample spacing ``sqrt(largest area / dense points)``: every
        dense point stands for ``h^2`` of area.

    Returns
    -------
    float
        ``sqrt(32 / pi) * h`` (~3.19 h): a disc of that radius holds 32 points.
    """
    h = float(h)
    if not (h > 0 and math.isfinite(h)):
        raise ParameterError(f"the sample spacing h must be a positive finite number, got {h!r}")
    return math.sqrt(MEDIAN_NEIGHBOURS / math.pi) * h


@dataclass(frozen=True)
class Deviation:
    """Deviation of a node from an interpolate.

    Attributes
    ----------
    value : float
        The deviation (world units) when ``exact``; otherwise a bound of it
        that decides the test against the ``bound`` it was computed against:
        a lower bound when above it, an upper bound when at most it.
    exact : bool
        True when ``value`` is the full computation's value.
    """

    value: float
    exact: bool


@dataclass(frozen=True, eq=False)
class Motion:
    """Where every vertex of a window's two ends goes (step 4 of the module docstring).

    Attributes
    ----------
    targets_f : (Vf, 3) float64 ndarray
        Position on ``c_l``'s surface of every vertex of ``c_f``.
    targets_l : (Vl, 3) float64 ndarray
        Position on ``c_f``'s surface of every vertex of ``c_l``.
    bend_f, bend_l : (V, 3) float64 ndarray or None
        Phong term of every vertex's path (see :func:`window_motion`); ``None``:
        straight paths.
    reach : float or None
        Upper bound, at every ``t``, of the longest edge of every advected
        triangle that is not listed in ``long_f``/``long_l``.
    long_f, long_l : (K,) int64 ndarray or None
        Triangles of ``c_f``/``c_l`` that may be longer than ``reach`` at some
        ``t`` (torn apart by the motion; checked one by one). ``None``
        (with ``reach``): derived per call.
    """

    targets_f: np.ndarray
    targets_l: np.ndarray
    bend_f: np.ndarray | None = None
    bend_l: np.ndarray | None = None
    reach: float | None = None
    long_f: np.ndarray | None = None
    long_l: np.ndarray | None = None

    def positions_f(self, vertices: np.ndarray, t: float) -> np.ndarray:
        """(Vf, 3) float64: the vertices of ``c_f`` advected to ``t`` (``vertices`` at 0, targets at 1)."""
        return _advect(vertices, self.targets_f, self.bend_f, float(t))

    def positions_l(self, vertices: np.ndarray, t: float) -> np.ndarray:
        """(Vl, 3) float64: the vertices of ``c_l`` advected to ``t`` (targets at 0, ``vertices`` at 1)."""
        return _advect(vertices, self.targets_l, self.bend_l, 1.0 - float(t))


def _advect(v, target, bend, s):
    """``(1 - s) v + s target + s (1 - s) bend``: ``v`` at ``s = 0``, ``target`` at ``s = 1``."""
    out = (1.0 - s) * v + s * target
    if bend is not None and 0.0 < s < 1.0:
        out += (s * (1.0 - s)) * bend
    return out


# ----------------------------------------------------------------------------- geometry helpers

def _writeable(a, dtype) -> np.ndarray:
    """``a`` as a C-contiguous writeable array (Open3D refuses read-only buffers)."""
    a = np.ascontiguousarray(a, dtype=dtype)
    return a if a.flags.writeable else a.copy()


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


# Reductions across the short axis of an (N, k) array, one column at a time: numpy's own ``axis=``
# reductions of a tall array with a few columns are ~10x slower (measured: (300000, 3), 12 ms
# against 1.3 ms for ``min(axis=0)``, 9 ms against 0.7 ms for ``all(axis=1)``). Exact, so the
# values are those of the ``axis=`` forms.

def _col_min(a: np.ndarray) -> np.ndarray:
    """``a.min(axis=0)`` of an (N, k) array."""
    return np.array([a[:, k].min() for k in range(a.shape[1])], dtype=a.dtype)


def _col_max(a: np.ndarray) -> np.ndarray:
    """``a.max(axis=0)`` of an (N, k) array."""
    return np.array([a[:, k].max() for k in range(a.shape[1])], dtype=a.dtype)


def _rows_all(b: np.ndarray) -> np.ndarray:
    """``b.all(axis=1)`` of an (N, k) bool array."""
    out = b[:, 0].copy()
    for k in range(1, b.shape[1]):
        out &= b[:, k]
    return out


def _rows_sum(a: np.ndarray) -> np.ndarray:
    """``a.sum(axis=1)`` of an (N, k) float array (k < 8: numpy adds a row's entries in order, as here)."""
    out = a[:, 0].copy()
    for k in range(1, a.shape[1]):
        out += a[:, k]
    return out


def _columns(a: np.ndarray) -> tuple[np.ndarray, ...]:
    """The columns of an (N, k) array, each contiguous (scalar gathers from them are ~2.5x faster than rows)."""
    return tuple(np.ascontiguousarray(a[:, k]) for k in range(a.shape[1]))


def _rows_any(b: np.ndarray) -> np.ndarray:
    """``b.any(axis=1)`` of an (N, k) array (nonzero entries)."""
    out = b[:, 0] != 0
    for k in range(1, b.shape[1]):
        out |= b[:, k] != 0
    return out


def _face_normals(v: np.ndarray, t: np.ndarray, columns: tuple | None = None,
                  corners: tuple | None = None) -> np.ndarray:
    """(len(t), 3) float64: ``(b - a) x (c - a)`` of triangles ``t`` of vertices ``v`` (row-wise).

    One coordinate at a time from contiguous columns (``columns``: ``v``'s,
    ``corners``: ``t``'s, when the caller keeps them): 1.7x faster than
    gathering rows, and the arithmetic of the row-wise cross product.
    """
    x, y, z = _columns(v) if columns is None else columns
    i, j, k = _columns(t) if corners is None else corners
    ax, ay, az = x[i], y[i], z[i]
    ux, uy, uz = x[j] - ax, y[j] - ay, z[j] - az
    wx, wy, wz = x[k] - ax, y[k] - ay, z[k] - az
    out = np.empty((t.shape[0], 3))
    out[:, 0] = uy * wz - uz * wy
    out[:, 1] = uz * wx - ux * wz
    out[:, 2] = ux * wy - uy * wx
    return out


def _unit(v: np.ndarray) -> np.ndarray:
    """Rows of ``v`` divided by their length (zero where the length is not positive): dividing every row,
    then clearing those, is 6x faster than dividing the selected rows alone, and gives their bits."""
    n = np.sqrt(_dot(v, v))
    with np.errstate(invalid="ignore", divide="ignore"):
        out = v / n[:, None]
    out[~(n > 0)] = 0.0
    return out


def closest_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Closest point of triangle ``(a[k], b[k], c[k])`` to ``p[k]``, for every row ``k``.

    Parameters
    ----------
    p, a, b, c : (N, 3) float64 ndarray

    Returns
    -------
    (N, 3) float64 ndarray
        Exact in float64 (Ericson, *Real-Time Collision Detection*, 5.1.5,
        vectorised); degenerate triangles give their closest corner or edge point.
    """
    ab, ac = b - a, c - a
    ap, bp, cp = p - a, p - b, p - c
    d1, d2 = _dot(ab, ap), _dot(ac, ap)
    d3, d4 = _dot(ab, bp), _dot(ac, bp)
    d5, d6 = _dot(ab, cp), _dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v = vb / denom
        w = vc / denom
        # regions in reverse order of Ericson's tests, so that the first matching test wins
        m = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)                 # edge BC
        wbc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        v = np.where(m, 1.0 - wbc, v)
        w = np.where(m, wbc, w)
        m = (vb <= 0) & (d2 >= 0) & (d6 <= 0)                           # edge AC
        v = np.where(m, 0.0, v)
        w = np.where(m, d2 / (d2 - d6), w)
        m = (d6 >= 0) & (d5 <= d6)                                      # vertex C
        v = np.where(m, 0.0, v)
        w = np.where(m, 1.0, w)
        m = (vc <= 0) & (d1 >= 0) & (d3 <= 0)                           # edge AB
        v = np.where(m, d1 / (d1 - d3), v)
        w = np.where(m, 0.0, w)
        m = (d3 >= 0) & (d4 <= d3)                                      # vertex B
        v = np.where(m, 1.0, v)
        w = np.where(m, 0.0, w)
        m = (d1 <= 0) & (d2 <= 0)                                       # vertex A
        v = np.where(m, 0.0, v)
        w = np.where(m, 0.0, w)
    bad = ~(np.isfinite(v) & np.isfinite(w))  # degenerate: only reachable for zero-area triangles
    if bad.any():
        v, w = v.copy(), w.copy()
        v[bad], w[bad] = _degenerate_uv(p[bad], a[bad], b[bad], c[bad])
    return a + v[:, None] * ab + w[:, None] * ac


def _segment_t(p, a, b):
    ab = b - a
    den = _dot(ab, ab)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(den > 0, _dot(p - a, ab) / den, 0.0)
    return np.clip(s, 0.0, 1.0)


def _degenerate_uv(p, a, b, c):
    """Barycentric ``(v, w)`` of the closest point of the three edges of (zero-area) triangles."""
    s_ab, s_ac, s_bc = _segment_t(p, a, b), _segment_t(p, a, c), _segment_t(p, b, c)
    cands = [(s_ab, np.zeros_like(s_ab)), (np.zeros_like(s_ac), s_ac), (1.0 - s_bc, s_bc)]
    best_v, best_w, best_d = None, None, None
    for v, w in cands:
        q = a + v[:, None] * (b - a) + w[:, None] * (c - a)
        d = _dot(p - q, p - q)
        if best_d is None:
            best_v, best_w, best_d = v, w, d
        else:
            take = d < best_d
            best_v, best_w, best_d = np.where(take, v, best_v), np.where(take, w, best_w), np.minimum(d, best_d)
    return best_v, best_w


def _point_triangle_distances(p, verts, corners) -> np.ndarray:
    """Distance from ``p[k]`` to the triangle of corners ``corners[0][k], corners[1][k], corners[2][k]``
    of ``verts``, float64 (three contiguous index arrays: 1.5x faster gathers than rows of triangles)."""
    cp = closest_on_triangles(p, *(verts[c] for c in corners))
    d = p - cp
    return np.sqrt(_dot(d, d))


def _mesh_arrays(mesh) -> tuple[np.ndarray, np.ndarray]:
    """(vertices, triangles) of a Surface, a Component-like object, a tuple, or a bare cloud."""
    if isinstance(mesh, Surface):
        return mesh.vertices, mesh.triangles
    if hasattr(mesh, "vertices"):
        v, t = mesh.vertices, getattr(mesh, "triangles", None)
    elif isinstance(mesh, tuple) and len(mesh) == 2:
        v, t = mesh
    else:
        v, t = mesh, None
    v = np.asarray(v)
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] == 0:
        raise ParameterError(f"a surface needs (V, 3) vertices with V > 0, got shape {v.shape}")
    if not np.isfinite(v).all():
        raise ParameterError("a surface has NaN or infinite vertex coordinates")
    t = np.zeros((0, 3), np.int32) if t is None else np.asarray(t)
    if t.size == 0:
        t = np.zeros((0, 3), np.int32)
    if t.ndim != 2 or t.shape[1] != 3:
        raise ParameterError(f"triangles must be (T, 3), got shape {t.shape}")
    return v, t


# ----------------------------------------------------------------------------- surfaces

@dataclass(frozen=True, eq=False)
class _Groups:
    """Vertices in groups: representatives (sorted), the others, and every vertex's group."""

    reps: np.ndarray     # (R,) int64 vertex ids
    members: np.ndarray  # (V - R,) int64 vertex ids
    rep_of: np.ndarray   # (V,) int64: position in ``reps`` of every vertex's representative

    @functools.cached_property
    def member_rep(self) -> tuple[np.ndarray, np.ndarray]:
        """``(rep_of[members], reps[rep_of[members]])``: every member's group and its representative's id."""
        group = self.rep_of[self.members]
        return group, self.reps[group]


def _voxel_groups(vertices: np.ndarray, side: float) -> _Groups:
    """Group the vertices by cubes of ``side`` anchored at the origin; representative nearest the centre."""
    cell = np.floor(vertices / side)
    off = vertices / side - cell - 0.5
    d2 = _dot(off, off)
    cell -= _col_min(cell)
    dims = _col_max(cell) + 1
    key = ((cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2]).astype(np.int64)
    # by cube, in any order within one; then per cube the lowest index among its vertices nearest the centre
    # (what a lexsort by cube, distance and index puts first: the same groups, 2.6x faster)
    order = np.argsort(key)
    ks = key[order]
    first = np.ones(order.shape[0], bool)
    first[1:] = ks[1:] != ks[:-1]
    group = np.cumsum(first) - 1                      # group of order[i], numbered by key
    ds = d2[order]
    nearest = np.flatnonzero(ds == np.minimum.reduceat(ds, np.flatnonzero(first))[group])
    gn = group[nearest]
    rep_of_group = np.minimum.reduceat(order[nearest], np.flatnonzero(np.r_[True, gn[1:] != gn[:-1]]))
    by_vertex = np.argsort(rep_of_group, kind="stable")
    reps = rep_of_group[by_vertex]                    # sorted vertex ids
    pos = np.empty(reps.shape[0], np.int64)
    pos[by_vertex] = np.arange(reps.shape[0])         # group -> position in ``reps``
    rep_of = np.empty(vertices.shape[0], np.int64)
    rep_of[order] = pos[group]
    is_rep = np.zeros(vertices.shape[0], bool)
    is_rep[reps] = True
    return _Groups(reps, np.flatnonzero(~is_rep), rep_of)


class Surface:
    """One mesh (or point cloud) with its query structures, each built on first use.

    Parameters
    ----------
    mesh : Component-like, (vertices, triangles) tuple, or (V, 3) array
        ``vertices`` (V, 3) float32/float64, ``triangles`` (T, 3) integer; no
        (or empty) triangles make it a point cloud. The arrays are copied
        (float64 vertices, int32 triangles), so read-only inputs are fine.

    Attributes
    ----------
    vertices : (V, 3) float64 ndarray
    triangles : (T, 3) int32 ndarray
        ``(0, 3)`` for a point cloud.
    """

    def __init__(self, mesh) -> None:
        v, t = _mesh_arrays(mesh)
        self.vertices = np.array(v, dtype=np.float64, order="C")
        self.triangles = np.array(t, dtype=np.int32, order="C")
        if self.triangles.size and (self.triangles.min() < 0 or self.triangles.max() >= self.vertices.shape[0]):
            raise ParameterError("triangles index vertices that do not exist")
        self.centre = 0.5 * (_col_min(self.vertices) + _col_max(self.vertices))
        self._scale = float(np.abs(self.vertices - self.centre).max())
        self._scene = None
        self._tree: cKDTree | None = None
        self._vnormals: np.ndarray | None = None
        self._fnormals: np.ndarray | None = None
        self._unormals: np.ndarray | None = None
        self._ring: tuple[np.ndarray, np.ndarray] | None = None
        self._groups: _Groups | None = None
        self._cubes: dict[float, _Cubes] = {}
        self._longest: np.ndarray | None = None
        self._edge_length: float | None = None
        self._corners: tuple | None = None
        self._columns: tuple | None = None

    def cubes(self, bound: float) -> "_Cubes":
        """:class:`_Cubes` of the vertices at ``bound`` (cached per bound)."""
        if bound not in self._cubes:
            self._cubes[bound] = _Cubes(self.vertices, bound)
        return self._cubes[bound]

    def __repr__(self) -> str:
        kind = "cloud" if self.is_cloud else f"{self.triangles.shape[0]} triangles"
        return f"Surface({self.vertices.shape[0]} vertices, {kind})"

    @property
    def is_cloud(self) -> bool:
        """True when there are no triangles."""
        return self.triangles.shape[0] == 0

    @property
    def scene(self):
        """Open3D ``RaycastingScene`` of the triangles (vertices centred, float32)."""
        if self._scene is None:
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(o3d.core.Tensor(_writeable(self.vertices - self.centre, np.float32)),
                                o3d.core.Tensor(_writeable(self.triangles, np.uint32)))
            self._scene = scene
        return self._scene

    @property
    def tree(self) -> cKDTree:
        """scipy k-d tree of the vertices."""
        if self._tree is None:
            self._tree = cKDTree(self.vertices)
        return self._tree

    @property
    def face_normals(self) -> np.ndarray:
        """(T, 3) float64: ``(b - a) x (c - a)`` of every triangle (length twice its area)."""
        if self._fnormals is None:
            self._fnormals = _face_normals(self.vertices, self.triangles, self.columns, self.corners)
        return self._fnormals

    def face_normals_of(self, tri: np.ndarray) -> np.ndarray:
        """``face_normals[tri]``: from the table when it exists, else for those triangles alone (same values)."""
        if self._fnormals is not None:
            return self._fnormals[tri]
        return _face_normals(self.vertices, self.triangles[tri], self.columns)

    @property
    def unit_normals(self) -> np.ndarray:
        """(T, 3) float64: the unit normal of every triangle (zero for a zero-area one; cached)."""
        if self._unormals is None:
            self._unormals = _unit(self.face_normals)
        return self._unormals

    def unit_normals_of(self, tri: np.ndarray) -> np.ndarray:
        """``unit_normals[tri]``, computed for those triangles only while the table is not needed whole.

        The same row-wise arithmetic either way, so the values are identical:
        a node that only ever answers a few queries (a window its probes
        reject) never computes the normals of all its triangles.
        """
        if self._unormals is None and tri.shape[0] * _PART < self.triangles.shape[0]:
            return _unit(self.face_normals_of(tri))
        return self.unit_normals[tri]

    @property
    def longest_edges(self) -> np.ndarray:
        """(T,) float64: the longest edge of every triangle (cached)."""
        if self._longest is None:
            self._longest = _longest_edges(self.vertices, self.corners)
        return self._longest

    @property
    def corners(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The triangles' three corner columns, each contiguous (cached)."""
        if self._corners is None:
            self._corners = _columns(self.triangles)
        return self._corners

    @property
    def columns(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The vertices' three coordinate columns, each contiguous (cached)."""
        if self._columns is None:
            self._columns = _columns(self.vertices)
        return self._columns

    @property
    def vertex_normals(self) -> np.ndarray:
        """(V, 3) float64: area-weighted unit vertex normals (zero where undefined, and for clouds)."""
        if self._vnormals is None:
            if self.is_cloud:
                self._vnormals = np.zeros_like(self.vertices)
            else:
                fn = self.face_normals
                t = self.triangles.ravel()
                nv = self.vertices.shape[0]
                self._vnormals = _unit(np.stack(
                    [np.bincount(t, weights=np.repeat(fn[:, k], 3), minlength=nv) for k in range(3)], axis=1))
        return self._vnormals

    def vertex_normals_of(self, idx: np.ndarray) -> np.ndarray:
        """``vertex_normals[idx]``, computed for those vertices only while the table is not needed whole.

        Identical values: each vertex sums the normals of its triangles in the
        same order (``np.bincount`` adds in input order; only the entries of
        other vertices are left out).
        """
        if self._vnormals is None and not self.is_cloud and idx.shape[0] * _PART < self.vertices.shape[0]:
            nv = self.vertices.shape[0]
            want = np.zeros(nv, bool)
            want[idx] = True
            flat = self.triangles.ravel()
            sel = np.flatnonzero(want[flat])
            fn, at = self.face_normals_of(sel // 3), flat[sel]
            return _unit(np.stack([np.bincount(at, weights=fn[:, k], minlength=nv)[idx] for k in range(3)], axis=1))
        return self.vertex_normals[idx]

    @property
    def rings(self) -> tuple[np.ndarray, np.ndarray]:
        """Triangles around every vertex as CSR ``(indptr (V+1,), triangle ids)``."""
        if self._ring is None:
            nv = self.vertices.shape[0]
            flat = self.triangles.ravel()
            order = _stable_order(flat, nv)
            indptr = np.zeros(nv + 1, np.int64)
            np.cumsum(np.bincount(flat, minlength=nv), out=indptr[1:])
            self._ring = (indptr, (order // 3).astype(np.int32))
        return self._ring

    def groups(self) -> "_Groups":
        """The vertices in groups of one cube of :data:`GROUP_EDGES` median edge lengths (cached).

        Each group's representative (its vertex nearest the cube's centre;
        ties: the lowest index; cubes anchored at the world origin) is
        measured first and bounds its members (clouds: nearest-neighbour
        spacings instead of edges).
        """
        if self._groups is None:
            self._groups = _voxel_groups(self.vertices, GROUP_EDGES * self._edge())
        return self._groups

    def _edge(self) -> float:
        """Median edge length (clouds: median nearest-neighbour distance); positive (cached)."""
        if self._edge_length is None:
            self._edge_length = self._median_edge()
        return self._edge_length

    def _median_edge(self) -> float:
        v = self.vertices
        if self.is_cloud:
            if v.shape[0] < 2:
                return 1.0
            d = self.tree.query(v[:: max(1, v.shape[0] // 4096)], k=2)[0][:, 1]
        else:  # the first edge of every triangle, one coordinate at a time (the arithmetic of _dot)
            i, j = self.corners[0], self.corners[1]
            dx, dy, dz = (c[j] - c[i] for c in self.columns)
            d = np.sqrt(dx * dx + dy * dy + dz * dz)
        d = d[d > 0]
        return float(np.median(d)) if d.size else 1.0

    # --- queries -------------------------------------------------------------------------

    def closest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Closest surface point of every point, and the unit normal of the triangle it is on.

        Parameters
        ----------
        points : (N, 3) float64 ndarray

        Returns
        -------
        closest : (N, 3) float64 ndarray
            On a triangle (recomputed in float64 on the triangle Open3D finds),
            or the nearest vertex of a cloud.
        normals : (N, 3) float64 ndarray
            Unit normal of that triangle (the mean of its vertex normals for a
            zero-area triangle); zero for clouds.
        """
        if self.is_cloud:
            _, i = self.tree.query(points, k=1, workers=WORKERS)
            return self.vertices[i], np.zeros_like(points)
        prim = self._primitives(points)
        v = self.vertices
        cp = closest_on_triangles(points, *(v[c[prim]] for c in self.corners))  # contiguous indices: 1.5x faster
        fn = self.unit_normals_of(prim)
        deg = ~_rows_any(fn)
        if deg.any():
            td = self.triangles[prim[deg]]
            vn = self.vertex_normals_of(td.ravel()).reshape(-1, 3, 3)
            fn[deg] = _unit(vn[:, 0] + vn[:, 1] + vn[:, 2])
        return cp, fn

    def distances(self, points: np.ndarray) -> np.ndarray:
        """(N,) float64: distance from every point to the triangles (to the nearest point of a cloud)."""
        if points.shape[0] == 0:
            return np.zeros(0)
        if self.is_cloud:
            d, _ = self.tree.query(points, k=1, workers=WORKERS)
            return np.asarray(d, dtype=np.float64)
        prim = self._primitives(points)
        return _point_triangle_distances(points, self.vertices, [c[prim] for c in self.corners])

    def feed_max(self, points: np.ndarray, run: "_Running") -> np.ndarray:
        """Feed ``run`` the exact distances of the points that can raise its maximum.

        Open3D's float32 distances (error below :meth:`_tolerance`) select the
        candidates; only those are recomputed in float64. Returns an upper
        bound of every point's distance.
        """
        if points.shape[0] == 0:
            return np.zeros(0)
        if self.is_cloud:
            d = self.distances(points)
            run.add(d)
            return d
        q = _writeable(points - self.centre, np.float32)
        d32 = self.scene.compute_distance(o3d.core.Tensor(q), nthreads=_threads()).numpy().astype(np.float64)
        tol = self._tolerance(points, float(d32.max()))
        ub = d32 + tol
        near_max = d32 >= d32.max() - 2.0 * tol  # the others are below an exact candidate's distance
        cand = near_max & (ub > run.threshold)
        run.skip(ub[near_max & ~cand])
        run.add(self.distances(points[np.flatnonzero(cand)]))
        return ub

    def _tolerance(self, points: np.ndarray, dmax: float) -> float:
        """Bound on the error of Open3D's float32 distances (coordinates centred)."""
        scale = max(float(np.abs(points - self.centre).max()), self._scale)
        return 1e-5 * (scale + dmax) + 1e-9

    def _primitives(self, points: np.ndarray) -> np.ndarray:
        q = _writeable(points - self.centre, np.float32)
        res = self.scene.compute_closest_points(o3d.core.Tensor(q), nthreads=_threads())
        return res["primitive_ids"].numpy().astype(np.int64)


class Surfaces:
    """Lazily built :class:`Surface` of every mesh of a sequence (e.g. a path's nodes).

    A node's scene and trees are built the first time a window needs them
    and then shared by every window.

    Parameters
    ----------
    meshes : sequence
        Anything :class:`Surface` accepts (Components, ``(vertices,
        triangles)`` tuples, clouds, or Surfaces), indexed by node.
    """

    def __init__(self, meshes: Sequence) -> None:
        self.meshes = meshes
        self._surfaces: dict[int, Surface] = {}

    def __getitem__(self, o: int) -> Surface:
        if o not in self._surfaces:
            m = self.meshes[o]
            self._surfaces[o] = m if isinstance(m, Surface) else Surface(m)
        return self._surfaces[o]

    def __len__(self) -> int:
        return len(self.meshes)


def _as_surface(mesh) -> Surface:
    return mesh if isinstance(mesh, Surface) else Surface(mesh)


# ----------------------------------------------------------------------------- motion

def _barycentric(A: np.ndarray, B: np.ndarray, plan: TransportPlan) -> tuple[np.ndarray, np.ndarray]:
    """Barycentric displacement of every point of ``A`` onto ``B`` and of ``B`` onto ``A`` (step 2)."""
    rows = np.asarray(plan.rows, dtype=np.int64)
    cols = np.asarray(plan.cols, dtype=np.int64)
    mass = np.asarray(plan.mass, dtype=np.float64)
    n, m = A.shape[0], B.shape[0]
    if rows.size and (rows.max() >= n or cols.max() >= m or rows.min() < 0 or cols.min() < 0):
        raise ParameterError(f"the plan indexes points outside A ({n}) or B ({m})")
    wa = np.bincount(rows, weights=mass, minlength=n)
    wb = np.bincount(cols, weights=mass, minlength=m)
    fa = np.stack([np.bincount(rows, weights=mass * B[cols, k], minlength=n) for k in range(3)], axis=1)
    fb = np.stack([np.bincount(cols, weights=mass * A[rows, k], minlength=m) for k in range(3)], axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        da = np.where(wa[:, None] > 0, fa / wa[:, None] - A, 0.0)
        db = np.where(wb[:, None] > 0, fb / wb[:, None] - B, 0.0)
    return da, db


def ball_neighbours(P: np.ndarray, radius: float) -> np.ndarray:
    """(n, k) int32: the points of ``P`` closer than ``radius`` to each point, itself first, padded with ``n``.

    The others follow in the order of the k-d tree's pairs (the median of
    step 3 does not depend on it). From the pairs of a k-d tree:
    ``query_pairs`` and the padding take half the time of nearest-neighbour
    queries with a distance bound, which must be repeated with a larger ``k``
    whenever one ball holds more points than asked for (measured: 0.38
    against 0.77 s for the 32 dense clouds of the Rayleigh-Taylor main sheet).
    A property of one cloud and radius: a caller keeps it across windows
    (:class:`CloudMotion`).
    """
    n = P.shape[0]
    pairs = cKDTree(P).query_pairs(radius, output_type="ndarray") if n > 1 else np.zeros((0, 2), np.int64)
    if pairs.size:  # query_pairs keeps distances <= radius; "closer than" is strict
        gap = P[pairs[:, 0]] - P[pairs[:, 1]]
        pairs = pairs[_dot(gap, gap) < radius * radius]
    self_ = np.arange(n)
    rows = np.concatenate([self_, pairs[:, 0], pairs[:, 1]])
    cols = np.concatenate([self_, pairs[:, 1], pairs[:, 0]])
    order = _stable_order(rows, n)  # each point's row: itself first, then the pairs in their order
    rows, cols = rows[order], cols[order]
    count = np.bincount(rows, minlength=n)
    out = np.full((n, max(1, int(count.max(initial=1)))), n, np.int32)
    out[rows, _ranks(count)] = cols
    return out


def _median_smooth(P: np.ndarray, d: np.ndarray, radius: float, neighbours: np.ndarray | None = None) -> np.ndarray:
    """Component-wise median of ``d`` over the points of ``P`` within ``radius`` of each point (step 3)."""
    n = P.shape[0]
    idx = ball_neighbours(P, radius) if neighbours is None else neighbours
    if idx.shape[1] == 1:
        return d.copy()
    cnt = np.maximum((idx < n).sum(axis=1), 1)                # the point itself is always there
    lo, hi = (cnt - 1) // 2, cnt // 2
    rows = np.arange(n)
    out = np.empty((n, 3))
    for c in range(3):  # one coordinate at a time: rows of neighbours' values, sorted in place
        vals = np.append(d[:, c], np.nan)[idx]                # (n, k); missing neighbours -> NaN
        vals.sort(axis=1)                                     # NaN last
        out[:, c] = 0.5 * (vals[rows, lo] + vals[rows, hi])
    return out


def vertex_neighbours(P: np.ndarray, V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(dist, idx)``, (len(V), k): the :data:`IDW_POINTS` nearest points of ``P`` of every vertex of ``V``.

    A property of one node (its mesh and its dense cloud): a caller keeps it
    across windows (:class:`CloudMotion`).
    """
    k = min(IDW_POINTS, P.shape[0])
    dist, idx = cKDTree(P).query(V, k=k, workers=WORKERS)
    return np.asarray(dist).reshape(V.shape[0], k), np.asarray(idx, dtype=np.int32).reshape(V.shape[0], k)


def _idw(tree: cKDTree, disp: np.ndarray, V: np.ndarray) -> np.ndarray:
    """Displacement at every point of ``V``: inverse-distance weights over its nearest cloud points."""
    k = min(IDW_POINTS, tree.n)
    dist, idx = tree.query(V, k=k, workers=WORKERS)
    return _idw_weights(np.asarray(dist).reshape(V.shape[0], k), np.asarray(idx).reshape(V.shape[0], k), disp)


def _idw_weights(dist: np.ndarray, idx: np.ndarray, disp: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        w = 1.0 / dist
    on = ~_rows_all(np.isfinite(w))  # on a cloud point: that point alone
    if on.any():
        w[on] = (dist[on] == 0).astype(np.float64)
    w /= _rows_sum(w)[:, None]
    # sum_j w_ij disp[idx_ij], one coordinate and one neighbour at a time (scalar gathers; the terms in
    # the order and the arithmetic of einsum("ij,ijk->ik", w, disp[idx]), 2x faster)
    wc, ic = _columns(w), _columns(idx)
    out = np.empty((w.shape[0], 3))
    for k, d in enumerate(_columns(disp)):
        acc = wc[0] * d[ic[0]]
        for j in range(1, len(wc)):
            acc += wc[j] * d[ic[j]]
        out[:, k] = acc
    return out


def _snap_points(x: np.ndarray, normals: np.ndarray, disp: np.ndarray, dst: Surface,
                 sign: float | None = None):
    """Closest points on ``dst`` of ``x + disp`` on triangles facing like ``normals`` (step 4).

    Points whose triangle faces the other way are retried from half the
    displacement, then from themselves. ``sign`` -1 means ``dst`` is oriented
    the other way round (decided here by the majority when not given).

    Returns
    -------
    target, normal : (N, 3) float64 ndarray
        Snapped position and the unit normal of its triangle.
    bad : (N,) bool ndarray
        Still facing the wrong way (``target`` is then the first attempt).
    sign : float
    """
    target, fn = dst.closest(x + disp)
    dots = _dot(normals, fn)
    if sign is None:
        sign = -1.0 if dots.sum() < 0 else 1.0
    bad = sign * dots <= 0
    for frac in (0.5, 0.0):
        if not bad.any():
            break
        idx = np.flatnonzero(bad)
        t2, fn2 = dst.closest(x[idx] + frac * disp[idx])
        ok = sign * _dot(normals[idx], fn2) > 0
        target[idx[ok]] = t2[ok]
        fn[idx[ok]] = fn2[ok]
        bad[idx[ok]] = False
    return target, fn, bad, sign


def _snap(src: Surface, disp: np.ndarray, dst: Surface, sign: float) -> tuple[np.ndarray, np.ndarray]:
    """Target on ``dst`` of every vertex of ``src`` displaced by ``disp``, and ``dst``'s normal there."""
    v, vn = src.vertices, src.vertex_normals
    target, fn, bad, sign = _snap_points(v, vn, disp, dst, sign)
    # still facing the wrong way: take the mean displacement of the resolved mesh neighbours,
    # front by front, while that resolves anything
    indptr, ring = src.rings
    for _ in range(MAX_FRONTS):
        if not bad.any():
            break
        rows = np.flatnonzero(bad)
        owner, tri = _gather(indptr, ring, rows)
        owner = np.repeat(owner, 3)
        nb = src.triangles[tri].ravel().astype(np.int64)  # the vertices of the triangles around
        good = ~bad[nb]
        owner, nb = owner[good], nb[good]
        if owner.size == 0:
            break
        count = np.bincount(owner, minlength=rows.shape[0])
        step = np.stack([np.bincount(owner, weights=target[nb, k] - v[nb, k], minlength=rows.shape[0])
                         for k in range(3)], axis=1)
        front = np.flatnonzero(count > 0)
        idx = rows[front]
        t2, fn2 = dst.closest(v[idx] + step[front] / count[front, None])
        ok = sign * _dot(vn[idx], fn2) > 0
        if not ok.any():
            break
        target[idx[ok]] = t2[ok]
        fn[idx[ok]] = fn2[ok]
        bad[idx[ok]] = False
    return target, fn


def _vertex_displacements(P: np.ndarray, step: np.ndarray, ok: np.ndarray, V: np.ndarray,
                          near: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Displacement of every vertex: inverse-distance weights over the nearest cloud points with ``ok``.

    ``near``: :func:`vertex_neighbours` of ``V`` in ``P`` (all points); a vertex
    whose nearest points all have ``ok`` keeps them, the others are queried
    among the ``ok`` points only -- the same neighbours either way.
    """
    if near is not None and near[1].shape[1] == min(IDW_POINTS, P.shape[0]):
        dist, idx = near
        redo = np.flatnonzero(~_rows_all(ok[idx])) if ok.any() and not ok.all() else np.zeros(0, np.int64)
        out = _idw_weights(dist, idx, step)
        if redo.size:
            out[redo] = _vertex_displacements(P, step, ok, V[redo])
        return out
    if ok.any() and not ok.all():
        P, step = P[ok], step[ok]
    return _idw(cKDTree(P), step, V)


def _bend(v: np.ndarray, n0: np.ndarray, target: np.ndarray, n1: np.ndarray) -> np.ndarray:
    """Phong term of every vertex's path: ``PHONG * ((c.n1) n1 - (c.n0) n0)``, ``c = target - v``."""
    c = target - v
    return PHONG * (_dot(c, n1)[:, None] * n1 - _dot(c, n0)[:, None] * n0)


def _cloud_array(X, name: str) -> np.ndarray:
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 3 or X.shape[0] == 0:
        raise ParameterError(f"{name} must be a non-empty (N, 3) array, got shape {X.shape}")
    return np.ascontiguousarray(X)


def window_motion(mesh_f, mesh_l, A, B, plan: TransportPlan, *, radius: float,
                  clouds: CloudMotion | None = None) -> Motion:
    """Targets of both ends' vertices on the other end (steps 1-4 of the module docstring).

    Parameters
    ----------
    mesh_f, mesh_l : Surface, Component-like, (vertices, triangles) tuple or (V, 3) cloud
        The window's first and last component. Pass the :class:`Surface`
        objects of a :class:`Surfaces` to reuse their scenes.
    A : (n, 3) array_like
        Dense cloud on ``mesh_f``.
    B : (m, 3) array_like
        Dense cloud on ``mesh_l``.
    plan : TransportPlan
        Exact plan from ``A`` to ``B`` (:func:`pcsel.transport.transport_plan`).
    radius : float
        Median radius in world units (:func:`default_radius` of the dense
        sample spacing).
    clouds : CloudMotion, optional
        :func:`cloud_motion` of the same window, when already computed (for a :func:`window_probe`).

    Returns
    -------
    Motion
        Computed once per window, reused for every node and ``t``.
    """
    radius = float(radius)
    if not (radius > 0 and math.isfinite(radius)):
        raise ParameterError(f"radius must be a positive number, got {radius!r}")
    sf, sl = _as_surface(mesh_f), _as_surface(mesh_l)
    A, B = _cloud_array(A, "A"), _cloud_array(B, "B")
    if plan.n != A.shape[0] or plan.m != B.shape[0]:
        raise ParameterError(f"the plan is between {plan.n} and {plan.m} points, A and B have "
                         f"{A.shape[0]} and {B.shape[0]}")
    cm = clouds if clouds is not None else CloudMotion(sf, sl, A, B, plan, radius=radius)
    (step_a, ok_a), (step_b, ok_b) = cm.forward(), cm.backward()
    if cm.clouds:  # clouds: no normals to agree on, nearest point of the other cloud
        cf, cl = _CloudView(sf), _CloudView(sl)
        return Motion(cl.nearest(sf.vertices + _vertex_displacements(A, step_a, ok_a, sf.vertices)),
                      cf.nearest(sl.vertices + _vertex_displacements(B, step_b, ok_b, sl.vertices)))
    disp_f = _vertex_displacements(A, step_a, ok_a, sf.vertices, cm.vertex_neighbours(0))
    disp_l = _vertex_displacements(B, step_b, ok_b, sl.vertices, cm.vertex_neighbours(1))
    target_f, nf = _snap(sf, disp_f, sl, cm.sign)
    target_l, nl = _snap(sl, disp_l, sf, cm.sign)
    bend_f = _bend(sf.vertices, sf.vertex_normals, target_f, nf) if PHONG else None
    bend_l = _bend(sl.vertices, sl.vertex_normals, target_l, nl) if PHONG else None
    Bf, Bl = _edge_bounds(sf, target_f, bend_f), _edge_bounds(sl, target_l, bend_l)
    reach = _reach(sf, sl)
    return Motion(target_f, target_l, bend_f, bend_l, reach, np.flatnonzero(Bf > reach),
                  np.flatnonzero(Bl > reach))


class CloudMotion:
    """Where a window's dense clouds go (steps 2-4 on the clouds), computed one direction at a time.

    What :func:`window_motion` and :func:`window_probe` extend to the mesh
    vertices. :meth:`forward` moves ``A`` (on ``c_f``) onto ``c_l`` and decides
    whether the two ends face the same way (``sign``); :meth:`backward` moves
    ``B`` onto ``c_f``. Each is computed on first use, so a window rejected by
    its forward probe never computes the backward direction.

    Parameters
    ----------
    mesh_f, mesh_l, A, B, plan, radius
        As :func:`window_motion`.
    normals_a, normals_b : (n, 3), (m, 3) float64 ndarray, or a callable returning it, optional
        Normal of the triangle under every point of ``A`` on ``c_f`` (of ``B``
        on ``c_l``): a property of a node and its cloud, so a caller can keep
        it across windows (:meth:`Surface.closest`); a callable is asked only
        when its direction is computed; computed here when not given.
    neighbours_a, neighbours_b : (n, k), (m, k) int ndarray, or a callable returning it, optional
        :func:`ball_neighbours` of ``A`` (of ``B``) at ``radius``: likewise a
        property of a node's cloud that a caller can keep across windows.
    vertex_neighbours_a, vertex_neighbours_b : (dist, idx) tuple, or a callable returning it, optional
        :func:`vertex_neighbours` of ``c_f``'s vertices in ``A`` (of ``c_l``'s in ``B``).
    """

    def __init__(self, mesh_f, mesh_l, A, B, plan: TransportPlan, *, radius: float,
                 normals_a: np.ndarray | None = None, normals_b: np.ndarray | None = None,
                 neighbours_a: np.ndarray | None = None, neighbours_b: np.ndarray | None = None,
                 vertex_neighbours_a=None, vertex_neighbours_b=None) -> None:
        self.sf, self.sl = _as_surface(mesh_f), _as_surface(mesh_l)
        self.A, self.B = _cloud_array(A, "A"), _cloud_array(B, "B")
        self.plan, self.radius = plan, float(radius)
        self._normals = [normals_a, normals_b]
        self._neighbours = [neighbours_a, neighbours_b]
        self._vertex_neighbours = [vertex_neighbours_a, vertex_neighbours_b]
        self._bary: tuple | None = None
        self._steps: list = [None, None]
        self.clouds = self.sf.is_cloud or self.sl.is_cloud
        self.sign: float | None = None

    def vertex_neighbours(self, side: int):
        """:func:`vertex_neighbours` of one end's vertices in its cloud, when the caller keeps them (else None)."""
        got = self._vertex_neighbours[side]
        return got() if callable(got) else got

    def _displacement(self, side: int) -> np.ndarray:
        if self._bary is None:
            self._bary = _barycentric(self.A, self.B, self.plan)
        P = self.A if side == 0 else self.B
        nb = self._neighbours[side]
        nb = nb() if callable(nb) else nb
        return _median_smooth(P, self._bary[side], self.radius, nb)

    def _step(self, side: int) -> tuple[np.ndarray, np.ndarray]:
        if self._steps[side] is None:
            if side == 1 and not self.clouds:
                self._step(0)  # the sign comes from the forward direction
            P, src, dst = (self.A, self.sf, self.sl) if side == 0 else (self.B, self.sl, self.sf)
            d = self._displacement(side)
            if self.clouds:  # clouds: no normals to agree on, nearest point of the other cloud
                step, ok = _CloudView(dst).nearest(P + d) - P, np.ones(P.shape[0], bool)
            else:
                normals = self._normals[side]
                normals = normals() if callable(normals) else normals
                if normals is None:
                    normals = src.closest(P)[1]
                target, _, bad, sign = _snap_points(P, normals, d, dst, self.sign)
                self.sign = sign
                step, ok = target - P, ~bad
            self._steps[side] = (step, ok)
        return self._steps[side]

    def forward(self) -> tuple[np.ndarray, np.ndarray]:
        """``(step_a, ok_a)``: displacement of every point of ``A`` onto ``c_l``, and which faced the right way."""
        return self._step(0)

    def backward(self) -> tuple[np.ndarray, np.ndarray]:
        """``(step_b, ok_b)``: displacement of every point of ``B`` onto ``c_f``."""
        return self._step(1)


def cloud_motion(mesh_f, mesh_l, A, B, plan: TransportPlan, *, radius: float, **normals) -> CloudMotion:
    """The :class:`CloudMotion` of a window (nothing computed until asked)."""
    return CloudMotion(mesh_f, mesh_l, A, B, plan, radius=radius, **normals)


@dataclass(frozen=True, eq=False)
class Probe:
    """Exact targets of a strided subset of one end's vertices: a lower bound before the full motion.

    Every probed vertex goes exactly where :func:`window_motion` sends it (the
    per-vertex steps: displacement, snap, bend); vertices whose snap needs
    their neighbours are left out. The advected probe points are therefore a
    subset of the advected vertices, and their largest distance to a node's
    mesh is a lower bound of the interpolate -> node distance, so of the
    deviation (:func:`probe_bound`).

    Attributes
    ----------
    positions, targets : (P, 3) float64 ndarray
        The probed vertices, and where they are at the other end.
    bend : (P, 3) float64 ndarray or None
    forward : bool
        True for ``c_f``'s vertices (at ``t``: ``s = t``), False for ``c_l``'s (``s = 1 - t``).
    """

    positions: np.ndarray
    targets: np.ndarray
    bend: np.ndarray | None
    forward: bool

    def points(self, t: float) -> np.ndarray:
        """(P, 3) float64: the probe points advected to ``t``."""
        t = float(t)
        return _advect(self.positions, self.targets, self.bend, t if self.forward else 1.0 - t)


def window_probe(clouds: CloudMotion, *, forward: bool = True, stride: int | None = None) -> Probe | None:
    """The :class:`Probe` of every ``stride``-th vertex of one end (None for clouds: nothing to save)."""
    if clouds.clouds:
        return None
    stride = PROBE_STRIDE if stride is None else int(stride)
    src, dst, P = (clouds.sf, clouds.sl, clouds.A) if forward else (clouds.sl, clouds.sf, clouds.B)
    step, ok = clouds.forward() if forward else clouds.backward()
    idx = np.arange(0, src.vertices.shape[0], stride)
    v, vn = src.vertices[idx], src.vertex_normals_of(idx)
    disp = _vertex_displacements(P, step, ok, v)  # a few vertices: their own query, not the node's whole table
    target, n, bad, _ = _snap_points(v, vn, disp, dst, clouds.sign)
    keep = ~bad
    bend = _bend(v[keep], vn[keep], target[keep], n[keep]) if PHONG else None
    return Probe(v[keep], target[keep], bend, forward)


def probe_bound(surfaces, o: int, probe: Probe, t: float) -> float:
    """A lower bound of :func:`surface_deviation` of node ``o`` at ``t`` from one :class:`Probe`."""
    if not isinstance(surfaces, Surfaces):
        surfaces = Surfaces(surfaces)
    pts = probe.points(t)
    return float(surfaces[o].distances(pts).max()) if pts.shape[0] else 0.0


def _longest_edges(P: np.ndarray, corners: tuple) -> np.ndarray:
    """(T,) float64: longest edge of every triangle of vertices ``P``.

    ``corners``: the triangles' three corner columns, contiguous
    (:attr:`Surface.corners`, or ``_columns`` of a (T, 3) array). Coordinates
    are gathered one at a time (scalar gathers are ~2.5x faster than gathering
    rows); the arithmetic is that of ``_dot(b - a, b - a)``.
    """
    x, y, z = _columns(P)

    def squared(i: int, j: int) -> np.ndarray:
        ti, tj = corners[i], corners[j]
        dx, dy, dz = x[tj] - x[ti], y[tj] - y[ti], z[tj] - z[ti]
        return dx * dx + dy * dy + dz * dz

    out = squared(0, 1)
    np.maximum(out, squared(1, 2), out=out)
    np.maximum(out, squared(2, 0), out=out)
    return np.sqrt(out)


def _edge_bounds(s: Surface, target: np.ndarray, bend: np.ndarray | None) -> np.ndarray:
    """(T,) float64: bound of every triangle's longest edge along the advection, over all ``t``.

    An edge at ``s`` is ``(1 - s) e0 + s e1 + s (1 - s) eb`` (rest, target, bend),
    no longer than ``max(|e0|, |e1|) + |eb| / 4``.
    """
    out = np.maximum(s.longest_edges, _longest_edges(target, s.corners))
    if bend is not None:
        out += 0.25 * _longest_edges(bend, s.corners)
    return out


def _reach(sf: Surface, sl: Surface) -> float:
    """Edge length above which an advected triangle is checked one by one (:data:`LONG_EDGES` median edges)."""
    return LONG_EDGES * max(sf._edge(), sl._edge())


class _CloudView:
    """A surface seen as its vertices only (a window with a cloud end)."""

    def __init__(self, s: Surface) -> None:
        self.s = s

    def nearest(self, points: np.ndarray) -> np.ndarray:
        _, i = self.s.tree.query(points, k=1, workers=WORKERS)
        return self.s.vertices[i]


# ----------------------------------------------------------------------------- deviation

class _Running:
    """Largest distance so far; raises :class:`_Exceeded` past the bound.

    With a ``floor`` (certifying ``deviation <= floor``), points whose upper
    bound is at most the floor are not measured: :meth:`skip` keeps the
    largest such bound, and the result is an upper bound (``upper``) instead
    of the exact maximum when that bound exceeds the exact maximum found.
    """

    def __init__(self, bound: float | None, floor: float | None = None) -> None:
        self.value = 0.0
        self.bound = bound
        self.floor = floor
        self.upper = 0.0

    @property
    def threshold(self) -> float:
        """Points whose upper bound is at most this need not be measured."""
        return self.value if self.floor is None else max(self.value, self.floor)

    def skip(self, ub: np.ndarray) -> None:
        """Record the upper bounds (each at most :attr:`threshold`) of points left unmeasured."""
        if ub.size:
            self.upper = max(self.upper, float(ub.max()))

    def add(self, d: np.ndarray) -> None:
        if d.size:
            self.value = max(self.value, float(d.max()))
            if self.bound is not None and self.value > self.bound:
                raise _Exceeded


class _Exceeded(Exception):
    pass


def surface_deviation(surfaces, o: int, f: int, l: int, motion: Motion, t: float, *,
                      bound: float | None = None, certify: bool = False) -> Deviation:
    """Deviation of node ``o`` from the interpolate of window ``[f, l]`` at ``t`` (steps 5-6).

    Parameters
    ----------
    surfaces : Surfaces (or a sequence of meshes, wrapped)
        The path's nodes; ``surfaces[o]``, ``surfaces[f]`` and ``surfaces[l]``
        are used (their structures are cached across calls).
    o, f, l : int
        Node and window ends.
    motion : Motion
        :func:`window_motion` of ``surfaces[f]`` and ``surfaces[l]``.
    t : float
        Interpolation parameter in [0, 1]
        (:func:`pcsel.interpolation.interpolation_parameter`).
    bound : float, optional
        Epsilon: stop as soon as the deviation is known to exceed it.
    certify : bool
        With a ``bound``: only decide ``deviation <= bound``. Points whose
        upper bound is at most ``bound`` are then not measured, and a
        deviation within the bound may come back as an upper bound of it
        (much cheaper when the deviation is well below the bound).

    Returns
    -------
    Deviation
        ``exact=True``: the two-sided vertex-based Hausdorff distance between
        ``o``'s mesh and the advected end meshes. ``exact=False`` (only with a
        ``bound``): a lower bound of it above ``bound``, or (only with
        ``certify``) an upper bound of it at most ``bound``; either way the
        decision ``value > bound`` is the full computation's.
    """
    if not isinstance(surfaces, Surfaces):
        surfaces = Surfaces(surfaces)
    so, sf, sl = surfaces[o], surfaces[f], surfaces[l]
    t = float(t)
    if not (0.0 <= t <= 1.0):
        raise ParameterError(f"t must be in [0, 1], got {t!r}")
    if motion.targets_f.shape != sf.vertices.shape or motion.targets_l.shape != sl.vertices.shape:
        raise ParameterError("the motion does not belong to this window's ends (vertex counts differ)")
    bound = None if bound is None else float(bound)
    run = _Running(bound, bound if certify else None)
    try:
        ends = [(motion.positions_f(sf.vertices, t), sf.groups()),
                (motion.positions_l(sl.vertices, t), sl.groups())]
        # both directions coarse first, so that the maximum is high before the bulk is looked at
        forward = _InterpolateToO(so, ends, run)
        forward.representatives()
        backward = _OToInterpolate(so, so.groups(), ends, sf, sl, run, motion)
        backward.resolve(_CHUNK)
        forward.members()
        backward.resolve()
    except _Exceeded:
        return Deviation(run.value, False)
    if run.upper > run.value:  # certified: some points were only bounded, by at most ``bound``
        return Deviation(run.upper, False)
    return Deviation(run.value, True)


class _Cubes:
    """Which points lie within ``bound`` of a point set ``P``, certified by cubes (no tree).

    Two tests, both exact as certificates: a point sharing a cube of side
    ``bound / sqrt(3)`` with a point of ``P`` is within the cube's diagonal
    ``bound`` of it; a point whose 3x3x3 block of cubes of side
    ``bound / (2 sqrt(3))`` holds a point of ``P`` is within the block's
    reach, twice that side's diagonal. Points the tests do not certify may
    still be within ``bound``.
    """

    def __init__(self, P: np.ndarray, bound: float) -> None:
        self.sides = [bound / math.sqrt(3.0) * (1.0 - 1e-9), bound / (2.0 * math.sqrt(3.0)) * (1.0 - 1e-9)]
        ok = P.shape[0] > 0 and all(s > 0 and math.isfinite(s) for s in self.sides)
        self.lo = _col_min(P) - 2.0 * self.sides[0] if ok else None
        self.grids = []
        if ok:
            for side in self.sides:
                span = np.floor((_col_max(P) - self.lo) / side).astype(np.int64) + 3
                if float(np.prod(span.astype(np.float64))) >= 2.0 ** 62:
                    self.lo, self.grids = None, []
                    break
                self.grids.append((side, span, None))
            self.P = P

    def _grid(self, k: int):
        side, span, occupied = self.grids[k]
        if occupied is None:  # built on first use: a dense occupancy, or the sorted codes of a large grid
            code = self._cells(self.P, self.lo, side, span)[0]
            size = int(np.prod(span))
            if size <= _DENSE_CUBES:
                occupied = np.zeros(size, bool)
                occupied[code] = True
            else:
                occupied = _unique(code)  # np.sort and a neighbour test: 10x np.unique's hashing
            self.grids[k] = (side, span, occupied)
        return side, span, occupied

    @staticmethod
    def _cells(X: np.ndarray, lo: np.ndarray, side: float, span: np.ndarray,
               margin: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Cube code of every row of ``X``, and whether its cube lies ``margin`` cubes inside the grid.

        One coordinate at a time (2x faster than flooring the rows; the same
        arithmetic, so the same codes where the cube is inside).
        """
        code = inside = None
        for k in range(X.shape[1]):
            c = np.floor((X[:, k] - lo[k]) / side).astype(np.int64)
            ok = (c >= margin) & (c < span[k] - margin)
            code = c if code is None else code * span[k] + c
            inside = ok if inside is None else inside & ok
        return code, inside

    @staticmethod
    def _holds(occupied: np.ndarray, code: np.ndarray, ascending: bool = False) -> np.ndarray:
        """Whether the cubes ``code`` are occupied (``ascending``: the codes are sorted already)."""
        if occupied.dtype == bool:
            return occupied[code]
        if ascending:
            return occupied[np.minimum(np.searchsorted(occupied, code), occupied.size - 1)] == code
        order = np.argsort(code, kind="stable")  # sorted needles: a merge, not random probes
        out = np.empty(code.size, bool)
        out[order] = _Cubes._holds(occupied, code[order], True)
        return out

    def near(self, Q: np.ndarray) -> np.ndarray:
        """(len(Q),) bool: certified within ``bound`` of ``P``."""
        out = np.zeros(Q.shape[0], bool)
        if self.lo is None or Q.shape[0] == 0:
            return out
        s1, span1, occ1 = self._grid(0)
        code, inside = self._cells(Q, self.lo, s1, span1)
        out[inside] = self._holds(occ1, code[inside])
        rest = np.flatnonzero(~out)
        if rest.size:
            s2, span2, occ2 = self._grid(1)
            code, inside = self._cells(Q[rest], self.lo, s2, span2, margin=1)  # outer cells are 3 cubes from P
            rest, code = rest[inside], code[inside]
            if occ2.dtype != bool:  # sorted once: every offset keeps the order (and so do subsets)
                order = np.argsort(code, kind="stable")
                rest, code = rest[order], code[order]
            found = np.zeros(rest.size, bool)
            for off in (_OFFSETS[:, 0] * span2[1] + _OFFSETS[:, 1]) * span2[2] + _OFFSETS[:, 2]:
                todo = np.flatnonzero(~found)
                if todo.size == 0:
                    break
                found[todo] = self._holds(occ2, code[todo] + off, ascending=True)
            out[rest] = found
        return out


#: Grids of up to this many cubes are dense boolean arrays (32 MB); larger ones sorted codes.
_DENSE_CUBES = 1 << 25
#: The 3x3x3 block around a cube, its own cube first.
_OFFSETS = np.array(sorted(((i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)),
                           key=lambda o: abs(o[0]) + abs(o[1]) + abs(o[2])), np.int64)


def _members_bound(P: np.ndarray, groups: "_Groups", ub_reps: np.ndarray) -> np.ndarray:
    """Upper bound of a 1-Lipschitz distance at every member: its representative's bound plus the gap."""
    m = groups.members
    group, rep = groups.member_rep
    x, y, z = _columns(P)  # scalar gathers (2.5x faster than rows; the arithmetic of _dot of the gap)
    dx, dy, dz = x[m] - x[rep], y[m] - y[rep], z[m] - z[rep]
    return ub_reps[group] + np.sqrt(dx * dx + dy * dy + dz * dz)


class _InterpolateToO:
    """Distances from the advected vertices to ``o`` (exact maximum), representatives first.

    A member of a group is measured only when its representative's distance
    plus their gap could beat the maximum (distances to a surface are
    1-Lipschitz).
    """

    def __init__(self, so: Surface, ends, run: _Running) -> None:
        self.so, self.ends, self.run = so, ends, run
        self.ub_reps: list[np.ndarray] = []

    def _certified(self, X: np.ndarray) -> np.ndarray:
        """(len(X),) bool: certified within the run's floor of ``o``'s vertices (all False without a floor)."""
        if self.run.floor is None:
            return np.zeros(X.shape[0], bool)
        return self.so.cubes(self.run.floor).near(X)

    def representatives(self) -> None:
        R = np.concatenate([P[g.reps] for P, g in self.ends])
        probe = np.zeros(R.shape[0], bool)
        probe[::PROBE] = True  # a thin probe first: far nodes are rejected without the bulk
        ub = np.empty(R.shape[0])
        near = self._certified(R)
        ub[near] = self.run.floor if near.any() else 0.0
        self.run.skip(ub[near])
        for part in (probe & ~near, ~probe & ~near):
            ub[part] = self.so.feed_max(R[part], self.run)
        start = 0
        for _P, g in self.ends:
            self.ub_reps.append(ub[start:start + g.reps.shape[0]])
            start += g.reps.shape[0]

    def members(self) -> None:
        pieces = []
        for (P, g), ub_reps in zip(self.ends, self.ub_reps):
            if g.members.size:
                ub = _members_bound(P, g, ub_reps)
                live = ub > self.run.threshold
                self.run.skip(ub[~live])
                X = P[g.members[live]]
                near = self._certified(X)
                if near.any():
                    self.run.skip(np.full(1, self.run.floor))
                pieces.append(X[~near])
        if pieces:
            self.so.feed_max(np.concatenate(pieces), self.run)


class _OToInterpolate:
    """Distances from ``o``'s vertices to the nearer advected end (exact maximum), largest bound first.

    Upper bounds first: the distance to the nearest advected representative
    (a point of the advected mesh), carried to the members of ``o``'s groups
    by the Lipschitz bound. Points whose bound could beat the maximum get the
    exact treatment of :class:`_Union`, in chunks, largest bound first.
    """

    def __init__(self, so: Surface, groups: _Groups, ends, sf: Surface, sl: Surface, run: _Running,
                 motion: Motion) -> None:
        (Pf, gf), (Pl, gl) = ends
        self.motion = motion
        self.P = np.concatenate([Pf, Pl])
        self.Q = so.vertices
        if run.floor is not None:  # certifying: the vertices near an advected vertex need no bound
            idx = np.flatnonzero(self._beyond(self.Q, run.floor, run))
            ub = np.full(idx.size, np.inf)  # the chunks bound them (nearest advected vertices)
        else:
            reps = np.concatenate([gf.reps, gl.reps + Pf.shape[0]])
            ub_reps = np.asarray(cKDTree(self.P[reps]).query(self.Q[groups.reps], k=1, workers=WORKERS)[0])
            idx = np.concatenate([groups.reps, groups.members])
            ub = np.concatenate([ub_reps, _members_bound(self.Q, groups, ub_reps)]) if groups.members.size else ub_reps
            keep = ub > run.threshold
            run.skip(ub[~keep])
            idx, ub = idx[keep], ub[keep]
            if run.value > 0 and idx.size:  # within the maximum found so far of an advected vertex: cannot raise it
                far = self._beyond(self.Q[idx], run.value, run)
                idx, ub = idx[far], ub[far]
        order = np.argsort(-ub, kind="stable")
        self.idx, self.ub, self.pos = idx[order], ub[order], 0
        self.run, self.sf, self.sl = run, sf, sl
        self._tree: cKDTree | None = None
        self._mesh: _Union | None = None

    def _beyond(self, Q: np.ndarray, level: float, run: _Running) -> np.ndarray:
        """(len(Q),) bool: not certified within ``level`` of an advected vertex (:class:`_Cubes`).

        The certified ones are left unmeasured: ``run`` records ``level`` as their bound.
        """
        near = _Cubes(self.P, level).near(Q)
        if near.any():
            run.skip(np.full(1, level))
        return ~near

    def resolve(self, limit: int | None = None) -> None:
        """Resolve the next chunks (at most ``limit`` points; all when ``None``)."""
        stop = self.idx.size if limit is None else min(self.idx.size, self.pos + limit)
        while self.pos < stop:
            ci, cu = self.idx[self.pos:self.pos + _CHUNK], self.ub[self.pos:self.pos + _CHUNK]
            self.pos += _CHUNK
            live = cu > self.run.threshold
            self.run.skip(cu[~live])
            if not live.any():
                self.pos = self.idx.size  # sorted by bound: nothing further can beat the maximum
                return
            self._chunk(self.Q[ci[live]], cu[live])

    def _chunk(self, Qs: np.ndarray, ub: np.ndarray) -> None:
        run = self.run
        if self._tree is None:
            self._tree = cKDTree(self.P, leafsize=_LEAF, balanced_tree=False, compact_nodes=False)
            if not (self.sf.is_cloud or self.sl.is_cloud):
                self._mesh = _Union(self.P, self.sf, self.sl, self.motion)
        tree, mesh = self._tree, self._mesh
        k = 1 if mesh is None else min(UB_VERTICES, self.P.shape[0])
        dv, near = tree.query(Qs, k=k, workers=WORKERS)
        dv, near = np.asarray(dv).reshape(-1, k), np.asarray(near).reshape(-1, k)
        if mesh is None:  # clouds: the nearest point is the distance
            run.add(dv[:, 0])
            return
        ub = np.minimum(ub, dv[:, 0])
        live = ub > run.threshold
        run.skip(ub[~live])
        open_ = np.flatnonzero(live)
        if open_.size == 0:
            return
        Qs, ub = Qs[open_], np.minimum(ub[open_], mesh.ring_distances(Qs[open_], near[open_]))
        live = ub > run.threshold
        run.skip(ub[~live])
        todo = np.flatnonzero(live)
        todo = todo[np.argsort(-ub[todo], kind="stable")]
        pos, size = 0, _FIRST_BATCH  # small batches first: the maximum rises before the bulk is resolved
        while pos < todo.size:
            batch = todo[pos:pos + size]
            live = ub[batch] > run.threshold
            if not live.any():  # sorted by bound: nothing further can beat the maximum
                run.skip(ub[todo[pos:]])
                break
            run.skip(ub[batch[~live]])
            pos, size = pos + size, min(2 * size, _BATCH)
            run.add(mesh.exact(Qs[batch[live]], ub[batch[live]], tree))


class _Union:
    """The two advected end meshes as one mesh (vertices ``P``), with the triangles around every vertex.

    Triangles are *short* (longest edge at most ``reach`` at this ``t``) or
    *long* (listed, few: torn apart by the motion). A point of a short
    triangle is within ``rho = reach / sqrt(3)`` of one of its corners.
    """

    def __init__(self, P: np.ndarray, sf: Surface, sl: Surface, motion: Motion) -> None:
        nf, tf = sf.vertices.shape[0], sf.triangles.shape[0]
        self.P = P
        # both ends' triangles as three corner columns (from each node's cached Surface.corners)
        self.corners = tuple(np.concatenate([cf, cl + nf]) for cf, cl in zip(sf.corners, sl.corners))
        ip_f, tr_f = sf.rings
        ip_l, tr_l = sl.rings
        self.indptr = np.concatenate([ip_f[:-1], ip_l + ip_f[-1]])
        self.ring = np.concatenate([tr_f, tr_l + tf])
        if motion.reach is not None and motion.long_f is not None and motion.long_l is not None:
            reach = float(motion.reach)
            self.long = np.concatenate([motion.long_f, motion.long_l + tf]).astype(np.int64)
        else:  # measured at this t
            edges = _longest_edges(P, self.corners)
            reach = LONG_EDGES * float(np.median(edges)) if edges.size else 0.0
            self.long = np.flatnonzero(edges > reach)
        self.rho = reach / math.sqrt(3.0) * (1.0 + 1e-9) + 1e-12
        if self.long.size:
            a, b, c = (P[col[self.long]] for col in self.corners)
            self.long_centre = (a + b + c) / 3.0
            self.long_radius = np.sqrt(np.maximum(np.maximum(_dot(a - self.long_centre, a - self.long_centre),
                                                             _dot(b - self.long_centre, b - self.long_centre)),
                                                  _dot(c - self.long_centre, c - self.long_centre)))

    def ring_distances(self, Q: np.ndarray, near: np.ndarray) -> np.ndarray:
        """Exact distance from ``Q[i]`` to the triangles around vertices ``near[i]`` (an upper bound)."""
        k = near.shape[1]
        owner, tris = _gather(self.indptr, self.ring, near.ravel())
        owner //= k
        d = _point_triangle_distances(Q[owner], self.P, [c[tris] for c in self.corners])
        return _segment_min(owner, d, Q.shape[0])

    def exact(self, Q: np.ndarray, ub: np.ndarray, tree: cKDTree) -> np.ndarray:
        """Exact distance from every point of ``Q`` to the triangles, given upper bounds ``ub``.

        A short triangle closer than ``ub`` has a point within ``ub`` of ``q``,
        and that point is within :attr:`rho` of one of its corners: the
        triangles around the vertices within ``ub + rho`` hold every short
        candidate. Long triangles are all candidates (bounding spheres first).
        """
        near = tree.query_ball_point(Q, ub + self.rho)
        count = np.fromiter((len(x) for x in near), np.int64, Q.shape[0])
        verts = np.fromiter((i for x in near for i in x), np.int64, int(count.sum()))
        vowner = np.repeat(np.arange(Q.shape[0]), count)
        owner_v, tris = _gather(self.indptr, self.ring, verts)
        owner = vowner[owner_v]
        for s in range(0, self.long.size, 1024):  # long triangles whose bounding sphere is within ub
            c, r = self.long_centre[s:s + 1024], self.long_radius[s:s + 1024]
            diff = Q[:, None, :] - c[None, :, :]
            gap = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff)) - r[None, :]
            lo, li = np.nonzero(gap <= ub[:, None])
            owner = np.concatenate([owner, lo])
            tris = np.concatenate([tris, self.long[s + li]])
        nt = self.corners[0].shape[0]
        key = _unique(owner.astype(np.int64) * nt + tris)
        owner, tris = key // nt, key % nt
        d = _point_triangle_distances(Q[owner], self.P, [c[tris] for c in self.corners])
        return np.minimum(_segment_min(owner, d, Q.shape[0]), ub)


def _gather(indptr: np.ndarray, items: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """CSR rows ``rows`` flattened: (owner position, item) pairs."""
    start, stop = indptr[rows], indptr[rows + 1]
    count = stop - start
    owner = np.repeat(np.arange(rows.shape[0]), count)
    offs = _ranks(count)
    return owner, items[np.repeat(start, count) + offs]


def _stable_order(keys: np.ndarray, n: int) -> np.ndarray:
    """``np.argsort(keys, kind="stable")`` of integer keys in ``0..n-1``, by scipy's counting sort from
    coordinates to CSR (every column once, so nothing is merged): 2.4x faster at 475k keys."""
    return sparse.csr_matrix((np.ones(keys.size, np.int8), (keys, np.arange(keys.size))),
                             shape=(n, keys.size)).indices


def _ranks(count: np.ndarray) -> np.ndarray:
    """Position of every item within its row, rows of ``count`` items laid end to end: 0..count[r]-1 each."""
    return np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count)


def _segment_min(owner: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """Minimum of ``values`` per ``owner`` (sorted ascending) in ``0..n-1``; ``inf`` where there is none."""
    out = np.full(n, np.inf)
    if owner.size:
        starts = np.flatnonzero(np.r_[True, owner[1:] != owner[:-1]])
        out[owner[starts]] = np.minimum.reduceat(values, starts)
    return out
