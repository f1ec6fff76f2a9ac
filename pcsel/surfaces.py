"""Analytic and higher-order surfaces as levels, and the surface protocol.

A level of :func:`pcsel.select` may be, besides a point cloud or a
``(vertices, triangles)`` mesh, one of these surfaces or a list of them (its
components):

- :class:`Parametric` -- ``f(u, v)`` over a rectangle of parameters;
- :class:`Implicit` -- the set ``F(x) = level`` inside a box;
- :class:`BezierPatch` -- a tensor-product Bézier patch of any degree (a
  :class:`Parametric` on ``[0, 1]^2``);
- :class:`BezierTriangle` -- a triangular Bézier patch of any degree;
- any object of your own with an ``area`` (a number) and a
  ``sample(n, seed) -> (n, 3)`` method (the *surface protocol*), optionally
  ``tessellate() -> (vertices, triangles)``.

Each one offers ``area`` (Gauss-Legendre quadrature of ``|f_u x f_v|`` for the
mapped surfaces, derivatives exact for Bézier patches and by central
differences otherwise; the tessellation's area for :class:`Implicit`),
``sample(n, seed)`` (Poisson-disk by area: ``5 n`` points uniform by area on
the tessellation, put on the exact surface -- through the parameters, or by a
Newton step along ``grad F`` -- then Yuksel's sample elimination, as pcsel's
sampling does for meshes) and ``tessellate(resolution)`` (a welded triangle
mesh: seams and poles of a closed parametric surface are merged).

At the boundary of a run (:func:`pcsel.inputs.resolve_input`) every surface
becomes numpy (:func:`level_parts`), so nothing but arrays crosses processes:

- a surface with ``tessellate()`` is its tessellation, one component, with its
  own ``area`` (quadrature, not the tessellation's); an :class:`Implicit`
  is its marching-cubes mesh split into connected components (areas from the
  mesh). Sampling, matching, the surface deviation, the report and the viewer
  then use that mesh;
- a surface with only ``area`` and ``sample`` is a point cloud of
  ``CLOUD_POINTS * area / largest area`` points (at least
  :data:`~pcsel.sampling.MIN_POINTS`; the largest such surface of the input
  gets :data:`CLOUD_POINTS`) drawn with ``sample(n, seed)``, carrying its
  ``area`` (for the interpolation parameter); the surface deviation treats it
  as a cloud (point-to-point). ``closest(points)`` is not used: the deviation
  needs triangles, give ``tessellate()``.

A user function cannot be hashed reliably, so the cache fingerprints a
surface by what it becomes: the tessellated (or sampled) arrays and the area.
Changing ``f`` without changing its tessellation reuses the cached results.
"""

from __future__ import annotations

import math
from functools import cached_property

import numpy as np

from .errors import InputError, ParameterError, check_int

__all__ = ["Surface", "Parametric", "Implicit", "BezierPatch", "BezierTriangle", "CLOUD_POINTS",
           "is_surface", "level_parts", "open3d_arrays", "is_open3d"]

#: Points drawn from the largest sample-only surface of an input (see the module docstring).
CLOUD_POINTS = 8192

#: Candidate points per sample before Poisson-disk elimination (as pcsel's mesh sampling).
INIT_FACTOR = 5


def _rel_step(span: float) -> float:
    """Central-difference step: ~cbrt(machine epsilon) of the parameter span."""
    return 6e-6 * span


def _gauss(panels: int, order: int, a: float, b: float) -> tuple[np.ndarray, np.ndarray]:
    """Nodes and weights of composite Gauss-Legendre quadrature on [a, b]."""
    x, w = np.polynomial.legendre.leggauss(order)
    h = (b - a) / panels
    starts = a + h * np.arange(panels)
    nodes = (starts[:, None] + h * (x[None, :] + 1.0) / 2.0).ravel()
    weights = np.tile(w * h / 2.0, panels)
    return nodes, weights


def _cross_norm(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.cross(a, b), axis=-1)


def _tri_areas(p: np.ndarray, t: np.ndarray) -> np.ndarray:
    return 0.5 * _cross_norm(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]])


def weld(points: np.ndarray, triangles: np.ndarray, tol: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Merge vertices closer than ``tol`` (default 1e-9 of the extent), drop collapsed triangles.

    Seams (``u = u0`` and ``u = u1`` of a closed surface) and poles (a row of
    parameters mapped to one point) become shared vertices, so the mesh is
    closed where the surface is.
    """
    from scipy import sparse
    from scipy.sparse import csgraph
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=np.float64)
    triangles = np.asarray(triangles, dtype=np.int64)
    if points.shape[0] == 0:
        return points.reshape(0, 3), triangles.reshape(0, 3)
    if tol is None:
        ext = float(np.ptp(points, axis=0).max()) if points.shape[0] else 0.0
        tol = 1e-9 * max(ext, 1e-300)
    pairs = cKDTree(points).query_pairs(tol, output_type="ndarray")
    n = points.shape[0]
    if pairs.shape[0]:
        g = sparse.coo_matrix((np.ones(pairs.shape[0]), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
        _, label = csgraph.connected_components(g, directed=False)
    else:
        label = np.arange(n)
    # the first vertex of every group represents it (in the order of the points)
    first = np.full(label.max() + 1, n, np.int64)
    np.minimum.at(first, label, np.arange(n))
    tri = label[triangles]
    keep = (tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])
    tri = tri[keep]
    used = np.unique(tri)
    remap = np.full(label.max() + 1, -1, np.int64)
    remap[used] = np.arange(used.size)
    return points[first[used]], remap[tri]


def _poisson(vertices: np.ndarray, triangles: np.ndarray, candidates: np.ndarray, n: int, seed: int) -> np.ndarray:
    """Yuksel's sample elimination of ``candidates`` down to ``n`` points (Open3D, on this mesh's area)."""
    import open3d as o3d

    from .sampling import _SAMPLING_LOCK

    if candidates.shape[0] <= n:
        return np.array(candidates, dtype=np.float64)
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.ascontiguousarray(vertices, np.float64)),
                                     o3d.utility.Vector3iVector(np.ascontiguousarray(triangles, np.int32)))
    pcl = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(candidates, np.float64)))
    with _SAMPLING_LOCK:
        o3d.utility.random.seed(int(seed))
        out = mesh.sample_points_poisson_disk(int(n), pcl=pcl)
    return np.asarray(out.points, dtype=np.float64)


def _uniform_on_triangles(rng: np.random.Generator, weights: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    """``count`` triangles chosen with probability ~ ``weights`` and uniform barycentric coordinates (count, 3)."""
    p = weights / weights.sum()
    tri = rng.choice(weights.shape[0], size=count, p=p)
    r1, r2 = rng.random(count), rng.random(count)
    s = np.sqrt(r1)
    bary = np.stack([1.0 - s, s * (1.0 - r2), s * r2], axis=1)
    return tri, bary


def _check_n(n, func: str) -> int:
    return check_int("n", n, func)


class Surface:
    """Base of pcsel's analytic surfaces: ``area``, ``sample``, ``tessellate``.

    Subclasses set :attr:`resolution` (the default of :meth:`tessellate`).
    """

    resolution: int | tuple = 64

    @property
    def area(self) -> float:  # pragma: no cover - abstract
        raise NotImplementedError

    def sample(self, n: int, seed: int = 0) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def tessellate(self, resolution=None) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - abstract
        raise NotImplementedError

    def to_open3d(self, resolution=None):
        """The tessellation as an ``open3d.geometry.TriangleMesh``."""
        import open3d as o3d

        v, t = self.tessellate(resolution)
        return o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.ascontiguousarray(v, np.float64)),
                                         o3d.utility.Vector3iVector(np.ascontiguousarray(t, np.int32)))


class _Mapped(Surface):
    """A surface mapped from a 2-D parameter domain: ``_eval``, ``_partials``, ``_domain``, ``_nodes``."""

    def _eval(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def _partials(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover
        raise NotImplementedError

    def _domain(self, resolution) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - abstract
        """Parameter-space mesh: (P, 2) parameters and (T, 3) triangles, oriented like f_u x f_v."""
        raise NotImplementedError

    def _nodes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover - abstract
        """Quadrature nodes u, v and weights (the domain's measure, Jacobians included)."""
        raise NotImplementedError

    def points(self, u, v) -> np.ndarray:
        """The surface at parameters ``u``, ``v`` (broadcast), shape ``(..., 3)``."""
        u, v = np.broadcast_arrays(np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64))
        return self._eval(u, v)

    @cached_property
    def area(self) -> float:
        """Surface area: composite Gauss-Legendre quadrature of ``|f_u x f_v|``."""
        u, v, w = self._nodes()
        fu, fv = self._partials(u, v)
        dens = _cross_norm(fu, fv)
        if not np.isfinite(dens).all():
            raise InputError(f"{self!r}: the surface or its derivatives are NaN/inf at a quadrature node.")
        return float((w * dens).sum())

    def _mesh(self, resolution):
        uv, tri = self._domain(self.resolution if resolution is None else resolution)
        pts = self._eval(uv[:, 0], uv[:, 1])
        return uv, tri, pts

    def tessellate(self, resolution=None) -> tuple[np.ndarray, np.ndarray]:
        """Triangle mesh of the surface: (V, 3) float64 vertices, (T, 3) int64 triangles (welded).

        ``resolution``: cells per parameter direction (an int, or ``(nu, nv)``
        for a rectangle); default :attr:`resolution`.
        """
        _, tri, pts = self._mesh(resolution)
        if not np.isfinite(pts).all():
            raise InputError(f"{self!r}: the surface is NaN/inf at some parameters of its tessellation.")
        return weld(pts, tri)

    def sample(self, n: int, seed: int = 0) -> np.ndarray:
        """``n`` Poisson-disk points on the exact surface (bit-identical for the same ``seed``).

        ``5 n`` candidates uniform by area on the tessellation's triangles are
        mapped through their parameters onto the surface, then eliminated down
        to ``n`` (Yuksel 2015, Open3D).
        """
        n = _check_n(n, f"{type(self).__name__}.sample")
        uv, tri, pts = self._mesh(None)
        w = _tri_areas(pts, tri)
        if not np.isfinite(w).all() or w.sum() <= 0:
            raise InputError(f"{self!r}: its tessellation has no area to sample.")
        rng = np.random.default_rng(int(seed))
        t, bary = _uniform_on_triangles(rng, w, INIT_FACTOR * n)
        par = np.einsum("nk,nkd->nd", bary, uv[tri[t]])
        cand = self._eval(par[:, 0], par[:, 1])
        wv, wt = weld(pts, tri)
        return _poisson(wv, wt, cand, n, seed)


def _as_points(out, shape: tuple, who: str) -> np.ndarray:
    """A user function's result as (..., 3) float64: an array (..., 3) or a tuple (x, y, z) of arrays."""
    if isinstance(out, (tuple, list)) and len(out) == 3:
        arr = np.stack([np.broadcast_to(np.asarray(c, dtype=np.float64), shape) for c in out], axis=-1)
    else:
        arr = np.asarray(out, dtype=np.float64)
    if arr.shape != shape + (3,):
        raise ParameterError(f"{who} must map parameter arrays of shape {shape} to points of shape "
                             f"{shape + (3,)} (or a tuple (x, y, z)); got shape {arr.shape}.")
    return arr


class Parametric(_Mapped):
    """A parametric surface ``f(u, v)`` over ``[u0, u1] x [v0, v1]``.

    Parameters
    ----------
    f : callable (u, v) -> (..., 3)
        Vectorised: ``u``, ``v`` are float64 arrays of one shape; returns the
        points as an array of that shape + ``(3,)`` or a tuple ``(x, y, z)``.
    u, v : (lo, hi)
        The parameter rectangle.
    resolution : int or (int, int)
        Cells per parameter direction of :meth:`tessellate` (also the
        candidates' mesh of :meth:`sample`). Default 64.
    quadrature : (panels, order)
        Composite Gauss-Legendre per direction for :attr:`area`. Default
        ``(16, 8)``: 128 x 128 nodes, relative error ~1e-10 on smooth surfaces.

    Notes
    -----
    Derivatives are central differences with a step of ``6e-6`` of the
    parameter span (nodes of the quadrature are never that close to the
    boundary, so ``f`` is only evaluated inside the rectangle).
    """

    def __init__(self, f, u=(0.0, 1.0), v=(0.0, 1.0), *, resolution=64, quadrature=(16, 8)):
        if not callable(f):
            raise ParameterError(f"The 'f' parameter of Parametric must be a function (u, v) -> points. Got {f!r} instead.")
        self.f = f
        self.u = self._range(u, "u")
        self.v = self._range(v, "v")
        self.resolution = _resolution(resolution, "Parametric")
        panels, order = quadrature
        self.quadrature = (check_int("quadrature", panels, "Parametric"), check_int("quadrature", order, "Parametric"))

    @staticmethod
    def _range(r, name):
        try:
            a, b = (float(x) for x in r)
        except (TypeError, ValueError):
            raise ParameterError(f"The '{name}' parameter of Parametric must be (lo, hi). Got {r!r} instead.") from None
        if not (math.isfinite(a) and math.isfinite(b) and a < b):
            raise ParameterError(f"The '{name}' parameter of Parametric must be finite lo < hi. Got {r!r} instead.")
        return (a, b)

    def __repr__(self) -> str:
        name = getattr(self.f, "__name__", type(self.f).__name__)
        return f"{type(self).__name__}({name}, u={self.u}, v={self.v})"

    def _eval(self, u, v):
        return _as_points(self.f(u, v), np.shape(u), f"{self!r}: f")

    def _partials(self, u, v):
        hu, hv = _rel_step(self.u[1] - self.u[0]), _rel_step(self.v[1] - self.v[0])
        fu = (self._eval(u + hu, v) - self._eval(u - hu, v)) / (2 * hu)
        fv = (self._eval(u, v + hv) - self._eval(u, v - hv)) / (2 * hv)
        return fu, fv

    def _nodes(self):
        panels, order = self.quadrature
        u, wu = _gauss(panels, order, *self.u)
        v, wv = _gauss(panels, order, *self.v)
        U, V = np.meshgrid(u, v, indexing="ij")
        return U.ravel(), V.ravel(), np.outer(wu, wv).ravel()

    def _domain(self, resolution):
        nu, nv = _resolution(resolution, type(self).__name__)
        uu = np.linspace(*self.u, nu + 1)
        vv = np.linspace(*self.v, nv + 1)
        U, V = np.meshgrid(uu, vv, indexing="ij")
        uv = np.stack([U.ravel(), V.ravel()], axis=1)
        i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
        a = (i * (nv + 1) + j).ravel()
        b, c, d = a + (nv + 1), a + (nv + 2), a + 1  # (i+1, j), (i+1, j+1), (i, j+1)
        tri = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
        return uv, tri


def _resolution(res, who: str) -> tuple[int, int]:
    if isinstance(res, (tuple, list)):
        if len(res) != 2:
            raise ParameterError(f"The 'resolution' parameter of {who} must be an integer or (nu, nv). Got {res!r} instead.")
        return (check_int("resolution", res[0], who), check_int("resolution", res[1], who))
    r = check_int("resolution", res, who)
    return (r, r)


def _bernstein(deg: int, t: np.ndarray) -> np.ndarray:
    """Bernstein basis of degree ``deg`` at ``t``: shape t.shape + (deg + 1,)."""
    t = np.asarray(t, dtype=np.float64)[..., None]
    k = np.arange(deg + 1)
    binom = np.array([math.comb(deg, int(i)) for i in k], dtype=np.float64)
    return binom * t ** k * (1.0 - t) ** (deg - k)


class BezierPatch(Parametric):
    """A tensor-product Bézier patch of degree (m, n): a :class:`Parametric` on ``[0, 1]^2``.

    ``f(u, v) = sum_ij B_i^m(u) B_j^n(v) P_ij`` with ``control_grid[i, j] = P_ij``,
    shape ``(m + 1, n + 1, 3)``, ``m, n >= 1``. Derivatives are exact (the
    derivative control nets), not differences.
    """

    def __init__(self, control_grid, *, resolution=32, quadrature=(8, 8)):
        grid = np.asarray(control_grid, dtype=np.float64)
        if grid.ndim != 3 or grid.shape[2] != 3 or grid.shape[0] < 2 or grid.shape[1] < 2:
            raise ParameterError(f"The 'control_grid' parameter of BezierPatch must be an (m+1, n+1, 3) array with "
                                 f"m, n >= 1. Got shape {grid.shape} instead.")
        if not np.isfinite(grid).all():
            raise ParameterError("The 'control_grid' parameter of BezierPatch must hold finite numbers.")
        self.control_grid = grid
        super().__init__(self._bezier, (0.0, 1.0), (0.0, 1.0), resolution=resolution, quadrature=quadrature)

    @property
    def degree(self) -> tuple[int, int]:
        return (self.control_grid.shape[0] - 1, self.control_grid.shape[1] - 1)

    def __repr__(self) -> str:
        return f"BezierPatch(degree={self.degree})"

    @staticmethod
    def _net(grid, u, v):
        m, n = grid.shape[0] - 1, grid.shape[1] - 1
        return np.einsum("...i,...j,ijd->...d", _bernstein(m, u), _bernstein(n, v), grid)

    def _bezier(self, u, v):
        return self._net(self.control_grid, u, v)

    def _partials(self, u, v):
        g = self.control_grid
        m, n = self.degree
        fu = m * self._net(g[1:] - g[:-1], u, v)
        fv = n * self._net(g[:, 1:] - g[:, :-1], u, v)
        return fu, fv


class BezierTriangle(_Mapped):
    """A triangular Bézier patch of degree ``d``.

    ``f(u, v) = sum_{i+j+k=d} d!/(i! j! k!) u^i v^j w^k P_ijk`` on the
    triangle ``u, v >= 0, u + v <= 1`` (``w = 1 - u - v``).

    Parameters
    ----------
    control_points : ((d+1)(d+2)/2, 3) array, or dict {(i, j, k): point}
        In the order of :meth:`indices`: ``(i, j, d-i-j)`` for ``i = d..0``,
        ``j = d-i..0`` -- degree 1 is the corners at ``u = 1``, ``v = 1``,
        ``w = 1``.
    degree : int, optional
        Checked against the number of control points (inferred when omitted).
    resolution : int
        Subdivisions of each edge of the tessellation. Default 32.
    quadrature : (panels, order)
        Composite Gauss-Legendre on the square mapped onto the triangle
        (Duffy: ``u = s``, ``v = (1 - s) t``). Default ``(8, 8)``.
    """

    def __init__(self, control_points, degree: int | None = None, *, resolution=32, quadrature=(8, 8)):
        if isinstance(control_points, dict):
            d = degree if degree is not None else (max(sum(k) for k in control_points) if control_points else -1)
            d = check_int("degree", d, "BezierTriangle")
            try:
                pts = np.array([control_points[idx] for idx in self.indices(d)], dtype=np.float64)
            except KeyError as exc:
                raise ParameterError(f"The 'control_points' parameter of BezierTriangle has no point {exc.args[0]} "
                                     f"(degree {d} needs every (i, j, k) with i + j + k = {d}).") from None
        else:
            pts = np.asarray(control_points, dtype=np.float64)
            count = pts.shape[0] if pts.ndim == 2 else -1
            d = int(round((math.sqrt(8 * count + 1) - 3) / 2)) if count > 0 else -1
            if pts.ndim != 2 or pts.shape[1] != 3 or d < 1 or (d + 1) * (d + 2) // 2 != count:
                raise ParameterError(f"The 'control_points' parameter of BezierTriangle must be ((d+1)(d+2)/2, 3) for "
                                     f"a degree d >= 1 (3, 6, 10, ... points). Got shape {pts.shape} instead.")
            if degree is not None and check_int("degree", degree, "BezierTriangle") != d:
                raise ParameterError(f"The 'degree' parameter of BezierTriangle must match the {count} control points "
                                     f"(degree {d}). Got {degree!r} instead.")
        if not np.isfinite(pts).all():
            raise ParameterError("The 'control_points' parameter of BezierTriangle must hold finite numbers.")
        self.control_points = pts
        self.degree = d
        self.resolution = check_int("resolution", resolution, "BezierTriangle")
        panels, order = quadrature
        self.quadrature = (check_int("quadrature", panels, "BezierTriangle"),
                           check_int("quadrature", order, "BezierTriangle"))

    def __repr__(self) -> str:
        return f"BezierTriangle(degree={self.degree})"

    @staticmethod
    def indices(degree: int) -> list[tuple[int, int, int]]:
        """The order of the control points: ``(i, j, degree-i-j)``, ``i = degree..0``, ``j = degree-i..0``."""
        return [(i, j, degree - i - j) for i in range(degree, -1, -1) for j in range(degree - i, -1, -1)]

    @classmethod
    def _basis(cls, d: int, u, v) -> np.ndarray:
        """Bernstein basis on the triangle, shape u.shape + (len(indices(d)),)."""
        u = np.asarray(u, dtype=np.float64)[..., None]
        v = np.asarray(v, dtype=np.float64)[..., None]
        w = 1.0 - u - v
        idx = np.array(cls.indices(d))
        coef = np.array([math.factorial(d) / (math.factorial(i) * math.factorial(j) * math.factorial(k))
                         for i, j, k in idx])
        return coef * u ** idx[:, 0] * v ** idx[:, 1] * w ** idx[:, 2]

    def _eval(self, u, v):
        return self._basis(self.degree, u, v) @ self.control_points

    def _partials(self, u, v):
        d = self.degree
        pos = {ijk: n for n, ijk in enumerate(self.indices(d))}
        P = self.control_points
        low = self.indices(d - 1)
        du = np.array([P[pos[(i + 1, j, k)]] - P[pos[(i, j, k + 1)]] for i, j, k in low])
        dv = np.array([P[pos[(i, j + 1, k)]] - P[pos[(i, j, k + 1)]] for i, j, k in low])
        B = self._basis(d - 1, u, v)
        return d * (B @ du), d * (B @ dv)

    def _nodes(self):
        panels, order = self.quadrature
        s, ws = _gauss(panels, order, 0.0, 1.0)
        t, wt = _gauss(panels, order, 0.0, 1.0)
        S, T = np.meshgrid(s, t, indexing="ij")
        W = np.outer(ws, wt) * (1.0 - S)  # Duffy's Jacobian
        return S.ravel(), ((1.0 - S) * T).ravel(), W.ravel()

    def _domain(self, resolution):
        N = check_int("resolution", resolution, "BezierTriangle")
        ij = [(i, j) for i in range(N + 1) for j in range(N + 1 - i)]
        at = {p: n for n, p in enumerate(ij)}
        uv = np.array(ij, dtype=np.float64) / N
        tri = []
        for i, j in ij:
            if i + j < N:
                tri.append((at[(i, j)], at[(i + 1, j)], at[(i, j + 1)]))
            if i + j < N - 1:
                tri.append((at[(i + 1, j)], at[(i + 1, j + 1)], at[(i, j + 1)]))
        return uv, np.array(tri, dtype=np.int64)


class Implicit(Surface):
    """The surface ``F(x) = level`` inside a box, tessellated by marching cubes.

    Parameters
    ----------
    F : callable (N, 3) -> (N,)
        Vectorised scalar field (NaN/inf where undefined: masked, as for volumes).
    bounds : ((x0, x1), (y0, y1), (z0, z1)) or (lo (3,), hi (3,))
        The box the surface is looked for in (a surface crossing it is cut open there).
    level : float
        The value of ``F`` on the surface. Default 0.
    resolution : int
        Grid cells along the box's longest side (cubic cells). Default 64.
    project : int
        Newton steps ``x -= (F - level) grad F / |grad F|^2`` (central
        differences, each step at most half a cell) that put the tessellation's
        vertices and the samples onto the surface. Default 1; 0: the
        marching-cubes vertices as they are.

    Notes
    -----
    :attr:`area` is the tessellation's. In a run an implicit surface may be
    several components (the connected pieces of its tessellation).
    """

    def __init__(self, F, bounds, level: float = 0.0, *, resolution: int = 64, project: int = 1):
        if not callable(F):
            raise ParameterError(f"The 'F' parameter of Implicit must be a function (N, 3) -> (N,). Got {F!r} instead.")
        b = np.asarray(bounds, dtype=np.float64)
        if b.shape == (3, 2):
            b = b.T
        if b.shape != (2, 3) or not np.isfinite(b).all() or not (b[0] < b[1]).all():
            raise ParameterError(f"The 'bounds' parameter of Implicit must be ((x0, x1), (y0, y1), (z0, z1)) with "
                                 f"lo < hi. Got {bounds!r} instead.")
        self.F = F
        self.bounds = (tuple(b[0].tolist()), tuple(b[1].tolist()))
        lv = float(level)
        if not math.isfinite(lv):
            raise ParameterError(f"The 'level' parameter of Implicit must be a finite number. Got {level!r} instead.")
        self.level = lv
        self.resolution = check_int("resolution", resolution, "Implicit")
        self.project = check_int("project", project, "Implicit", minimum=0)

    def __repr__(self) -> str:
        name = getattr(self.F, "__name__", type(self.F).__name__)
        return f"Implicit({name}, bounds={self.bounds}, level={self.level:g})"

    def _cell(self, resolution) -> float:
        lo, hi = np.array(self.bounds)
        return float((hi - lo).max()) / resolution

    def _values(self, pts: np.ndarray) -> np.ndarray:
        out = np.empty(pts.shape[0])
        step = 1 << 20
        for s in range(0, pts.shape[0], step):
            got = np.asarray(self.F(pts[s:s + step]), dtype=np.float64).reshape(-1)
            if got.shape[0] != min(step, pts.shape[0] - s):
                raise ParameterError(f"{self!r}: F must map (N, 3) points to N values; got {got.shape[0]} values "
                                     f"for {min(step, pts.shape[0] - s)} points.")
            out[s:s + step] = got
        return out

    def volume(self, resolution=None):
        """``F`` sampled on the grid over :attr:`bounds`: a :class:`~pcsel.isosurface.Volume` (array axes x, y, z)."""
        from .isosurface import Volume

        res = self.resolution if resolution is None else check_int("resolution", resolution, "Implicit")
        h = self._cell(res)
        lo, hi = np.array(self.bounds)
        counts = [int(math.ceil((hi[k] - lo[k]) / h - 1e-9)) + 1 for k in range(3)]
        axes = [lo[k] + h * np.arange(counts[k]) for k in range(3)]
        X, Y, Z = np.meshgrid(*axes, indexing="ij")
        vals = self._values(np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)).reshape(X.shape)
        return Volume(vals, (h, h, h), tuple(lo.tolist()), "", repr(self))

    def _project(self, pts: np.ndarray, h: float) -> np.ndarray:
        """``project`` Newton steps onto ``F = level``, each at most half a cell."""
        x = np.array(pts, dtype=np.float64)
        d = 1e-4 * h
        eye = np.eye(3) * d
        for _ in range(self.project):
            f = self._values(x) - self.level
            g = np.stack([(self._values(x + eye[k]) - self._values(x - eye[k])) / (2 * d) for k in range(3)], axis=1)
            g2 = (g * g).sum(axis=1)
            with np.errstate(divide="ignore", invalid="ignore"):
                step = -(f / g2)[:, None] * g
            length = np.linalg.norm(step, axis=1)
            ok = np.isfinite(length) & (g2 > 0)
            scale = np.where(ok, np.minimum(1.0, 0.5 * h / np.maximum(length, 1e-300)), 0.0)
            x += np.where(ok[:, None], step * scale[:, None], 0.0)
        return x

    def tessellate(self, resolution=None) -> tuple[np.ndarray, np.ndarray]:
        """Marching-cubes mesh of ``F = level`` (VTK flying edges on :meth:`volume`), vertices projected
        (``project``): (V, 3) float64, (T, 3) int64; empty when the box holds no such surface."""
        from .isosurface import isosurface_mesh

        vol = self.volume(resolution)
        v, t = isosurface_mesh(vol, self.level)
        v = np.asarray(v, dtype=np.float64)
        if v.shape[0] and self.project:
            v = self._project(v, vol.cell_size)
        return v, np.asarray(t, dtype=np.int64)

    @cached_property
    def _tessellation(self):
        return self.tessellate()

    @property
    def area(self) -> float:
        """Area of the tessellation (at :attr:`resolution`)."""
        v, t = self._tessellation
        return float(_tri_areas(v, t).sum()) if t.shape[0] else 0.0

    def sample(self, n: int, seed: int = 0) -> np.ndarray:
        """``n`` Poisson-disk points: ``5 n`` uniform by area on the tessellation, projected
        (``project``), eliminated down to ``n``."""
        n = _check_n(n, "Implicit.sample")
        v, t = self._tessellation
        w = _tri_areas(v, t) if t.shape[0] else np.zeros(0)
        if w.sum() <= 0:
            raise InputError(f"{self!r}: no surface inside its bounds at resolution {self.resolution}.")
        rng = np.random.default_rng(int(seed))
        tri, bary = _uniform_on_triangles(rng, w, INIT_FACTOR * n)
        cand = np.einsum("nk,nkd->nd", bary, v[t[tri]])
        if self.project:
            cand = self._project(cand, self._cell(self.resolution))
        return _poisson(v, t, cand, n, seed)


# ----------------------------------------------------------------------------- at the input boundary

def is_open3d(obj) -> bool:
    """True for an Open3D geometry (legacy ``open3d.geometry`` or tensor ``open3d.t.geometry``)."""
    return type(obj).__module__.startswith("open3d")


def is_surface(obj) -> bool:
    """True for an object of the surface protocol (``area`` and a callable ``sample``), not an array.

    ``area`` is looked up without being computed (a property may run a user function: that
    happens later, where its failure can name the level).
    """
    if isinstance(obj, (np.ndarray, list, tuple, dict, str)) or not callable(getattr(type(obj), "sample", None)):
        return False
    if any("area" in vars(k) for k in type(obj).__mro__) or "area" in getattr(obj, "__dict__", {}):
        return True
    try:
        return hasattr(obj, "area")
    except Exception:  # noqa: BLE001 -- an area that fails to compute: still a surface, refused later
        return True


def open3d_arrays(geometry, where: str):
    """An Open3D geometry as numpy: a mesh ``(vertices float64, triangles int64)`` or a cloud (N, 3) float64.

    Legacy and tensor ``TriangleMesh`` / ``PointCloud`` (on any device: copied to
    the CPU); an ``o3d.core.Tensor`` or ``Vector3dVector`` is an array (a cloud, as
    numpy). Normals, colours and other attributes are not used. An empty geometry
    is an :class:`InputError` (Open3D's readers return one for a file they could not read).
    """
    import open3d as o3d

    kind = type(geometry).__name__
    if isinstance(geometry, o3d.geometry.TriangleMesh):
        v = np.asarray(geometry.vertices, dtype=np.float64)
        t = np.asarray(geometry.triangles, dtype=np.int64)
    elif isinstance(geometry, o3d.geometry.PointCloud):
        v, t = np.asarray(geometry.points, dtype=np.float64), None
    elif isinstance(geometry, o3d.t.geometry.TriangleMesh):
        g = geometry.cpu()
        v = g.vertex.positions.numpy().astype(np.float64) if "positions" in g.vertex else np.zeros((0, 3))
        t = g.triangle.indices.numpy().astype(np.int64) if "indices" in g.triangle else np.zeros((0, 3), np.int64)
        kind = "t.geometry.TriangleMesh"
    elif isinstance(geometry, o3d.t.geometry.PointCloud):
        g = geometry.cpu()
        v = g.point.positions.numpy().astype(np.float64) if "positions" in g.point else np.zeros((0, 3))
        t, kind = None, "t.geometry.PointCloud"
    elif isinstance(geometry, o3d.core.Tensor):  # an array: a cloud, checked as numpy clouds are
        return geometry.cpu().numpy()
    elif isinstance(geometry, o3d.utility.Vector3dVector):
        return np.asarray(geometry, dtype=np.float64)
    else:
        raise InputError(f"{where}: an Open3D {type(geometry).__name__} is not a level; give a TriangleMesh or "
                         f"PointCloud (open3d.geometry or open3d.t.geometry).")
    if v.shape[0] == 0:
        raise InputError(f"{where}: the Open3D {kind} is empty (no {'points' if t is None else 'vertices'}; "
                         f"did reading its file fail?).")
    if t is None:
        return np.ascontiguousarray(v.reshape(-1, 3))
    return np.ascontiguousarray(v.reshape(-1, 3)), np.ascontiguousarray(t.reshape(-1, 3))


def _sample_only(obj) -> bool:
    return not callable(getattr(obj, "tessellate", None))


def _area_of(obj, where: str) -> float:
    try:
        a = float(obj.area)
    except Exception as exc:  # noqa: BLE001 -- a user object: any failure is one line
        raise InputError(f"{where}: the surface's area failed ({type(exc).__name__}: {exc}).") from None
    if not math.isfinite(a) or a < 0:
        raise InputError(f"{where}: the surface's area must be a finite number >= 0; got {a!r}.")
    return a


def _user_call(where: str, what: str, fn, *args):
    try:
        return fn(*args)
    except InputError as exc:
        raise InputError(f"{where}: {exc}") from None
    except Exception as exc:  # noqa: BLE001 -- a user function: any failure is one line naming the level
        raise InputError(f"{where}: the surface's {what} failed ({type(exc).__name__}: {exc}).") from None


def _surface_part(obj, where: str, index: int, part: int, largest_cloud: float):
    """One surface object as a Component, or (for :class:`Implicit`) a (vertices, triangles) mesh."""
    from .components import Component, compact_vertices
    from .sampling import MIN_POINTS, component_seed, points_for_area

    if isinstance(obj, Implicit):
        v, t = _user_call(where, "tessellate()", lambda: obj._tessellation)
        return (v, t) if t.shape[0] else np.zeros((0, 3))
    area = _area_of(obj, where)
    if _sample_only(obj):
        n = points_for_area(area, largest_cloud, CLOUD_POINTS) if largest_cloud > 0 else MIN_POINTS
        seed = component_seed(0, "surface", index * 4096 + part)
        pts = _user_call(where, f"sample({n}, seed)", obj.sample, n, seed)
        pts = np.asarray(pts, dtype=np.float64) if not isinstance(pts, np.ndarray) else pts.astype(np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] == 0:
            raise InputError(f"{where}: the surface's sample({n}, seed) must return an (n, 3) array; got shape "
                             f"{pts.shape}.")
        if not np.isfinite(pts).all():
            raise InputError(f"{where}: the surface's sample({n}, seed) returned NaN/inf points.")
        return Component(np.ascontiguousarray(pts), np.zeros((0, 3), np.int32), area)
    got = _user_call(where, "tessellate()", obj.tessellate)
    try:
        v = np.asarray(got[0], dtype=np.float64)
        t = np.asarray(got[1])
    except (TypeError, ValueError, IndexError):
        raise InputError(f"{where}: the surface's tessellate() must return (vertices (V, 3), triangles (T, 3)).") from None
    if v.ndim != 2 or v.shape[1] != 3 or t.ndim != 2 or t.shape[1] != 3 or not np.issubdtype(t.dtype, np.integer):
        raise InputError(f"{where}: the surface's tessellate() must return (vertices (V, 3), triangles (T, 3) integers); "
                         f"got shapes {v.shape}, {t.shape}.")
    if t.shape[0] == 0:
        raise InputError(f"{where}: the surface's tessellate() has no triangles.")
    if not np.isfinite(v).all():
        raise InputError(f"{where}: the surface's tessellate() has NaN/inf vertices.")
    if t.min() < 0 or t.max() >= v.shape[0]:
        raise InputError(f"{where}: a triangle of the surface's tessellate() refers to vertex "
                         f"{int(t.max() if t.max() >= v.shape[0] else t.min())}, but it has {v.shape[0]} vertices.")
    return Component(compact_vertices(v), np.ascontiguousarray(t, dtype=np.int32), area)


def level_parts(source: list) -> tuple[list, list[str]]:
    """Every in-memory level with its Open3D geometries and surfaces as numpy (see the module docstring).

    Returns the levels (each as given when it holds neither; else the converted
    item, or a list of parts) and notes (surfaces with nothing inside their bounds).
    """
    def parts_of(item):
        return item if isinstance(item, list) and _ndim(item) != 2 else [item]

    def foreign(obj):
        return is_open3d(obj) or is_surface(obj)

    clouds = [_area_of(p, f"<level {i}>") for i, item in enumerate(source) for p in parts_of(item)
              if is_surface(p) and not isinstance(p, Implicit) and _sample_only(p)]
    largest = max(clouds, default=0.0)
    out, notes = [], []
    for i, item in enumerate(source):
        parts = parts_of(item)
        if not any(foreign(p) for p in parts):
            out.append(item)
            continue
        where = f"<level {i}>"
        got = []
        for k, p in enumerate(parts):
            if is_open3d(p):
                got.append(open3d_arrays(p, where))
            elif is_surface(p):
                conv = _surface_part(p, where, i, k, largest)
                if isinstance(conv, np.ndarray) and conv.shape[0] == 0:
                    notes.append(f"{where}: {p!r} has no surface inside its bounds: an empty part.")
                got.append(conv)
            else:
                got.append(p)
        out.append(got[0] if len(got) == 1 and not isinstance(item, list) else got)
    return out, notes


def _ndim(obj) -> int:
    try:
        return np.ndim(obj)
    except (TypeError, ValueError):
        return -1
