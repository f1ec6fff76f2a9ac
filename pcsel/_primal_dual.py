"""Exact assignment on a sparse graph by the primal-dual method (shortest augmenting paths).

Private worker of :mod:`pcsel._sparse_mcf`. Two clouds of equal size with
uniform masses make an assignment problem: a perfect matching of rows to
columns on the candidate edges ``(i, j)``, of least total cost. The method
keeps

* dual potentials ``u, v`` with every reduced cost ``c_ij - u_i - v_j >= 0``
  on the edges (dual feasibility), and
* a matching that uses only *tight* edges (reduced cost 0: complementary
  slackness),

and grows the matching until it is perfect, which makes it optimal (its cost
equals the dual objective). One iteration:

1. one multi-source Dijkstra (``scipy.sparse.csgraph``, C speed) from every
   free row over the residual graph, with reduced costs as lengths, stopped
   at a distance ``limit`` (see :data:`LIMIT_FACTOR`). A matched row is merged
   into its column (the only way into it is the zero-length backward arc
   from that column), so the nodes are the columns plus the free rows;
2. a dual update by the capped distances ``pi = min(d, L)``: ``v += pi`` on
   columns, ``u -= pi`` on their rows. Any cap keeps every reduced cost
   non-negative (``min(d, L)`` is a feasible potential itself) and makes every
   shortest path tight;
3. one augmentation per search tree, along the shortest path to its nearest
   free column. The trees of a multi-source search are disjoint, so are the
   paths; they are shifted all at once.

Why, next to POT's network simplex: that one starts from an artificial basis
whatever it is given, while this method starts from any feasible potentials
-- here the c-transform of the coarse plan's potentials on the first graph.
Measured against the network simplex: ``benchmarks/README.md`` (solver history).

Floating point: lengths are clamped to the smallest positive double (scipy
drops explicit zeros from graphs). Each update keeps a reduced cost within
rounding of ``max(rc, 0)``, so the errors do not accumulate over iterations;
the potentials are kept centred (:func:`centred`) so that rounding stays
relative to the costs.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

__all__ = ["assignment", "centred"]

#: Smallest positive length (a zero would be read as "no arc").
_TINY = 5e-324
#: Distances at or beyond this are "not reached".
_FAR = 1e299
#: The next Dijkstra stops at this multiple of the farthest distance at which
#: a path was augmented; a too short limit costs one more, unlimited, search
#: (measured at 10k points: 0.60 s at 1.5, 0.62 s at 3, 0.71 s unlimited).
LIMIT_FACTOR = 1.5


def centred(u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The same potentials, shifted (``u + c, v - c``, which changes no reduced cost) to equal means."""
    c = 0.5 * (float(v.mean()) - float(u.mean()))
    return u + c, v - c


def assignment(rows: np.ndarray, cols: np.ndarray, cost: np.ndarray, v: np.ndarray, *,
               tau: float = 0.0, max_iter: int = 1_000_000, match: np.ndarray | None = None,
               stop_free: int = 0,
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Optimal perfect matching on the edges ``(rows, cols)`` of an ``n x n`` problem.

    Parameters
    ----------
    rows, cols : (E,) int64 ndarray
        Edges, sorted by row (then column); every row and column has one,
        and the edges must hold a perfect matching.
    cost : (E,) float64 ndarray
    v : (n,) float64 ndarray
        Column potentials to start from (any: the row potentials are made
        feasible from them); the closer to optimal, the fewer iterations.
    tau : float
        Distances up to ``tau`` count as zero (rounding): after a search whose
        farthest augmenting path is that short, the next one is unlimited.
    match : (n,) int64 ndarray, optional
        A matching to start from (the column of every row, -1 for none), e.g.
        the previous optimum before the graph grew: its entries that are edges
        and tight under the start potentials are kept (the first row of a
        repeated column), the others start free.
    stop_free : int
        Return as soon as at most this many rows are free (a partial matching,
        ``-1`` on the free rows; the potentials are feasible as always).

    Returns
    -------
    match : (n,) int64 ndarray
        The column of every row (-1: free, only with ``stop_free``).
    u, v : (n,) float64 ndarray
        Potentials, centred: ``c - u - v >= 0`` on every edge and ``== 0`` on
        the matching, up to rounding.
    iterations : int

    Raises
    ------
    RuntimeError
        When no augmenting path exists (the edges hold no perfect matching)
        or after ``max_iter`` iterations.
    """
    n = v.size
    E = rows.size
    indptr = np.searchsorted(rows, np.arange(n + 1))
    if np.any(np.diff(indptr) == 0) or np.bincount(cols, minlength=n).min() == 0:
        raise ValueError("every row and column needs an edge")
    v = np.array(v, dtype=np.float64)
    u = np.minimum.reduceat(cost - v[cols], indptr[:-1])
    rc = cost - u[rows] - v[cols]
    match_col = np.full(n, -1, dtype=np.int64)  # row -> its column
    match_row = np.full(n, -1, dtype=np.int64)  # column -> its row
    if match is not None:
        key = rows * n + cols
        want = np.arange(n) * n + match
        pos = np.minimum(np.searchsorted(key, want), E - 1)
        ok = (match >= 0) & (match < n) & (key[pos] == want) & (rc[pos] <= max(tau, 0.0))  # tight edges
        keep = np.flatnonzero(ok)
        _, first = np.unique(match[keep], return_index=True)  # one row per column
        keep = keep[first]
        match_col[keep] = match[keep]
        match_row[match[keep]] = keep
    indptr32 = indptr.astype(np.int32)
    length = np.empty(E)
    limit = np.inf
    for it in range(max_iter):
        free_cols = np.flatnonzero(match_row < 0)
        if free_cols.size <= stop_free:
            return match_col, u, v, it
        # nodes 0..n-1: the rows, a matched one merged with its column; nodes
        # n..n+F-1: the free columns. Row i's edge (i, j) is an arc from node
        # i to the node holding column j, so the arcs keep the rows' layout.
        node_of_col = match_row.copy()
        node_of_col[free_cols] = n + np.arange(free_cols.size)
        np.maximum(rc, _TINY, out=length)
        N = n + free_cols.size
        G = sp.csr_array((length, node_of_col[cols].astype(np.int32),
                          np.concatenate((indptr32, np.full(free_cols.size, E, dtype=np.int32)))),
                         shape=(N, N))
        free_rows = np.flatnonzero(match_col < 0)
        d, pred, root = dijkstra(G, directed=True, indices=free_rows, min_only=True,
                                 limit=limit, return_predecessors=True)
        d_sink = d[n:]
        reached = d < _FAR
        sinks = np.flatnonzero(reached[n:])
        if sinks.size == 0:
            if not np.isfinite(limit):
                raise RuntimeError("no augmenting path: the edges hold no perfect matching")
            limit = np.inf  # an unlimited search always finds one
            continue
        L = limit if np.isfinite(limit) else float(d[reached].max())
        pi = np.where(reached, np.minimum(d, L), L)
        # a row's node distance is its column's (free rows: 0, the sources)
        u -= pi[:n]
        matched = match_row >= 0
        v[matched] += pi[match_row[matched]]
        v[free_cols] += pi[n:]
        # without re-centring the caps pile up (seen: |u| ~ 8000 after 70
        # iterations) and cost precision
        u, v = centred(u, v)
        rc = cost - u[rows] - v[cols]
        # one path per search tree (per free row), to its nearest free column
        order = np.lexsort((d_sink[sinks], root[n + sinks]))
        tree = root[n + sinks[order]]
        ends = sinks[order[np.r_[True, tree[1:] != tree[:-1]]]]
        far = float(d_sink[ends].max())
        node, col = n + ends, free_cols[ends]
        while node.size:  # shift every path's matching one edge towards its free row
            row = pred[node]
            held = match_col[row]
            match_col[row] = col
            match_row[col] = row
            go = held >= 0
            node, col = row[go], held[go]
        limit = LIMIT_FACTOR * far if far > tau else np.inf
    raise RuntimeError(f"no optimal matching after {max_iter} iterations")
