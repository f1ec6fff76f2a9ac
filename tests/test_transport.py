"""Exact transport: sparse certified solver against dense POT and brute force."""

from __future__ import annotations

import itertools
import zlib
import warnings

import numpy as np
import pytest
from scipy.spatial.distance import cdist

from pcsel import _primal_dual, _sparse_mcf, transport

from . import mcf_oracles
from pcsel.errors import ParameterError, SolverError
from pcsel.transport import TransportPlan, TransportWarning, mcf_distance, transport_plan

REL = 1e-9  # promised agreement of the sparse and dense optimum
MARGINAL = 1e-12


def sphere(n, rng, radius=1.0):
    x = rng.normal(size=(n, 3))
    return radius * x / np.linalg.norm(x, axis=1, keepdims=True)


def ellipsoid(n, rng, axes=(1.2, 0.9, 1.0), shift=(0.3, 0.1, 0.0)):
    return sphere(n, rng) * np.asarray(axes) + np.asarray(shift)


def check_plan(plan: TransportPlan, A, B, a, b):
    """Marginals, non-negativity and the reported cost of a plan."""
    assert plan.rows.dtype == np.int64 and plan.cols.dtype == np.int64
    assert np.all(plan.mass >= 0)
    row_sum = np.bincount(plan.rows, weights=plan.mass, minlength=plan.n)
    col_sum = np.bincount(plan.cols, weights=plan.mass, minlength=plan.m)
    np.testing.assert_allclose(row_sum, a, rtol=0, atol=MARGINAL)
    np.testing.assert_allclose(col_sum, b, rtol=0, atol=MARGINAL)
    edge = np.linalg.norm(A[plan.rows] - B[plan.cols], axis=1)
    assert plan.cost == pytest.approx(np.dot(plan.mass, edge) / plan.mass.sum(), rel=1e-12)


def uniform(n, m):
    return np.full(n, 1.0 / n), np.full(m, 1.0 / m)


CASES = {
    "sphere-ellipsoid": lambda rng: (sphere(1100, rng), ellipsoid(1100, rng)),
    "sphere-ellipsoid-n!=m": lambda rng: (sphere(1100, rng), ellipsoid(900, rng)),
    "gaussians": lambda rng: (rng.normal(size=(1000, 3)), 1.1 * rng.normal(size=(1000, 3)) + 0.5),
    "gaussians-n!=m": lambda rng: (rng.normal(size=(800, 3)), rng.normal(size=(1100, 3)) + 0.3),
    "far-apart": lambda rng: (sphere(900, rng), sphere(900, rng) + [5.0, 0.0, 0.0]),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_sparse_equals_dense(name):
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    A, B = CASES[name](rng)
    dense = transport_plan(A, B, method="dense")
    sparse = transport_plan(A, B, method="sparse")
    assert sparse.method == "sparse" and sparse.certified
    assert sparse.cost == pytest.approx(dense.cost, rel=REL)
    check_plan(sparse, A, B, *uniform(len(A), len(B)))
    # the certificate itself: reduced costs over all pairs
    R = cdist(A, B) - sparse.u[:, None] - sparse.v[None, :]
    assert R.min() > -1e-9


def test_sparse_coarse_guided_path():
    """Above the coarse size the candidate graph follows a coarse exact plan."""
    rng = np.random.default_rng(7)
    A, B = sphere(2600, rng), ellipsoid(2400, rng)
    assert min(len(A), len(B)) > transport.SPARSE_COARSE
    dense = transport_plan(A, B, method="dense")
    sparse = transport_plan(A, B, method="sparse")
    assert sparse.certified and sparse.method == "sparse"
    assert sparse.cost == pytest.approx(dense.cost, rel=REL)
    check_plan(sparse, A, B, *uniform(len(A), len(B)))


@pytest.mark.parametrize("name", ["sphere-ellipsoid", "gaussians", "far-apart"])
def test_assignment_starts_with_the_primal_dual_solver(monkeypatch, name):
    """Equal sizes, uniform masses: the first two solves are primal-dual (the second from
    the first's matching), the optimum the dense one."""
    monkeypatch.setattr(_sparse_mcf, "PRIMAL_DUAL_MIN", 1100)
    rng = np.random.default_rng(zlib.crc32(name.encode()) + 1)
    A, B = {"sphere-ellipsoid": lambda: (sphere(1200, rng), ellipsoid(1200, rng)),
            "gaussians": lambda: (rng.normal(size=(1200, 3)), 1.1 * rng.normal(size=(1200, 3))),
            "far-apart": lambda: (sphere(1200, rng), sphere(1200, rng) + [5.0, 0.0, 0.0])}[name]()
    calls = []
    real = _primal_dual.assignment

    def spy(*args, **kw):
        calls.append((args[0].size, kw.get("match")))
        return real(*args, **kw)

    monkeypatch.setattr(_primal_dual, "assignment", spy)
    sparse = transport_plan(A, B, method="sparse")
    # these need more than one round; the third and later ones warm in the network simplex
    assert len(calls) == _sparse_mcf.PRIMAL_DUAL_ROUNDS == 2
    assert calls[0][1] is None  # the second starts from the first's matching, on more edges
    assert calls[1][1] is not None and calls[1][0] > calls[0][0]
    assert sparse.certified and sparse.method == "sparse"
    dense = transport_plan(A, B, method="dense")
    assert sparse.cost == pytest.approx(dense.cost, rel=REL)
    check_plan(sparse, A, B, *uniform(1200, 1200))
    R = cdist(A, B) - sparse.u[:, None] - sparse.v[None, :]
    assert R.min() > -1e-9


@pytest.mark.parametrize("name", ["gaussians", "identical"])
def test_partial_first_round_is_completed_before_certifying(monkeypatch, name):
    """A first primal-dual round that stops with free rows never certifies itself: the
    second completes the matching (also when the scan adds nothing), then the proof."""
    monkeypatch.setattr(_sparse_mcf, "PRIMAL_DUAL_MIN", 1100)
    monkeypatch.setattr(_sparse_mcf, "PRIMAL_DUAL_FIRST_FREE", 0.4)
    rng = np.random.default_rng(33)
    A = rng.normal(size=(1200, 3))
    B = A.copy() if name == "identical" else 1.1 * rng.normal(size=(1200, 3)) + 0.2
    calls = []
    real = _primal_dual.assignment

    def spy(*args, **kw):
        out = real(*args, **kw)
        calls.append(int((out[0] < 0).sum()))
        return out

    monkeypatch.setattr(_primal_dual, "assignment", spy)
    sparse = transport_plan(A, B, method="sparse")
    assert calls[0] > 0 and calls[-1] == 0 and len(calls) == 2
    assert sparse.certified and sparse.method == "sparse"
    if name == "identical":
        assert sparse.cost == pytest.approx(0.0, abs=1e-12)
    else:
        assert sparse.cost == pytest.approx(transport_plan(A, B, method="dense").cost, rel=REL)
    check_plan(sparse, A, B, *uniform(1200, 1200))


def test_partial_first_round_without_additions_is_still_completed(monkeypatch):
    """Even when the scan after a partial first round adds nothing, the matching is
    completed (second round on the same graph) before anything is certified."""
    monkeypatch.setattr(_sparse_mcf, "PRIMAL_DUAL_MIN", 1100)
    monkeypatch.setattr(_sparse_mcf, "PRIMAL_DUAL_FIRST_FREE", 0.4)
    real_scan = _sparse_mcf.Certificate.scan
    scans = []

    def first_adds_nothing(self, u, v, tol):
        worst, r, c = real_scan(self, u, v, tol)
        scans.append(r.size)
        if len(scans) == 1:
            return worst, r[:0], c[:0]
        return worst, r, c

    monkeypatch.setattr(_sparse_mcf.Certificate, "scan", first_adds_nothing)
    rng = np.random.default_rng(34)
    A, B = rng.normal(size=(1200, 3)), 1.1 * rng.normal(size=(1200, 3)) + 0.2
    sparse = transport_plan(A, B, method="sparse")
    assert len(scans) >= 2
    assert sparse.certified and sparse.method == "sparse"
    assert sparse.cost == pytest.approx(transport_plan(A, B, method="dense").cost, rel=REL)
    check_plan(sparse, A, B, *uniform(1200, 1200))


def test_primal_dual_first_solve_from_a_previous_window(monkeypatch):
    """A warm start (the previous window's source potentials) seeds the primal-dual solve."""
    monkeypatch.setattr(_sparse_mcf, "PRIMAL_DUAL_MIN", 1100)
    rng = np.random.default_rng(28)
    A = sphere(1200, rng)
    B1, B2 = ellipsoid(1200, rng), ellipsoid(1200, rng, shift=(0.35, 0.1, 0.0))
    prev = transport_plan(A, B1, method="sparse")
    warm = transport_plan(A, B2, method="sparse", warm_start=prev)
    dense = transport_plan(A, B2, method="dense")
    assert warm.certified and warm.cost == pytest.approx(dense.cost, rel=REL)
    check_plan(warm, A, B2, *uniform(1200, 1200))


def test_offset_potentials_do_not_loosen_the_certificate(monkeypatch):
    """A solve returning its duals shifted by thousands (u + c, v - c) changes nothing.

    The network simplex was seen to do so (c ~ 8000 on clouds of extent 3).
    The certificate's tolerances scale with the potentials' size, so unless
    they are re-centred they grow 1000x: seen, a -1.6e-7 violation let
    through the scan and a failed certificate (dense fallback) at 5000 points,
    or a certificate 1000x looser than promised.
    """
    rng = np.random.default_rng(29)
    A, B = sphere(2500, rng), ellipsoid(2300, rng)
    real = _sparse_mcf._network_simplex
    seen = []

    def offset_first(a, b, rows, cols, cost, u0, v0):
        if u0 is not None:  # warm starts are handed over re-centred, as POT mostly returns them
            c = 0.5 * (v0.mean() - u0.mean())
            u0, v0 = u0 + c, v0 - c
        fs, ft, fv, u, v, code = real(a, b, rows, cols, cost, u0, v0)
        seen.append(rows.size)
        if len(seen) == 1:
            u, v = u + 8000.0, v - 8000.0
        return fs, ft, fv, u, v, code

    monkeypatch.setattr(_sparse_mcf, "_network_simplex", offset_first)
    monkeypatch.setattr(transport, "SPARSE_COARSE", 10**6)  # one level: the first call is ours
    with warnings.catch_warnings():
        warnings.simplefilter("error", TransportWarning)
        plan = transport_plan(A, B, method="sparse")
    assert plan.certified and len(seen) > 1
    assert plan.cost == pytest.approx(transport_plan(A, B, method="dense").cost, rel=REL)
    assert np.abs(plan.u).max() < 100 and 0.0 <= plan.gap <= 1e-9 * plan.cost


@pytest.mark.parametrize("scale, offset", [(1e-6, 0.0), (1e-6, 3e-5), (1.0, 1e6), (1e4, 0.0)])
@pytest.mark.parametrize("n, m", [(3500, 3500), (2500, 2300)])  # primal-dual / simplex first
def test_sparse_is_scale_and_translation_invariant(scale, offset, n, m):
    """Clouds of extent 1e-6 (a microscopy volume in metres), far from the origin, or huge.

    The solve runs on the clouds centred and scaled to extent 1, and reports
    in the input's units: the same plan, cost and potentials times the
    scale. Unscaled, the simplex's absolute pricing tolerance left in-graph
    violations of 1e-5 relative at extent 1e-6 and the certificate failed.
    """
    rng = np.random.default_rng(n + m)
    A, B = sphere(n, rng), ellipsoid(m, rng)
    ref = transport_plan(A, B, method="sparse")
    with warnings.catch_warnings():
        warnings.simplefilter("error", TransportWarning)
        plan = transport_plan(A * scale + offset, B * scale + offset, method="sparse")
    assert plan.method == "sparse" and plan.certified
    assert plan.cost == pytest.approx(ref.cost * scale, rel=1e-9)
    assert 0.0 <= plan.gap <= 1e-9 * plan.cost
    check_plan(plan, A * scale + offset, B * scale + offset, *uniform(n, m))
    rows = rng.choice(n, 300, replace=False)  # the certificate, in the input's units
    R = cdist(A[rows] * scale + offset, B * scale + offset) - plan.u[rows, None] - plan.v[None, :]
    assert R.min() > -1e-9 * scale


@pytest.mark.parametrize("method", ["dense", "sparse"])
def test_translation_costs_its_length(method):
    rng = np.random.default_rng(3)
    A = sphere(800, rng)
    shift = np.array([0.3, -1.2, 0.4])
    plan = transport_plan(A, A + shift, method=method)
    assert plan.cost == pytest.approx(np.linalg.norm(shift), rel=1e-10)
    check_plan(plan, A, A + shift, *uniform(800, 800))


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 6])
@pytest.mark.parametrize("method", ["dense", "sparse"])
def test_brute_force_permutations(n, method):
    rng = np.random.default_rng(100 + n)
    A, B = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    C = cdist(A, B)
    best = min(C[np.arange(n), list(p)].sum() for p in itertools.permutations(range(n))) / n
    plan = transport_plan(A, B, method=method)
    assert plan.cost == pytest.approx(best, rel=1e-12)
    check_plan(plan, A, B, *uniform(n, n))


@pytest.mark.parametrize("n, m", [(1, 1), (1, 7), (9, 1), (2, 5)])
@pytest.mark.parametrize("method", ["dense", "sparse"])
def test_tiny_unequal_sizes(n, m, method):
    rng = np.random.default_rng(n * 10 + m)
    A, B = rng.normal(size=(n, 3)), rng.normal(size=(m, 3))
    plan = transport_plan(A, B, method=method)
    ref = transport_plan(A, B, method="dense")
    assert plan.cost == pytest.approx(ref.cost, rel=1e-12)
    check_plan(plan, A, B, *uniform(n, m))
    if n == 1:
        assert plan.cost == pytest.approx(np.linalg.norm(B - A[0], axis=1).mean(), rel=1e-12)


@pytest.mark.parametrize("method", ["dense", "sparse"])
def test_identical_clouds_cost_zero(method):
    rng = np.random.default_rng(5)
    A = sphere(700, rng)
    plan = transport_plan(A, A.copy(), method=method)
    assert plan.cost == pytest.approx(0.0, abs=1e-15)
    check_plan(plan, A, A, *uniform(700, 700))


@pytest.mark.parametrize("method", ["dense", "sparse"])
def test_duplicate_points(method):
    rng = np.random.default_rng(6)
    base = rng.normal(size=(60, 3))
    A = np.repeat(base, 5, axis=0)  # every point five times
    B = rng.normal(size=(250, 3))
    plan = transport_plan(A, B, method=method)
    ref = transport_plan(A, B, method="dense")
    assert plan.cost == pytest.approx(ref.cost, rel=REL)
    check_plan(plan, A, B, *uniform(300, 250))


@pytest.mark.parametrize("n, m", [(600, 450), (450, 600), (500, 500)])
def test_integer_measure_sparse_equals_dense(n, m):
    rng = np.random.default_rng(n + m)
    A, B = sphere(n, rng), ellipsoid(m, rng)
    dense = transport_plan(A, B, measure="integer", seed=4, method="dense")
    sparse = transport_plan(A, B, measure="integer", seed=4, method="sparse")
    assert sparse.certified
    assert sparse.cost == pytest.approx(dense.cost, rel=REL)
    a, b = transport._integer_masses(n, m, 4)
    total = max(n, m)
    check_plan(sparse, A, B, a / total, b / total)


def test_integer_measure_equal_sizes_is_uniform():
    rng = np.random.default_rng(8)
    A, B = sphere(300, rng), ellipsoid(300, rng)
    assert mcf_distance(A, B, measure="integer", method="sparse") == pytest.approx(
        mcf_distance(A, B, method="sparse"), rel=1e-12)


def test_uncertified_sparse_falls_back_to_dense(monkeypatch):
    """A certificate that never holds: the dense solver answers, loudly."""
    rng = np.random.default_rng(9)
    A, B = sphere(400, rng), ellipsoid(350, rng)

    def never(self, u, v, tol):
        return -1.0, np.array([0]), np.array([0])

    monkeypatch.setattr(_sparse_mcf.Certificate, "scan", never)
    with pytest.warns(TransportWarning, match="could not certify"):
        plan = transport_plan(A, B, method="sparse")
    assert plan.method == "dense-fallback" and plan.certified
    assert plan.cost == pytest.approx(transport_plan(A, B, method="dense").cost, rel=1e-12)
    check_plan(plan, A, B, *uniform(400, 350))


def test_fallback_that_cannot_fit_raises(monkeypatch):
    rng = np.random.default_rng(10)
    A, B = sphere(200, rng), ellipsoid(200, rng)
    monkeypatch.setattr(_sparse_mcf.Certificate, "scan",
                        lambda self, u, v, tol: (-1.0, np.array([0]), np.array([0])))
    monkeypatch.setattr(transport, "available_memory", lambda: 1000)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", TransportWarning)
        with pytest.raises(SolverError, match="memory"):
            transport_plan(A, B, method="sparse")


def test_certificate_detects_wrong_potentials():
    rng = np.random.default_rng(11)
    A, B = sphere(300, rng), ellipsoid(300, rng)
    plan = transport_plan(A, B, method="dense")
    worst, rows, cols = mcf_oracles.certify(A, B, plan.u, plan.v, 1e-9)
    assert worst > -1e-9 and rows.size == 0
    worst, rows, cols = mcf_oracles.certify(A, B, plan.u + 0.5, plan.v, 1e-9)
    assert worst < -0.4 and rows.size > 0
    R = cdist(A, B) - plan.u[:, None] - 0.5 - plan.v[None, :]
    assert np.all(R[rows, cols] < -1e-9)


@pytest.mark.parametrize("linear", [True, False])
@pytest.mark.parametrize("shift", [0.0, 1e-3, 0.1])
@pytest.mark.parametrize("source_cells", [16, 128])  # the solver's source cells are larger
def test_pruned_certificate_finds_the_same_violations(monkeypatch, shift, source_cells, linear):
    """Skipping cell pairs by their bounds loses no violating row or column."""
    monkeypatch.setattr(_sparse_mcf, "LINEAR_BOUND", linear)
    rng = np.random.default_rng(14)
    A, B = sphere(700, rng), ellipsoid(600, rng)
    plan = transport_plan(A, B, method="dense")
    u = plan.u + shift * rng.normal(size=700)
    R = cdist(A, B) - u[:, None] - plan.v[None, :]
    worst, rows, cols = mcf_oracles.certify_pruned(
        A, B, u, plan.v, 1e-9, _sparse_mcf.make_cells(A, source_cells), _sparse_mcf.make_cells(B))
    assert set(rows.tolist()) == set(np.flatnonzero(R.min(axis=1) < -1e-9).tolist())
    assert set(cols.tolist()) >= set(np.flatnonzero(R.min(axis=0) < -1e-9).tolist())
    if shift == 0.0:
        assert rows.size == 0
    else:
        assert worst == pytest.approx(R.min(), abs=1e-12)
        assert np.all(R[rows, cols] < -1e-9)


def test_cells_partition_the_cloud():
    rng = np.random.default_rng(15)
    X = rng.normal(size=(1000, 3))
    cells = _sparse_mcf.make_cells(X, leafsize=16)
    assert np.array_equal(np.sort(cells.order), np.arange(1000))
    assert np.diff(cells.start).max() <= 16
    cell_of = cells.cell_of
    dist = np.linalg.norm(X - cells.center[cell_of], axis=1)
    assert np.all(dist <= cells.radius[cell_of])


@pytest.mark.parametrize("method", ["dense", "sparse"])
def test_warm_start_gives_the_same_optimum(method):
    rng = np.random.default_rng(12)
    A, B = sphere(900, rng), ellipsoid(900, rng)
    B2 = B + 0.01 * rng.normal(size=B.shape)  # the next, similar problem
    first = transport_plan(A, B, method=method)
    assert first.u.shape == (900,) and first.v.shape == (900,)
    cold = transport_plan(A, B2, method=method)
    warm = transport_plan(A, B2, method=method, warm_start=first)
    assert warm.cost == pytest.approx(cold.cost, rel=REL) and warm.certified
    check_plan(warm, A, B2, *uniform(900, 900))
    # a plan of other sizes is ignored, not an error
    other = transport_plan(A[:50], B[:40], method=method)
    assert transport_plan(A, B2, method=method, warm_start=other).cost == pytest.approx(
        cold.cost, rel=REL)


def test_auto_picks_dense_small_and_sparse_large(monkeypatch):
    rng = np.random.default_rng(13)
    A, B = sphere(300, rng), ellipsoid(300, rng)
    assert transport_plan(A, B).method == "dense"
    monkeypatch.setattr(transport, "AUTO_DENSE_MAX_SIDE", 100)
    plan = transport_plan(A, B)
    assert plan.method == "sparse" and plan.certified
    # the smaller cloud decides, whatever the other's size
    C = ellipsoid(450, rng)
    monkeypatch.setattr(transport, "AUTO_DENSE_MAX_SIDE", 300)
    assert transport_plan(A, C).method == "dense"
    assert transport_plan(C[:301], C).method == "sparse"
    # ... unless the dense problem would not fit in memory
    monkeypatch.setattr(transport, "available_memory", lambda: 1000)
    assert transport_plan(A, C).method == "sparse"


def test_bad_parameters():
    A = np.zeros((3, 3))
    with pytest.raises(ParameterError, match="'method'"):
        transport_plan(A, A, method="greedy")
    with pytest.raises(ParameterError, match="'warm_start'"):
        transport_plan(A, A, warm_start=(np.zeros(3), np.zeros(3)))


def test_north_west_support_is_feasible():
    a_units = np.array([3, 1, 2], dtype=np.int64)
    b_units = np.array([2, 2, 2], dtype=np.int64)
    r, c = _sparse_mcf._north_west_edges(np.array([2, 0, 1]), np.array([1, 2, 0]),
                                         a_units, b_units)
    # order a: 2(2) 0(3) 1(1); order b: 1(2) 2(2) 0(2)
    assert list(zip(r.tolist(), c.tolist())) == [(2, 1), (0, 2), (0, 0), (1, 0)]


def test_sparse_reports_a_small_proven_gap():
    """The plan's gap bound holds against the dense optimum and is tiny."""
    rng = np.random.default_rng(21)
    A, B = sphere(1500, rng), ellipsoid(1300, rng)
    dense = transport_plan(A, B, method="dense")
    sparse = transport_plan(A, B, method="sparse")
    assert dense.gap == 0.0
    assert 0.0 <= sparse.gap <= 1e-10 * sparse.cost
    assert sparse.cost - dense.cost <= sparse.gap + 1e-15


def _with_rounding_violation(real, amount):
    """Certificate.scan that also reports a plan edge (in the graph) as violating by ``amount``."""
    def fake(self, u, v, tol):
        worst, r, c = real(self, u, v, tol)
        # pair (i, j) = argmin_j of row 0: it is in the graph (a nearest neighbour)
        A, B = self.As[np.argsort(self.ca.order)], self.Bs[np.argsort(self.cb.order)]
        j = int(np.argmin(np.linalg.norm(B - A[0], axis=1)))
        return min(worst, -amount), np.append(r, 0), np.append(c, j)
    return fake


def test_rounding_on_graph_edges_does_not_stall(monkeypatch):
    """A tiny negative reduced cost on an edge the simplex already priced is rounding.

    At 20k points the certificate used to re-add such a pair forever and fall
    back to the dense solver (13 GiB); now it is accepted and bounded.
    """
    rng = np.random.default_rng(22)
    A, B = sphere(900, rng), ellipsoid(800, rng)
    ref = transport_plan(A, B, method="dense")
    monkeypatch.setattr(_sparse_mcf.Certificate, "scan",
                        _with_rounding_violation(_sparse_mcf.Certificate.scan, 2.2e-10))
    with warnings.catch_warnings():
        warnings.simplefilter("error", TransportWarning)
        plan = transport_plan(A, B, method="sparse")
    assert plan.method == "sparse" and plan.certified
    assert plan.cost == pytest.approx(ref.cost, rel=REL)
    assert plan.gap >= 2.2e-10  # the accepted violation is in the bound
    check_plan(plan, A, B, *uniform(900, 800))


def test_large_violation_on_graph_edge_is_not_rounding(monkeypatch):
    rng = np.random.default_rng(23)
    A, B = sphere(500, rng), ellipsoid(450, rng)
    monkeypatch.setattr(_sparse_mcf.Certificate, "scan",
                        _with_rounding_violation(_sparse_mcf.Certificate.scan, 1e-3))
    with pytest.warns(TransportWarning, match="could not certify"):
        plan = transport_plan(A, B, method="sparse")
    assert plan.method == "dense-fallback"


def test_multiscale_levels_give_the_dense_optimum(monkeypatch):
    """Three levels (2400 -> 600 -> 150 dense) guide the graph; the optimum is exact."""
    monkeypatch.setattr(transport, "SPARSE_COARSE", 150)
    rng = np.random.default_rng(24)
    A, B = sphere(2400, rng), ellipsoid(2200, rng)
    calls = []
    real = _sparse_mcf.solve_sparse

    def spy(A, B, *args, **kw):
        calls.append(A.shape[0])
        return real(A, B, *args, **kw)

    monkeypatch.setattr(_sparse_mcf, "solve_sparse", spy)
    sparse = transport_plan(A, B, method="sparse")
    assert calls == [2400, 600]  # the 600-point level is solved sparse, 150 densely
    dense = transport_plan(A, B, method="dense")
    assert sparse.certified and sparse.method == "sparse"
    assert sparse.cost == pytest.approx(dense.cost, rel=REL)
    check_plan(sparse, A, B, *uniform(2400, 2200))


@pytest.mark.parametrize("kind", ["gaussians", "surfaces", "same-cloud"])
def test_linear_cell_bound_is_a_lower_bound(kind):
    """The supporting-hyperplane bound of every cell pair is below its true minimum
    reduced cost (brute force), and tighter than the ball bound on most far pairs."""
    rng = np.random.default_rng(31)
    if kind == "gaussians":
        A, B = rng.normal(size=(900, 3)) * 0.2, rng.normal(size=(800, 3)) * 0.25 + 0.1
    elif kind == "surfaces":
        A, B = sphere(900, rng) * 0.4, ellipsoid(800, rng) * 0.4
    else:  # identical cells: coinciding centres
        A = rng.normal(size=(800, 3)) * 0.3
        B = A.copy()
    ca, cb = _sparse_mcf.make_cells(A, 64), _sparse_mcf.make_cells(B)
    cert = _sparse_mcf.Certificate(A, B, ca, cb)
    plan = transport_plan(A, B, method="dense")
    u = plan.u + 0.01 * rng.normal(size=len(A)) + 3.0
    v = plan.v + 0.01 * rng.normal(size=len(B)) - 3.0
    u_s, v_s = u[ca.order], v[cb.order]
    dist = cdist(ca.center, cb.center)
    H = cert._linear_bound(0, ca.start.size - 1, u_s, v_s, dist)
    R = cdist(cert.As, cert.Bs) - u_s[:, None] - v_s[None, :]
    true_min = np.minimum.reduceat(np.minimum.reduceat(R, ca.start[:-1], axis=0),
                                   cb.start[:-1], axis=1)
    assert not np.isnan(H).any()
    assert np.all(H <= true_min + 1e-12)
    e = np.maximum.reduceat(cert.da + u_s, ca.start[:-1])
    f = np.maximum.reduceat(cert.db + v_s, cb.start[:-1])
    ball = dist - e[:, None] - f[None, :]
    far = dist > 2 * (ca.radius[:, None] + cb.radius[None, :])
    assert far.sum() > 100
    assert np.mean(H[far] > ball[far]) > 0.9
    if kind == "same-cloud":
        assert (dist == 0).sum() > 0 and np.isneginf(H[dist == 0]).all()  # some cells coincide


@pytest.mark.parametrize("linear", [True, False])
@pytest.mark.parametrize("dense_per_cell", [0, 10**9])  # cdist blocks / gathered batches
@pytest.mark.parametrize("source_cells", [16, 128])
def test_incremental_scans_are_each_a_full_proof(monkeypatch, dense_per_cell, source_cells, linear):
    """Kept cell-pair bounds under moving potentials lose no violation, up or down.

    Each scan of one Certificate, after potentials that moved (by a constant
    too, which the duals are defined up to), must find the same violating
    rows and columns as a brute-force scan of the whole matrix, and its
    worst value must be the true minimum whenever that is negative.
    """
    monkeypatch.setattr(_sparse_mcf.Certificate, "DENSE_PER_CELL", dense_per_cell)
    monkeypatch.setattr(_sparse_mcf.Certificate, "BATCH", 5000)  # several batches
    monkeypatch.setattr(_sparse_mcf, "LINEAR_BOUND", linear)  # kept from the first scan
    rng = np.random.default_rng(25)
    A, B = sphere(600, rng), ellipsoid(500, rng)
    plan = transport_plan(A, B, method="dense")
    D = cdist(A, B)
    cert = _sparse_mcf.Certificate(A, B, _sparse_mcf.make_cells(A, source_cells),
                                   _sparse_mcf.make_cells(B))
    u, v = plan.u.copy(), plan.v.copy()
    evaluated = []
    for step in range(8):
        worst, rows, cols = cert.scan(u, v, 1e-9)
        evaluated.append(cert.evaluated)
        R = D - u[:, None] - v[None, :]
        assert set(rows.tolist()) == set(np.flatnonzero(R.min(axis=1) < -1e-9).tolist()), step
        assert set(cols.tolist()) == set(np.flatnonzero(R.min(axis=0) < -1e-9).tolist()), step
        assert np.all(R[rows, cols] < -1e-9)
        if R.min() < -1e-9:
            assert worst == pytest.approx(R.min(), abs=1e-12)
        # move: a few potentials up (violations), some down, and a constant
        c = rng.normal() * (step % 3 != 2)
        du = np.zeros(600)
        pick = rng.choice(600, size=5, replace=False)
        du[pick] = rng.uniform(0, 0.02, size=5)
        du -= 0.001 * rng.random(600) * (step % 2)
        u, v = u + du + c, v - c
    assert evaluated[0] == 0 or min(evaluated[1:]) < evaluated[0]  # the kept bounds prune


def test_warm_start_from_a_window_with_another_target():
    """The previous window shares the source: its u alone warm-starts, same optimum."""
    rng = np.random.default_rng(26)
    A = sphere(2100, rng)
    B1, B2 = ellipsoid(2300, rng), ellipsoid(2050, rng, shift=(0.35, 0.1, 0.0))
    prev = transport_plan(A, B1, method="sparse")
    cold = transport_plan(A, B2, method="sparse")
    warm = transport_plan(A, B2, method="sparse", warm_start=prev)
    assert warm.certified and warm.cost == pytest.approx(cold.cost, rel=REL)
    check_plan(warm, A, B2, *uniform(2100, 2050))


@pytest.mark.slow
@pytest.mark.parametrize("n, m", [(20_000, 20_000), (20_000, 17_000)])
def test_sparse_certified_at_20k(n, m):
    """20k points per cloud: certified without the dense fallback (which needs ~13 GiB)."""
    rng = np.random.default_rng(n - m)
    A, B = sphere(n, rng), ellipsoid(m, rng)
    with warnings.catch_warnings():
        warnings.simplefilter("error", TransportWarning)
        plan = transport_plan(A, B, method="sparse")
    assert plan.method == "sparse" and plan.certified
    assert 0.0 <= plan.gap <= 1e-9 * plan.cost
    check_plan(plan, A, B, *uniform(n, m))
    # spot-check the certificate on random rows with brute force
    rows = rng.choice(n, 200, replace=False)
    R = cdist(A[rows], B) - plan.u[rows, None] - plan.v[None, :]
    assert R.min() > -1e-9


@pytest.mark.slow
@pytest.mark.parametrize("n, m", [(10_000, 10_000), (10_000, 8_000)])
def test_sparse_equals_dense_10k(n, m):
    rng = np.random.default_rng(n + m)
    A, B = sphere(n, rng), ellipsoid(m, rng)
    dense = transport_plan(A, B, method="dense")
    sparse = transport_plan(A, B, method="sparse")
    assert sparse.certified and sparse.cost == pytest.approx(dense.cost, rel=REL)
    check_plan(sparse, A, B, *uniform(n, m))
