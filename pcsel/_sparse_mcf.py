"""Exact minimum cost flow on a sparse candidate graph, proven by dual certificate.

Private worker of :mod:`pcsel.transport`. The Euclidean transport problem
between two clouds of ``n`` and ``m`` points has ``n * m`` edges, but its
optimal plans use only edges between points that are close *after* the bulk
motion of the clouds is removed. The solver therefore

1. builds a candidate graph of ``O((n + m) * k)`` edges: the ``k`` nearest
   neighbours both ways, on the raw and on the mean-centred clouds; the
   ``k_guide`` nearest neighbours of every point moved as its cell moves in
   the exact plan of a ``factor`` times smaller coarsening (multiscale: the
   coarse problem is solved by this same function, recursively, and
   densely once it is too small to be guided itself); and the support of a
   north-west-corner plan along the clouds' principal axis (a feasible plan,
   so the sparse problem always has a solution);
2. solves the sparse problem exactly: an assignment problem (equal sizes,
   unit masses) of at least ``PRIMAL_DUAL_MIN`` points first by the
   primal-dual method of :mod:`pcsel._primal_dual`, started from the coarse
   plan's potentials, and its second round the same way, from the first
   round's matching; everything else, and every later round, by POT's
   network simplex (``emd_c_sparse``, warm-started from the previous round's
   potentials, which it needs: cold, the later rounds took 1.7 s each
   instead of 0.05-0.5 s at 10k points);
3. proves optimality over *all* ``n * m`` pairs: with the sparse duals
   ``u, v``, every reduced cost ``|a_i - b_j| - u_i - v_j`` must be
   ``>= -tol``, evaluated over k-d tree cells with triangle-inequality and
   supporting-hyperplane bounds (never the full matrix, see
   :class:`Certificate`). Violating pairs join the graph and the problem is
   solved again. The bound of every cell pair (its exact minimum where it
   was evaluated) is kept, and still bounds it after the potentials move,
   so each later scan evaluates only the cell pairs the move could have
   broken -- and is still a proof over all pairs.

Negative reduced costs on edges already *in* the graph are the network
simplex's own rounding (it priced those edges); they are accepted down to
``ROUND_REL`` of the problem's scale, and the returned ``gap`` is the proven
bound on the plan's distance to the optimum (weak duality,
:func:`duality_gap_bound`): ``eps * total mass`` plus the primal-dual
residual, ``eps`` the largest violation over all pairs.

Measurements and what was tried: ``benchmarks/README.md`` (solver history).
"""

from __future__ import annotations

import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

from . import _primal_dual

try:  # the sparse network simplex; public in POT >= 0.9.6 as ot.emd on COO input
    from ot.lp.emd_wrap import emd_c_sparse
except ImportError:  # pragma: no cover - older POT: transport.py uses dense only
    emd_c_sparse = None

__all__ = ["SparseSolution", "solve_sparse", "available", "guide_floor"]

#: Iteration cap of the network simplex (every result code is checked).
NUM_ITER_MAX = 10**9
#: Violating pairs added per row (and per column) after a failed certificate:
#: all of them while they are at most ``ADD_PER_LINE`` per violating row on
#: average, else the ``ADD_WORST_PER_LINE`` most negative of every row and of
#: every column. Measured at 10k x 10k gaussians (the first scan finds
#: violations in most rows): the worst 1 per line 3.94 s (7 rounds), 2 3.77 s,
#: 4 3.69 s, 8 3.79 s; sphere vs ellipsoid and pipeline sizes unchanged.
ADD_PER_LINE = 8
ADD_WORST_PER_LINE = 4
#: Relative tolerance of the certificate (times the clouds' extent plus the
#: largest potentials: the network simplex's own pricing tolerance scales so).
#: Pairs outside the graph below ``-REL_TOL * scale`` are added and re-solved.
REL_TOL = 1e-11
#: Pairs already in the graph were priced by the simplex: a reduced cost
#: down to ``-ROUND_REL * scale`` there is rounding of its potentials (seen:
#: -2.2e-10 at 20k points, scale ~8, i.e. 3e-11 relative). The resulting
#: optimality gap is bounded and reported (``SparseSolution.gap``).
ROUND_REL = 1e-9
#: Path lengths up to this times the clouds' extent count as zero (rounding)
#: in the primal-dual solve's choice of its next search limit.
TIGHT_REL = 1e-13
#: Assignment problems (equal sizes, unit masses) from this many points per
#: cloud are solved first by the primal-dual method of :mod:`pcsel._primal_dual`,
#: then warm by the network simplex. Measured (whole certified solve, process
#: CPU time, median of 3 sphere-vs-ellipsoid pairs, 2 shared cores): 2500
#: points 0.41 s either way, 3000 0.51 s against 0.53 s, 4096 0.83 s against
#: 0.85 s, 5000 1.03 s against 1.19 s, 6000 1.37 s against 1.62 s; 10k
#: (wall) 2.5 s against 3.5 s.
PRIMAL_DUAL_MIN = 3000
#: ... and its second round too, from the first round's matching where the
#: added edges leave it tight (the columns' duals lowered to their
#: c-transform: 35 % of the rows stay matched at 10k gaussians; lowering the
#: rows' instead keeps fewer and took twice as long). Measured at 10k x 10k
#: (wall): second round 0.98 s -> 0.55 s (gaussians), 0.57 s -> 0.28 s
#: (surfaces). The later rounds add few edges, and the network simplex's
#: basic duals then leave fewer violations than the primal-dual ones (all
#: rounds primal-dual: 9 rounds instead of 6, no faster).
PRIMAL_DUAL_ROUNDS = 2
#: The first primal-dual round stops with this fraction of the rows still
#: free: its last 1-2 % of augmentations took half its iterations (80 of 117
#: at 10k gaussians, each a search over nearly the whole graph), and the
#: second round, which completes the matching, has such a tail anyway. The
#: scan after the partial round adds pairs as usual; it cannot certify.
#: Measured (10k x 10k, 3 seeds): gaussians 2.98-3.28 s -> 2.82-2.94 s,
#: surfaces unchanged (2.0-2.1 s).
PRIMAL_DUAL_FIRST_FREE = 0.01
#: Points per cell (k-d tree leaf) of the pruned certificate: target cells
#: (``B``) of ``CELL_SIZE``, source cells (``A``) of ``SOURCE_CELL_SIZE``.
#: The exact evaluation runs one ``cdist`` block per source cell against the
#: target cells it cannot prove, so large source cells make few, large blocks
#: while small target cells keep the pruning fine. Measured (wall, 10k x 10k,
#: the five scans of a solve): 16/16 0.52 s, 64/16 0.34 s, 128/16 0.28 s,
#: 16/128 1.15 s; the whole solve 2.55 -> 2.27 s, and 6.07 -> 5.69 s CPU
#: summed over eight pipeline-sized problems (1200-6000 points).
CELL_SIZE = 16
SOURCE_CELL_SIZE = 128
#: The first scan (no kept bounds yet) also bounds every cell pair by a
#: supporting hyperplane of the norm (:meth:`Certificate._linear_bound`).
#: Measured at 10k x 10k gaussians: first scan 0.39 s -> 0.2 s (with the
#: violators' extraction made faster at the same time).
LINEAR_BOUND = True


@dataclass(frozen=True)
class SparseSolution:
    """Result of :func:`solve_sparse` (indices into ``A`` and ``B``)."""

    rows: np.ndarray
    cols: np.ndarray
    mass: np.ndarray
    edge_cost: np.ndarray
    u: np.ndarray
    v: np.ndarray
    certified: bool
    rounds: int
    n_edges: int
    worst_reduced_cost: float
    gap: float = float("inf")
    log: tuple = ()


def available() -> bool:
    """True when the installed POT has the sparse network simplex."""
    return emd_c_sparse is not None


def guide_floor(coarse: int, factor: int) -> int:
    """:func:`solve_sparse` follows a coarse plan (multiscale) when both clouds have more points."""
    return factor * coarse // 2


def _unique(x: np.ndarray) -> np.ndarray:
    """Sorted unique values of an integer array.

    ``np.sort`` plus a neighbour test: ``np.unique`` (hash based in NumPy 2)
    took ~40 % of a whole 4k-point solve here (profiled).
    """
    x = np.sort(x)
    if x.size == 0:
        return x
    keep = np.empty(x.size, dtype=bool)
    keep[0] = True
    np.not_equal(x[1:], x[:-1], out=keep[1:])
    return x[keep]


def _pair_cost(A: np.ndarray, B: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Euclidean length of the edges ``(rows, cols)``, computed as ``cdist`` does."""
    d = A[rows] - B[cols]
    return np.sqrt(np.einsum("ij,ij->i", d, d))


def _knn_edges(X: np.ndarray, Y: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Edges from each point of ``X`` to its ``k`` nearest points of ``Y``."""
    k = min(k, Y.shape[0])
    _, idx = cKDTree(Y).query(X, k=k, workers=2)
    idx = np.asarray(idx, dtype=np.int64).reshape(X.shape[0], k)
    return np.repeat(np.arange(X.shape[0], dtype=np.int64), k), idx.ravel()


def _north_west_edges(order_a: np.ndarray, order_b: np.ndarray,
                      a_units: np.ndarray, b_units: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Support of the north-west-corner plan of integer masses in the given orders.

    ``a_units``/``b_units`` are integer masses with equal sums; the plan moves
    mass in order, so its support (at most ``n + m - 1`` edges) is a feasible
    spanning set for the transport problem.
    """
    ca = np.cumsum(a_units[order_a])
    cb = np.cumsum(b_units[order_b])
    cuts = _unique(np.concatenate((ca, cb)))  # segment ends, last one is the total
    starts = np.concatenate(([0], cuts[:-1]))
    i = np.searchsorted(ca, starts, side="right")
    j = np.searchsorted(cb, starts, side="right")
    return order_a[i], order_b[j]


def _principal_order(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orders of the centred clouds along their common principal axis."""
    Ac = A - A.mean(axis=0)
    Bc = B - B.mean(axis=0)
    both = np.concatenate((Ac, Bc))
    cov = both.T @ both
    axis = np.linalg.eigh(cov)[1][:, -1]
    return np.argsort(Ac @ axis, kind="stable"), np.argsort(Bc @ axis, kind="stable")


def _coarse_solution(A: np.ndarray, B: np.ndarray, a_units: np.ndarray, b_units: np.ndarray,
                     k: int, coarse: int, factor: int, k_guide: int = 3):
    """Exact plan between coarsenings of the clouds (one level of the multiscale solve).

    Each cloud is reduced to a seeded random subset, ``factor`` times smaller
    but not below ``coarse`` points, whose points carry the (integer) mass of
    their Voronoi cells, so the coarse problem is balanced exactly. It is
    solved densely while it is too small to be guided itself (at most
    :func:`guide_floor` points; measured at 10k points: the 625-point base
    dense rather than sparse and unguided, 0.1 s less), and above by
    :func:`solve_sparse` (itself multiscale). Returns the coarse plan's source and target cells
    ``I, J``, the displacement ``B_c[J] - A_c[I]`` of each entry, the fine
    points' cells and the coarse potentials lifted to the fine points.
    """
    import ot  # local: POT's dense solver is needed only at the base level

    n, m = A.shape[0], B.shape[0]
    rng = np.random.default_rng(0)
    sa, sb = max(coarse, n // factor), max(coarse, m // factor)
    ia = np.sort(rng.choice(n, size=min(sa, n), replace=False))
    ib = np.sort(rng.choice(m, size=min(sb, m), replace=False))
    cell_a = np.asarray(cKDTree(A[ia]).query(A)[1], dtype=np.int64)
    cell_b = np.asarray(cKDTree(B[ib]).query(B)[1], dtype=np.int64)
    ua = np.bincount(cell_a, weights=a_units, minlength=ia.size).round().astype(np.int64)
    ub = np.bincount(cell_b, weights=b_units, minlength=ib.size).round().astype(np.int64)
    total = float(ua.sum())
    wa, wb = ua / total, ub / total
    if min(ia.size, ib.size) <= guide_floor(coarse, factor):  # too small to be guided: dense
        G, log = ot.emd(wa, wb, cdist(A[ia], B[ib]), numItermax=NUM_ITER_MAX, log=True)
        I, J = np.nonzero(G > 0)
        uc, vc = np.asarray(log["u"]), np.asarray(log["v"])
    else:
        sol = solve_sparse(A[ia], B[ib], wa, wb, ua, ub, k=k, coarse=coarse, factor=factor,
                           k_guide=k_guide)
        I, J, uc, vc = sol.rows, sol.cols, sol.u, sol.v
    order = np.lexsort((J, I))
    I, J = I[order], J[order]
    return I, J, B[ib][J] - A[ia][I], cell_a, cell_b, uc[cell_a], vc[cell_b]


def _entries_of(start: np.ndarray, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each point (by cell), the range ``start[c]:start[c + 1]``: (point, entry) pairs."""
    counts = start[cells + 1] - start[cells]
    point = np.repeat(np.arange(cells.size), counts)
    first = np.repeat(start[cells] - np.concatenate(([0], np.cumsum(counts)[:-1])), counts)
    return point, first + np.arange(point.size)


def _guided_edges(A: np.ndarray, B: np.ndarray, k: int, I: np.ndarray, J: np.ndarray,
                  disp: np.ndarray, cell_a: np.ndarray, cell_b: np.ndarray,
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Edges along a coarse plan: each point, moved as its cell moves, to its k nearest.

    ``I`` must be sorted (the coarse plan in row-major order).
    """
    start = np.searchsorted(I, np.arange(cell_a.max() + 2))
    src, entry = _entries_of(start, cell_a)
    r1, c1 = _knn_edges(A[src] + disp[entry], B, k)
    orderJ = np.argsort(J, kind="stable")
    startJ = np.searchsorted(J[orderJ], np.arange(cell_b.max() + 2))
    dst, entryJ = _entries_of(startJ, cell_b)
    c2, r2 = _knn_edges(B[dst] - disp[orderJ[entryJ]], A, k)
    return np.concatenate((src[r1], r2)), np.concatenate((c1, dst[c2]))


def candidate_edges(A: np.ndarray, B: np.ndarray, a_units: np.ndarray, b_units: np.ndarray,
                    k: int, extra: tuple[np.ndarray, np.ndarray] | None = None,
                    guide: tuple | None = None, k_guide: int = 3,
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Unique candidate edges (sorted by row, then column) of the sparse problem.

    ``k`` nearest neighbours both ways on the raw and mean-centred clouds,
    the support of a north-west-corner plan (feasibility), ``extra`` edges,
    and, with ``guide`` (the first five outputs of :func:`_coarse_solution`),
    ``k_guide`` nearest neighbours along the coarse plan.
    """
    m = B.shape[0]
    parts_r, parts_c = [], []
    if k > 0:
        Ac = A - A.mean(axis=0)
        Bc = B - B.mean(axis=0)
        for X, Y in ((A, B), (Ac, Bc)):
            r, c = _knn_edges(X, Y, k)
            parts_r.append(r)
            parts_c.append(c)
            c, r = _knn_edges(Y, X, k)
            parts_r.append(r)
            parts_c.append(c)
    if guide is not None:
        r, c = _guided_edges(A, B, k_guide, *guide)
        parts_r.append(r)
        parts_c.append(c)
    r, c = _north_west_edges(*_principal_order(A, B), a_units, b_units)
    parts_r.append(r)
    parts_c.append(c)
    if extra is not None:
        parts_r.append(np.asarray(extra[0], dtype=np.int64))
        parts_c.append(np.asarray(extra[1], dtype=np.int64))
    key = _unique(np.concatenate(parts_r) * m + np.concatenate(parts_c))
    return key // m, key % m


def _scan_parallel(work, items, threads: int):
    """Run ``work`` over ``items`` (on ``threads`` threads when there are several).

    Each result is ``(rows, cols, worst, ...)`` with lists of violating rows
    and columns; returns all results, the worst reduced cost and the gathered
    row and column lists.
    """
    if threads > 1 and len(items) > 1:
        with ThreadPoolExecutor(threads) as ex:
            results = list(ex.map(work, items))
    else:
        results = [work(x) for x in items]
    worst = min(r[2] for r in results)
    rows = [x for r in results for x in r[0]]
    cols = [x for r in results for x in r[1]]
    return results, worst, rows, cols


@dataclass(frozen=True)
class Cells:
    """A cloud cut into k-d tree leaves: members, centres and exact radii."""

    order: np.ndarray   # (N,) point indices grouped by cell
    start: np.ndarray   # (C + 1,) cell c holds order[start[c]:start[c + 1]]
    center: np.ndarray  # (C, 3)
    radius: np.ndarray  # (C,) max distance of a member to the centre

    @property
    def cell_of(self) -> np.ndarray:
        """(N,) cell index of every point."""
        out = np.empty(self.order.size, dtype=np.int64)
        out[self.order] = np.repeat(np.arange(self.start.size - 1), np.diff(self.start))
        return out


def make_cells(X: np.ndarray, leafsize: int = CELL_SIZE) -> Cells:
    """Group ``X`` into the leaves of a k-d tree (at most ``leafsize`` points each)."""
    tree = cKDTree(X, leafsize=leafsize, balanced_tree=False, compact_nodes=False)
    bounds = []
    stack = [tree.tree]
    while stack:
        node = stack.pop()
        if node.split_dim == -1:
            bounds.append(node.start_idx)
        else:
            stack.append(node.greater)
            stack.append(node.lesser)
    start = np.append(np.sort(np.asarray(bounds, dtype=np.int64)), X.shape[0])
    order = np.asarray(tree.indices, dtype=np.int64)
    sizes = np.diff(start)
    cell = np.repeat(np.arange(sizes.size), sizes)
    center = np.add.reduceat(X[order], start[:-1], axis=0) / sizes[:, None]
    dist = np.linalg.norm(X[order] - center[cell], axis=1)
    radius = np.maximum.reduceat(dist, start[:-1]) * (1 + 1e-12)
    return Cells(order, start, center, radius)


def _ranges(start: np.ndarray, which: np.ndarray) -> np.ndarray:
    """The positions ``start[c]:start[c + 1]`` of the cells ``which``, concatenated."""
    sizes = start[which + 1] - start[which]
    offs = np.repeat(start[which] - np.concatenate(([0], np.cumsum(sizes)[:-1])), sizes)
    return offs + np.arange(offs.size)


def _expand(cells: Cells, which: np.ndarray) -> np.ndarray:
    """Point indices of the given cells, concatenated."""
    return cells.order[_ranges(cells.start, which)]


class Certificate:
    """Dual certificate over all ``n * m`` pairs, proven cell pair by cell pair.

    For a cell ``I`` of ``A`` (centre ``y``) and a cell ``K`` of ``B`` (centre
    ``z``), every pair ``(i, j)`` in them has reduced cost

        ``|a_i - b_j| - u_i - v_j >= |y - z| - e_I - f_K``,
        ``e_I = max_i (|a_i - y| + u_i)``,  ``f_K = max_j (|b_j - z| + v_j)``

    (triangle inequality). The first scan also takes the supporting-hyperplane
    bound ``min_i (<a_i, w> - u_i) - max_j (<b_j, w> + v_j)``, ``w`` the unit
    direction ``(y - z) / |y - z|`` (:meth:`_linear_bound`), much tighter for
    cells far apart. Only cell pairs where the bound is below a tiny
    positive margin are evaluated exactly. For every evaluated pair of cells
    the exact minimum ``L_IK`` of its reduced costs is kept (for a pair
    proven by the linear bound alone, that bound), and on the next
    :meth:`scan` it still bounds the pair's reduced costs under the new
    potentials: ``L_IK - max_I du - max_K dv``, with ``du, dv`` the change of
    the potentials after removing the constant the duals are defined up to
    (``u + c, v - c``). After a re-solve that moved the potentials little,
    most cell pairs near the plan are proven by that bound alone (measured at
    10k points: 0.5-1.3 M pairs evaluated instead of 7-12 M). Every scan is a
    proof over all pairs; the pairs are evaluated in vectorised batches, never
    as the full matrix.
    """

    #: A-cells per block of the cell-pair bound matrix.
    CELL_ROWS = 256
    #: A-cells per block of the linear bound's (cells x points) temporaries
    #: (at 50k points: 13 MB each; whole 256-cell blocks took 0.24 GB more peak).
    LINEAR_ROWS = 32
    #: Pairs per evaluated batch (bounds the scan's temporary memory).
    BATCH = 1 << 21
    #: Above this many pairs per A-cell evaluated, cdist blocks per A-cell
    #: are faster than gathered pair batches (measured: 0.22 s vs 1.2 s on
    #: the 12 M pairs of a first scan at 10k points; 0.05 s vs 0.2 s the
    #: other way round on 0.5 M pairs).
    DENSE_PER_CELL = 4096

    def __init__(self, A: np.ndarray, B: np.ndarray, cells_a: Cells, cells_b: Cells,
                 per_line: int = ADD_PER_LINE, threads: int | None = None):
        self.ca, self.cb = cells_a, cells_b
        self.per_line = per_line
        self.threads = threads or min(2, os.cpu_count() or 1)
        # both clouds in cell order: the members of a cell are contiguous
        self.As, self.Bs = A[cells_a.order], B[cells_b.order]
        self.As_t, self.Bs_t = tuple(self.As.T.copy()), tuple(self.Bs.T.copy())
        self.sa, self.sb = np.diff(cells_a.start), np.diff(cells_b.start)
        cell_a = np.repeat(np.arange(self.sa.size), self.sa)
        cell_b = np.repeat(np.arange(self.sb.size), self.sb)
        self.cell_b = cell_b
        self.Bl = self.Bs - cells_b.center[cell_b]  # B in the frame of its cell's centre
        self.zbl = np.einsum("jd,jd->j", self.Bl, cells_b.center[cell_b])  # <z_K(j), b_j - z_K(j)>
        self.da = np.linalg.norm(self.As - cells_a.center[cell_a], axis=1)
        self.db = np.linalg.norm(self.Bs - cells_b.center[cell_b], axis=1)
        self.u = self.v = None
        self.kept = np.empty(0, dtype=np.int64)  # sorted cell-pair keys I * C_b + K ...
        self.bound = np.empty(0)                 # ... and their lower bounds L_IK
        self.evaluated = 0  # pairs evaluated exactly by the last scan

    def _linear_bound(self, lo, hi, u_s, v_s, dist):
        """Supporting-hyperplane bounds of the A-cells ``lo:hi`` against every B-cell.

        ``|a - b| >= <a - b, w>`` for a unit ``w``; with ``w`` the direction
        between the cells' centres ``y, z``, every pair of the two cells has
        reduced cost ``>= min_i (<a_i, w> - u_i) - max_j (<b_j, w> + v_j)``.
        Its error is second order in the cells' angular size (the ball
        bound's is first order): measured at 10k x 10k after the first solve,
        24 M pairs left to evaluate instead of 65 M (gaussians), 7.2 M instead
        of 28 M (surfaces). ``dist`` are the centre distances.
        """
        ca, cb = self.ca, self.cb
        yc, zc = ca.center[lo:hi], cb.center
        # in units of |y - z| (divided once at the end), with the B-points in
        # their cell's frame: rounding stays ~1e-16 of the potentials
        S = np.empty(dist.shape)
        for I in range(lo, hi):
            a0, a1 = ca.start[I], ca.start[I + 1]
            Xu = np.vstack((self.As[a0:a1].T, u_s[a0:a1][None, :]))  # (4, |I|)
            Dd = np.empty((zc.shape[0], 4))
            np.subtract(yc[I - lo], zc, out=Dd[:, :3])
            np.negative(dist[I - lo], out=Dd[:, 3])
            (Dd @ Xu).min(axis=1, out=S[I - lo])  # min_i <y - z, a_i> - |y - z| u_i
        for h0 in range(0, hi - lo, self.LINEAR_ROWS):  # (h, m) temporaries: a few A-cells at once
            h1 = min(h0 + self.LINEAR_ROWS, hi - lo)
            Q = yc[h0:h1] @ self.Bl.T  # <y - z_K, b_j - z_K> + |y - z_K| v_j, max over j of K
            Q -= self.zbl[None, :]
            Q += dist[h0:h1, self.cell_b] * v_s[None, :]
            S[h0:h1] -= np.maximum.reduceat(Q, cb.start[:-1], axis=1)
            S[h0:h1] -= np.einsum("hkd,kd->hk", yc[h0:h1, None, :] - zc[None, :, :], zc)  # <y - z_K, z_K>
        # overlapping cells: the division would amplify the rounding of the
        # B-frame products (|b - z| <= radius) past the scan's margin
        tiny = dist <= 1e-3 * (ca.radius[lo:hi, None] + cb.radius[None, :])
        S /= np.where(tiny, 1.0, dist)
        S[tiny] = -np.inf  # no bound there (the ball bound still holds)
        return S

    def _near(self, e, f, margin, dL, u_s, v_s):
        """Cell pairs (keys) whose lower bound is below ``margin``, and the kept bounds."""
        ca, cb = self.ca, self.cb
        ncb = self.sb.size
        nca = self.sa.size
        kept_L = None if dL is None else self.bound - dL
        linear = LINEAR_BOUND and dL is None  # the first scan: no kept bounds yet
        out, lin_keys, lin_L = [], [], []
        for lo in range(0, nca, self.CELL_ROWS):
            hi = min(lo + self.CELL_ROWS, nca)
            dist = cdist(ca.center[lo:hi], cb.center)
            G = dist - f[None, :]
            G -= e[lo:hi, None]
            if linear:
                H = self._linear_bound(lo, hi, u_s, v_s, dist)
                # pairs proven by the linear bound alone keep it for later scans
                # (where it is not recomputed: that cost more than it saved)
                won = np.flatnonzero((G < margin).ravel() & (H.ravel() >= margin))
                lin_keys.append(won + lo * ncb)
                lin_L.append(H.ravel()[won])
                np.maximum(G, H, out=G)
            if kept_L is not None:
                s0, s1 = np.searchsorted(self.kept, [lo * ncb, hi * ncb])
                flat = self.kept[s0:s1] - lo * ncb
                G.flat[flat] = np.maximum(G.flat[flat], kept_L[s0:s1])
            out.append(np.flatnonzero(G < margin) + lo * ncb)
        near = np.concatenate(out)
        if kept_L is not None:  # kept pairs not evaluated again keep their updated bound
            rest = ~_in_sorted(self.kept, near)
            return near, self.kept[rest], kept_L[rest]
        if linear:
            return near, np.concatenate(lin_keys), np.concatenate(lin_L)
        return near, np.empty(0, dtype=np.int64), np.empty(0)

    def _evaluate(self, keys, u_s, v_s, tol):
        """Exact reduced costs of every pair in the cell pairs ``keys``.

        Returns each cell pair's minimum and the violating pairs (positions in
        cell order) with their reduced costs.
        """
        ncb = self.sb.size
        I, K = keys // ncb, keys % ncb
        na, nb = self.sa[I], self.sb[K]
        cnt = na * nb
        ends = np.cumsum(cnt)
        mins = np.empty(keys.size)
        vi, vj, vr = [], [], []
        p0 = 0
        while p0 < keys.size:  # batches of whole cell pairs, ~BATCH pairs each
            p1 = max(int(np.searchsorted(ends, ends[p0] - cnt[p0] + self.BATCH, side="right")), p0 + 1)
            c = cnt[p0:p1]
            tot = int(c.sum())
            first = np.concatenate(([0], np.cumsum(c)[:-1]))
            owner = np.repeat(np.arange(p1 - p0), c)
            t = np.arange(tot) - first[owner]
            w = nb[p0:p1][owner]
            i = self.ca.start[I[p0:p1]][owner] + t // w
            j = self.cb.start[K[p0:p1]][owner] + t % w
            r = np.zeros(tot)
            for ax, bx in zip(self.As_t, self.Bs_t):  # 1-D gathers are ~3x faster than rows
                d = ax.take(i)
                d -= bx.take(j)
                d *= d
                r += d
            np.sqrt(r, out=r)
            r -= u_s[i]
            r -= v_s[j]
            mins[p0:p1] = np.minimum.reduceat(r, first)
            bad = np.flatnonzero(r < -tol)
            if bad.size:
                vi.append(i[bad])
                vj.append(j[bad])
                vr.append(r[bad])
            p0 = p1
        if not vi:
            return mins, None
        return mins, (np.concatenate(vi), np.concatenate(vj), np.concatenate(vr))

    def _evaluate_blocks(self, keys, u_s, v_s, tol):
        """:meth:`_evaluate` one A-cell at a time with ``cdist`` (faster for dense scans)."""
        ncb = self.sb.size
        I = keys // ncb
        K = keys % ncb
        bounds = np.flatnonzero(np.concatenate(([True], I[1:] != I[:-1], [True])))
        groups = list(zip(bounds[:-1], bounds[1:]))
        ca, cb = self.ca, self.cb

        def work(chunk):
            vi, vj, vr, mins = [], [], [], []
            for g0, g1 in chunk:
                a0, a1 = ca.start[I[g0]], ca.start[I[g0] + 1]
                ks = K[g0:g1]
                jb = _ranges(cb.start, ks)
                R = cdist(self.As[a0:a1], self.Bs[jb])
                R -= v_s[jb][None, :]
                R -= u_s[a0:a1, None]
                offs = np.concatenate(([0], np.cumsum(self.sb[ks])[:-1]))
                mins.append(np.minimum.reduceat(R.min(axis=0), offs))
                flat = np.flatnonzero(R < -tol)  # 2-D nonzero is ~3x slower
                if flat.size:
                    bi, bj = np.divmod(flat, R.shape[1])
                    vi.append(bi + a0)
                    vj.append(jb[bj])
                    vr.append(R.ravel()[flat])
            return vi, vj, np.inf, vr, mins

        step = max(1, len(groups) // (8 * self.threads))
        chunks = [groups[x:x + step] for x in range(0, len(groups), step)]
        results, _, vi, vj = _scan_parallel(work, chunks, self.threads)
        vr = [x for r in results for x in r[3]]
        mins = np.concatenate([x for r in results for x in r[4]]) if keys.size else np.empty(0)
        if not vi:
            return mins, None
        return mins, (np.concatenate(vi), np.concatenate(vj), np.concatenate(vr))

    def _pick(self, vi, vj, vr):
        """Pairs to add: all violators when they are few (``per_line`` per row), else
        the ``ADD_WORST_PER_LINE`` worst pairs of every violating row and column."""
        if vi.size > self.per_line * _unique(vi).size:
            take = np.zeros(vi.size, dtype=bool)
            lo, span = float(vr.min()), float(np.ptp(vr)) or 1.0
            frac = (vr - lo) * (0.5 / span)  # in [0, 0.5]: one float key sorts line, then value
            for line in (vi, vj):  # the ADD_WORST_PER_LINE most negative of each line
                order = np.argsort(line + frac)  # (2x faster than lexsort; near-ties may swap)
                sorted_line = line[order]
                first = np.r_[0, np.flatnonzero(sorted_line[1:] != sorted_line[:-1]) + 1]
                rank = np.arange(line.size) - np.repeat(first, np.diff(np.r_[first, line.size]))
                take[order[rank < ADD_WORST_PER_LINE]] = True
            vi, vj = vi[take], vj[take]
        return self.ca.order[vi], self.cb.order[vj]

    def scan(self, u: np.ndarray, v: np.ndarray, tol: float) -> tuple[float, np.ndarray, np.ndarray]:
        """Violating pairs (reduced cost ``< -tol``) of the potentials ``u, v``.

        Returns ``worst``, the smallest reduced cost among the pairs evaluated
        (every other pair is proven ``>= 0``), and the pairs to add (sorted
        by row, then column).
        """
        u_s, v_s = u[self.ca.order], v[self.cb.order]
        e = np.maximum.reduceat(self.da + u_s, self.ca.start[:-1])
        f = np.maximum.reduceat(self.db + v_s, self.cb.start[:-1])
        scale = float(np.abs(u).max()) + float(np.abs(v).max()) + 1.0
        margin = 1e-12 * scale  # rounding of the bounds; evaluated pairs below it
        ncb = self.sb.size
        dL = None
        if self.u is not None:
            c = float(np.median(u - self.u))  # duals are defined up to u + c, v - c
            du = np.maximum.reduceat(u_s - c - self.u[self.ca.order], self.ca.start[:-1])
            dv = np.maximum.reduceat(v_s + c - self.v[self.cb.order], self.cb.start[:-1])
            # plus the rounding of the aligned differences
            dL = du[self.kept // ncb] + dv[self.kept % ncb] + 4e-16 * (scale + abs(c))
        near, rest, rest_L = self._near(e, f, margin, dL, u_s, v_s)
        self.evaluated = int((self.sa[near // ncb] * self.sb[near % ncb]).sum())
        rows_hit = max(int(_unique(near // ncb).size), 1)
        dense = self.evaluated > self.DENSE_PER_CELL * rows_hit  # many pairs per A-cell: cdist blocks
        evaluate = self._evaluate_blocks if dense else self._evaluate
        mins, bad = evaluate(near, u_s, v_s, tol)
        keys = np.concatenate((near, rest))
        order = np.argsort(keys, kind="stable")
        self.kept, self.bound = keys[order], np.concatenate((mins, rest_L))[order]
        self.u, self.v = u.copy(), v.copy()
        worst = float(mins.min()) if mins.size else np.inf
        if bad is None:
            empty = np.empty(0, dtype=np.int64)
            return worst, empty, empty
        r, c = self._pick(*bad)
        m = v.size
        key = _unique(r * m + c)
        return worst, key // m, key % m


def _network_simplex(a, b, rows, cols, cost, u0, v0):
    """One exact solve of the sparse problem; returns flows, duals and result code."""
    fs, ft, fv, _, u, v, code = emd_c_sparse(
        a, b, rows.astype(np.uint64), cols.astype(np.uint64), cost, NUM_ITER_MAX, u0, v0,
    )
    return (np.asarray(fs, dtype=np.int64), np.asarray(ft, dtype=np.int64),
            np.asarray(fv, dtype=np.float64), np.asarray(u, dtype=np.float64),
            np.asarray(v, dtype=np.float64), int(code))


def _column_min(values: np.ndarray, cols: np.ndarray, m: int) -> np.ndarray:
    """Minimum of ``values`` per column (every column has an edge)."""
    order = np.argsort(cols, kind="stable")
    starts = np.searchsorted(cols[order], np.arange(m))
    return np.minimum.reduceat(values[order], starts)


def _in_sorted(keys: np.ndarray, sorted_keys: np.ndarray) -> np.ndarray:
    """Boolean mask: which ``keys`` occur in the sorted array ``sorted_keys``."""
    if sorted_keys.size == 0:
        return np.zeros(keys.size, dtype=bool)
    pos = np.minimum(np.searchsorted(sorted_keys, keys), sorted_keys.size - 1)
    return sorted_keys[pos] == keys


def duality_gap_bound(a, b, fs, ft, fv, edge_cost, u, v, eps: float) -> float:
    """Upper bound on ``cost(plan) - optimum`` from the potentials (weak duality).

    If every reduced cost ``c_ij - u_i - v_j`` is ``>= -eps``, any feasible
    plan ``P`` costs at least ``a.u + b.v - eps * sum(P)``; so the gap of the
    plan ``(fs, ft, fv)`` is at most ``(cost - a.u - b.v) + eps * mass``. The
    first term is evaluated as the sum of the plan's reduced costs plus the
    marginal residuals, which keeps it free of cancellation.
    """
    n, m = u.size, v.size
    rc = edge_cost - u[fs] - v[ft]
    res_a = a - np.bincount(fs, weights=fv, minlength=n)
    res_b = b - np.bincount(ft, weights=fv, minlength=m)
    primal_dual = float(np.dot(fv, rc) - np.dot(res_a, u) - np.dot(res_b, v))
    return max(primal_dual, 0.0) + eps * float(a.sum())


def solve_sparse(A: np.ndarray, B: np.ndarray, a: np.ndarray, b: np.ndarray,
                 a_units: np.ndarray, b_units: np.ndarray, *, k: int = 2,
                 max_rounds: int = 12, warm_u: np.ndarray | None = None,
                 warm_v: np.ndarray | None = None,
                 warm_support: tuple[np.ndarray, np.ndarray] | None = None,
                 coarse: int = 1000, factor: int = 4, k_guide: int = 3) -> SparseSolution:
    """Exact transport plan on a growing sparse graph, certified over all pairs.

    Parameters
    ----------
    A : (n, 3) float64 ndarray
    B : (m, 3) float64 ndarray
    a, b : (n,), (m,) float64 ndarray
        Masses, equal sums.
    a_units, b_units : (n,), (m,) int64 ndarray
        The same masses as exact integers (for the feasible north-west plan
        and the exactly balanced coarse levels).
    k : int
        Nearest neighbours per point (raw and centred, both ways) in the first
        candidate graph.
    max_rounds : int
        Sparse solves allowed before giving up (``certified=False``).
    warm_u, warm_v : (n,), (m,) float64 ndarray, optional
        Dual potentials of a similar problem, handed to the network simplex.
        Either may be given alone (e.g. the source potentials of a previous
        window that shares the source cloud).
    warm_support : (rows, cols), optional
        Edges added to the first candidate graph (e.g. a previous plan's).
    coarse : int
        Above ``factor * coarse`` points per cloud, the first graph follows the
        exact plan of a ``factor`` times smaller coarsening (multiscale,
        recursively down to ``coarse`` points, solved densely); 0 switches the
        multiscale guide off.

    Notes
    -----
    The certificate: with tolerance ``tol = REL_TOL * scale`` (``scale`` =
    the clouds' extent plus the largest potentials), every pair outside the
    candidate graph must have reduced cost ``>= -tol``; violators are added
    and the graph is solved again (warm). Pairs already *in* the graph were
    priced by the solver itself, so a small negative reduced cost
    there is floating-point rounding of its potentials, not a missed
    improvement; re-adding them would change nothing (the stall seen at 20k
    points). They are accepted down to ``-ROUND_REL * scale``. The reported
    ``gap`` is then a proven bound on ``cost - optimum`` (see
    :func:`duality_gap_bound`, with ``eps`` the largest violation over all
    ``n * m`` pairs).
    """
    n, m = A.shape[0], B.shape[0]
    lo = np.minimum(A.min(axis=0), B.min(axis=0))
    hi = np.maximum(A.max(axis=0), B.max(axis=0))
    unit = max(float(np.linalg.norm(hi - lo)), 1e-300)
    # solved on the clouds centred and scaled to extent 1 (the plan is the
    # same; costs and potentials scale by ``unit``): the network simplex prices
    # with absolute tolerances, and clouds of extent 1e-6 (a microscopy volume
    # in metres) failed the certificate with violations of 1e-5 relative
    A_in, B_in = A, B
    centre = 0.5 * (lo + hi)
    A, B = (A - centre) / unit, (B - centre) / unit
    warm_u = None if warm_u is None else np.asarray(warm_u, dtype=np.float64) / unit
    warm_v = None if warm_v is None else np.asarray(warm_v, dtype=np.float64) / unit
    extent = max(float(np.linalg.norm((hi - lo) / unit)), 1e-300)
    log: list[dict] = []
    _t = time.perf_counter()
    guide = u_lift = None
    u0, v0 = warm_u, warm_v

    def unguided():  # the graph's edges and the cells that need no coarse plan
        return (candidate_edges(A, B, a_units, b_units, k, warm_support),
                make_cells(A, SOURCE_CELL_SIZE), make_cells(B))

    if coarse and min(n, m) > guide_floor(coarse, factor):
        # the coarse solve is mostly single-threaded: build the rest meanwhile
        # (measured at 10k points: 0.06 s of 0.6 s setup saved)
        with ThreadPoolExecutor(1) as pool:
            later = pool.submit(unguided)
            *guide, u_lift, _ = _coarse_solution(A, B, a_units, b_units, k, coarse, factor,
                                                 k_guide)
            (rows, cols), cells_a, cells_b = later.result()
        r, c = _guided_edges(A, B, k_guide, *guide)
        key = _unique(np.concatenate((rows * m + cols, r * m + c)))
        rows, cols = key // m, key % m
    else:
        (rows, cols), cells_a, cells_b = unguided()
    cost = _pair_cost(A, B, rows, cols)
    cert = Certificate(A, B, cells_a, cells_b)
    # an assignment problem large enough is solved first by the primal-dual
    # method, from the c-transform of the given or the coarse potentials
    matching = (n == m and n >= PRIMAL_DUAL_MIN and guide is not None
                and np.all(a_units == 1) and np.all(b_units == 1))
    log.append({"setup_s": time.perf_counter() - _t, "edges": int(rows.size),
                "first_solver": "primal-dual" if matching else "network simplex"})
    # the first primal-dual round may stop early only if a second one completes it
    first_free = (int(PRIMAL_DUAL_FIRST_FREE * n)
                  if matching and min(max_rounds, PRIMAL_DUAL_ROUNDS) > 1 else 0)
    worst = -np.inf
    empty = np.empty(0, dtype=np.int64)
    fs, ft, fv, u, v = empty, empty, np.empty(0), np.zeros(n), np.zeros(m)
    certified = False
    gap = np.inf
    rnd = 0
    tol = None
    for rnd in range(1, max_rounds + 1):
        _t0 = time.perf_counter()
        partial = False
        if matching and rnd <= PRIMAL_DUAL_ROUNDS:
            warm_match = None
            if rnd == 1 and v0 is None:
                v0 = _column_min(cost - (u_lift if u0 is None else u0)[rows], cols, m)
            elif rnd > 1:
                # the added edges violate the duals: lower the columns' to
                # their c-transform (the rows' follow inside); the matched
                # edges that stay tight keep their match
                warm_match = ft
                v0 = np.minimum(v0, _column_min(cost - u0[rows], cols, m))
            try:
                match, u, v, _ = _primal_dual.assignment(rows, cols, cost, v0,
                                                         tau=TIGHT_REL * extent, match=warm_match,
                                                         stop_free=first_free if rnd == 1 else 0)
            except RuntimeError:  # pragma: no cover - the graph holds a perfect matching
                break
            partial = bool(np.any(match < 0))
            fs, ft, fv = np.arange(n), match, np.full(n, a[0])
        else:
            fs, ft, fv, u, v, code = _network_simplex(a, b, rows, cols, cost, u0, v0)
            if code != 1:  # the graph holds a feasible plan, so anything else is a failure
                break
        _t1 = time.perf_counter()
        # the network simplex sometimes returns its duals offset by thousands
        # (seen: 8008 on clouds of extent 3), which would inflate every
        # tolerance derived from their size
        u, v = _primal_dual.centred(u, v)
        scale = extent + float(np.abs(u).max()) + float(np.abs(v).max())
        tol = REL_TOL * scale if tol is None else tol
        # every scan is a proof over all pairs (kept cell-pair bounds make the
        # scans after the first cheap)
        worst, add_r, add_c = cert.scan(u, v, tol)
        keys = rows * m + cols
        new = ~_in_sorted(add_r * m + add_c, keys)
        add_r, add_c = add_r[new], add_c[new]
        log.append({"edges": int(rows.size), "added": int(add_r.size), "worst": worst,
                    "evaluated": cert.evaluated, "solve_s": _t1 - _t0,
                    "scan_s": time.perf_counter() - _t1})
        if add_r.size == 0 and not partial:
            eps = max(-worst, 0.0)
            certified = eps <= ROUND_REL * scale
            gap = duality_gap_bound(a, b, fs, ft, fv, _pair_cost(A, B, fs, ft), u, v, eps)
            break
        key = _unique(np.concatenate((keys, add_r * m + add_c)))
        new_rows, new_cols = key // m, key % m
        known = _in_sorted(key, keys)  # reuse the costs of edges already in the graph
        pos = np.searchsorted(keys, key[known])
        new_cost = np.empty(key.size)
        new_cost[known] = cost[pos]
        new_cost[~known] = _pair_cost(A, B, new_rows[~known], new_cols[~known])
        rows, cols, cost = new_rows, new_cols, new_cost
        u0, v0 = u, v
    keep = (fv > 0) & (ft >= 0)  # (free rows of a partial round: uncertified anyway)
    fs, ft, fv = fs[keep], ft[keep], fv[keep]
    order = np.lexsort((ft, fs))
    fs, ft, fv = fs[order], ft[order], fv[order]
    log = [{**e, "worst": e["worst"] * unit} if "worst" in e else e for e in log]
    return SparseSolution(fs, ft, fv, _pair_cost(A_in, B_in, fs, ft), u * unit, v * unit,
                          certified, rnd, int(rows.size), worst * unit, gap * unit, tuple(log))
