"""The primal-dual assignment solver against brute force and scipy's exact solvers."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.optimize import linear_sum_assignment
from scipy.sparse.csgraph import min_weight_full_bipartite_matching
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

from pcsel._primal_dual import assignment


def complete(C: np.ndarray):
    n = C.shape[0]
    rows, cols = np.divmod(np.arange(n * n), n)
    return rows, cols, C.ravel().copy()


def check_optimality(rows, cols, cost, match, u, v, tol=1e-12):
    """A perfect matching on the edges, dual feasible, tight: optimal by LP duality."""
    n = u.size
    assert sorted(match.tolist()) == list(range(n))
    keys = rows * n + cols
    pos = np.searchsorted(keys, np.arange(n) * n + match)
    assert np.array_equal(keys[pos], np.arange(n) * n + match)  # matching uses edges
    rc = cost - u[rows] - v[cols]
    scale = 1.0 + float(np.abs(cost).max())
    assert rc.min() >= -tol * scale
    assert np.abs(rc[pos]).max() <= tol * scale
    assert cost[pos].sum() == pytest.approx(u.sum() + v.sum(), rel=1e-12, abs=1e-12)
    return float(cost[pos].sum())


@pytest.mark.parametrize("n", range(1, 8))
@pytest.mark.parametrize("kind", ["uniform", "ties"])
def test_brute_force_all_permutations(n, kind):
    rng = np.random.default_rng(100 * n + len(kind))
    for _ in range(5):
        C = rng.random((n, n)) if kind == "uniform" else rng.integers(0, 3, (n, n)).astype(float)
        rows, cols, cost = complete(C)
        match, u, v, _ = assignment(rows, cols, cost, np.zeros(n))
        best = min(C[np.arange(n), p].sum() for p in itertools.permutations(range(n)))
        assert check_optimality(rows, cols, cost, match, u, v) == pytest.approx(best, abs=1e-12)


@pytest.mark.parametrize("seed", range(4))
def test_sparse_graph_equals_scipy(seed):
    """A random sparse graph around a planted perfect matching: scipy's LAPJVsp optimum."""
    rng = np.random.default_rng(seed)
    n, extra = 400, 3000
    rows = np.concatenate((np.arange(n), rng.integers(0, n, extra)))
    cols = np.concatenate((rng.permutation(n), rng.integers(0, n, extra)))
    key = np.unique(rows * n + cols)
    rows, cols = key // n, key % n
    cost = rng.random(rows.size) * 10
    match, u, v, _ = assignment(rows, cols, cost, np.zeros(n))
    total = check_optimality(rows, cols, cost, match, u, v)
    M = sp.csr_array((cost + 1e-3, (rows, cols)), shape=(n, n))  # +1e-3: no explicit zeros
    r, c = min_weight_full_bipartite_matching(M)
    assert total == pytest.approx(float(M[r, c].sum()) - n * 1e-3, rel=1e-12)


def test_start_potentials_do_not_change_the_optimum():
    rng = np.random.default_rng(7)
    A, B = rng.normal(size=(300, 3)), rng.normal(size=(300, 3)) + 0.4
    C = cdist(A, B)
    rows, cols, cost = complete(C)
    r, c = linear_sum_assignment(C)
    best = C[r, c].sum()
    for v0 in (np.zeros(300), rng.normal(size=300), 1e4 + rng.random(300), -C.min(axis=0)):
        match, u, v, _ = assignment(rows, cols, cost, v0)
        assert check_optimality(rows, cols, cost, match, u, v, tol=1e-11) == pytest.approx(best, rel=1e-12)


def _knn_graph(A, B, k):
    n = A.shape[0]
    _, j = cKDTree(B).query(A, k=k)
    _, i = cKDTree(A).query(B, k=k)
    key = np.unique(np.concatenate((np.repeat(np.arange(n), k) * n + j.ravel(),
                                    i.ravel() * n + np.repeat(np.arange(n), k))))
    return key // n, key % n


@pytest.mark.parametrize("seed", range(3))
def test_warm_matching_after_the_graph_grows(seed):
    """The certificate's second round: the optimum of a small graph, then more edges
    (violating its duals), solved from its matching and column c-transform."""
    rng = np.random.default_rng(50 + seed)
    n = 250
    A, B = rng.normal(size=(n, 3)), 1.1 * rng.normal(size=(n, 3)) + 0.3
    C = cdist(A, B)
    r, c = linear_sum_assignment(C)
    best = C[r, c].sum()
    rows, cols = _knn_graph(A, B, 2)
    key = np.unique(np.concatenate((rows * n + cols, np.arange(n) * n + rng.permutation(n))))
    rows, cols = key // n, key % n
    match, u, v, _ = assignment(rows, cols, C[rows, cols], np.zeros(n))
    R = C - u[:, None] - v[None, :]
    assert R.min() < -1e-9  # the small graph's duals are violated elsewhere
    rows2, cols2, cost2 = complete(C)
    v0 = np.minimum(v, (cost2 - u[rows2]).reshape(n, n).min(axis=0))
    kept = int(np.sum(np.abs(C[np.arange(n), match] - u - v0[match] -
                             (C[np.arange(n)] - v0[None, :]).min(axis=1) + u) < 1e-12))
    assert 0 < kept < n  # a warm start: part of the matching survives
    m2, u2, v2, it_warm = assignment(rows2, cols2, cost2, v0, match=match)
    assert check_optimality(rows2, cols2, cost2, m2, u2, v2, tol=1e-11) == pytest.approx(best, rel=1e-12)


def test_warm_matching_may_hold_anything():
    """Entries of the warm matching that are no edge, not tight, or repeated are dropped."""
    rng = np.random.default_rng(3)
    n = 60
    C = rng.random((n, n))
    rows, cols, cost = complete(C)
    r, c = linear_sum_assignment(C)
    best = C[r, c].sum()
    sparse_keep = rng.random(n * n) < 0.3
    sparse_keep[np.arange(n) * n + c] = True
    for match in (rng.integers(0, n, n), np.zeros(n, dtype=np.int64), c.copy(),
                  rng.permutation(n), np.where(rng.random(n) < 0.5, -1, c),
                  np.full(n, -1), np.full(n, n + 5)):
        for R_, C_, K_ in ((rows, cols, cost), (rows[sparse_keep], cols[sparse_keep], cost[sparse_keep])):
            m2, u2, v2, _ = assignment(R_, C_, K_, rng.normal(size=n), match=match)
            assert check_optimality(R_, C_, K_, m2, u2, v2) == pytest.approx(best, abs=1e-12)
    # every row tight on column 0, and the warm matching sends them all there
    C0 = C.copy()
    C0[:, 0] = 0.0
    rows, cols, cost = complete(C0)
    r, c = linear_sum_assignment(C0)
    m2, u2, v2, _ = assignment(rows, cols, cost, np.zeros(n), match=np.zeros(n, dtype=np.int64))
    assert check_optimality(rows, cols, cost, m2, u2, v2) == pytest.approx(C0[r, c].sum(), abs=1e-12)


@pytest.mark.parametrize("stop", [1, 40, 150])
def test_partial_matching_then_completed_from_it(stop):
    """``stop_free``: a partial matching on tight edges with feasible duals; started
    from it (free rows marked -1), the solve completes to the optimum."""
    rng = np.random.default_rng(60 + stop)
    n = 300
    A, B = rng.normal(size=(n, 3)), rng.normal(size=(n, 3)) + 0.2
    C = cdist(A, B)
    rows, cols = _knn_graph(A, B, 3)
    key = np.unique(np.concatenate((rows * n + cols, np.arange(n) * n + rng.permutation(n))))
    rows, cols = key // n, key % n
    cost = C[rows, cols]
    match, u, v, _ = assignment(rows, cols, cost, np.zeros(n), stop_free=stop)
    free = match < 0
    assert 0 < free.sum() <= stop
    assert len(set(match[~free].tolist())) == (~free).sum()  # a matching
    rc = cost - u[rows] - v[cols]
    assert rc.min() >= -1e-12
    pos = np.searchsorted(rows * n + cols, np.flatnonzero(~free) * n + match[~free])
    assert np.abs(rc[pos]).max() <= 1e-12  # on tight edges
    full, uf, vf, _ = assignment(rows, cols, cost, np.zeros(n))
    best = check_optimality(rows, cols, cost, full, uf, vf)
    m2, u2, v2, _ = assignment(rows, cols, cost, v, match=match)
    assert check_optimality(rows, cols, cost, m2, u2, v2) == pytest.approx(best, rel=1e-12)


def test_geometric_ties_identical_and_duplicated_points():
    rng = np.random.default_rng(8)
    A = rng.normal(size=(200, 3))
    A[100:] = A[:100]  # every point twice
    rows, cols, cost = complete(cdist(A, A))
    match, u, v, _ = assignment(rows, cols, cost, np.zeros(200))
    assert check_optimality(rows, cols, cost, match, u, v) == pytest.approx(0.0, abs=1e-12)


def test_potentials_stay_balanced():
    """Potentials are kept at equal means: they do not drift with the number of iterations."""
    rng = np.random.default_rng(9)
    n = 3000
    A, B = rng.normal(size=(n, 3)), 1.2 * rng.normal(size=(n, 3)) + 3.0
    _, near = cKDTree(B).query(A, k=8)
    rows = np.concatenate((np.repeat(np.arange(n), 8), np.arange(n)))
    cols = np.concatenate((near.ravel(), rng.permutation(n)))  # planted: always feasible
    key = np.unique(rows * n + cols)
    rows, cols = key // n, key % n
    cost = np.linalg.norm(A[rows] - B[cols], axis=1)
    match, u, v, iterations = assignment(rows, cols, cost, np.zeros(n))
    assert iterations > 10
    assert u.mean() == pytest.approx(v.mean(), abs=1e-9)
    check_optimality(rows, cols, cost, match, u, v)


def test_no_perfect_matching_raises():
    rows = np.array([0, 1, 2, 2])
    cols = np.array([0, 0, 1, 2])  # rows 0 and 1 both need column 0
    with pytest.raises(RuntimeError, match="no perfect matching"):
        assignment(rows, cols, np.ones(4), np.zeros(3))


def test_a_row_or_column_without_edges_is_rejected():
    with pytest.raises(ValueError, match="every row and column"):
        assignment(np.array([0, 0]), np.array([0, 1]), np.ones(2), np.zeros(2))
