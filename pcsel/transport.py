"""Minimum-cost-flow (exact optimal transport) distance and plan between clouds.

Sec. 4 of the paper, "Minimum Cost Flow Distance": sources are the points of
``A``, targets the points of ``B``, every pair is an edge whose cost is the
*Euclidean* (not squared) distance. pcsel solves the balanced problem between
the uniform measures on the two clouds (``measure="uniform"``, each point of
``A`` carries ``1/n``, each of ``B`` ``1/m``); the distance is the plan's total
cost, so a cloud and its translate by ``v`` are ``|v|`` apart.

The paper's own integer variant (``measure="integer"``) gives every point mass
1 and spreads the surplus of the larger set at random (seeded) over the
smaller one; its distance is the total cost divided by the total mass so that
both variants are in length units.

Two exact solvers share one result type. ``"dense"`` runs POT's network
simplex on the full ``n x m`` cost matrix (``O(n m)`` memory, ~20 s and 3 GB
at 10k x 10k). ``"sparse"`` (see :mod:`pcsel._sparse_mcf`) solves on a
candidate graph of ``O((n + m) k)`` edges and then *proves* the plan optimal
over all ``n m`` pairs with the dual potentials (a blocked scan of reduced
costs, adding violating pairs and re-solving until none is left); a plan is
``certified`` only when that proof holds. When it cannot be reached in the
round budget, the dense solver takes over with a :class:`TransportWarning`
(``method="dense-fallback"``), and a :class:`~pcsel.errors.SolverError` is
raised when even that would not fit in memory.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
import ot
from scipy.spatial.distance import cdist

from . import _sparse_mcf
from .errors import InputError, ParameterError, SolverError, available_memory, check_choice

__all__ = ["TransportPlan", "TransportWarning", "transport_plan", "mcf_distance", "as_cloud"]

#: Iteration cap handed to the network simplex. POT's default (1e5) returns a
#: sub-optimal plan from ~5k points with only a warning; this is large enough
#: for 50k x 50k and every result code is checked anyway.
NUM_ITER_MAX = 10**9

#: Bytes the dense solver needs per pair (cost matrix, plan, simplex arcs);
#: measured 3.3 GB peak at 10k x 10k.
DENSE_BYTES_PER_PAIR = 40
#: Sparse solve-and-certify rounds before falling back to the dense solver.
#: Later rounds are cheap (warm re-solves, scans proven mostly by kept
#: cell-pair bounds); unguided one-to-many problems were seen to need 11-12.
MAX_ROUNDS = 30
#: Nearest neighbours per point (raw and centred clouds, both ways) in the
#: sparse solver's first candidate graph. Measured (process CPU time): 2
#: against 1 is 2.5 s against 2.75 s at 10k x 10k points and the same
#: (4.94 s against 4.99 s summed) on six pipeline-sized problems of
#: 1469-6000 points; 3 is slower again (2.76 s at 10k).
SPARSE_K = 2
#: Points per cloud of the coarsest (dense) problem of the multiscale guide.
SPARSE_COARSE = 500
#: Size ratio between consecutive levels of the multiscale guide.
SPARSE_FACTOR = 4
#: ``method="auto"`` uses the dense solver while the smaller cloud has at
#: most this many points (and the dense problem fits in memory), the
#: certified sparse solver above: exactly where the sparse solver's
#: multiscale guide starts (:func:`pcsel._sparse_mcf.guide_floor`), since without
#: it the sparse solver is slower. Measured on 2 cores (process CPU time,
#: sphere vs ellipsoid): 1000 x 1000 dense 0.15 s, sparse 0.30 s;
#: 312 x 4042 dense 0.29 s, sparse 0.57 s (11 rounds); 1000 x 4096 dense
#: 0.96 s, sparse 1.36 s; above it sparse wins, unequal sizes too:
#: 1200 x 1200 dense 0.24 s, sparse 0.15 s; 1469 x 4096 dense 1.33 s, sparse
#: 0.58 s; 2000 x 2000 dense 0.70 s, sparse 0.24 s.
AUTO_DENSE_MAX_SIDE = _sparse_mcf.guide_floor(SPARSE_COARSE, SPARSE_FACTOR)  # 1000

_METHODS = ("auto", "dense", "sparse")


class TransportWarning(UserWarning):
    """The certified sparse solver gave up and the dense solver was used instead."""


@dataclass(frozen=True)
class TransportPlan:
    """The non-zero entries of an optimal transport plan between two clouds.

    Attributes
    ----------
    rows, cols : (K,) int64 ndarray
        Index of the source point in ``A`` and target point in ``B``.
    mass : (K,) float64 ndarray
        Mass moved along each entry (sums to 1 for the uniform measure).
    cost : float
        Total cost ``sum(mass * |A[rows] - B[cols]|) / sum(mass)``: the MCF
        distance, in the clouds' length unit.
    n, m : int
        Sizes of the two clouds.
    method : str
        Which solver produced the plan (``"dense"``, ``"sparse"``, ...).
    certified : bool
        True when optimality was proven (result code of the exact dense
        solver, or a dual certificate over all pairs for sparse solvers).
    u, v : (n,), (m,) float64 ndarray or None
        Dual potentials, when the solver returns them (used for warm starts).
    gap : float
        Proven upper bound on ``total cost - optimum`` (in the masses' units,
        i.e. relative to the distance for the uniform measure) from the dual
        certificate of the sparse solver: with every reduced cost
        ``>= -eps`` the gap is at most ``eps * total mass`` plus the plan's
        own primal-dual residual. 0.0 for the dense solver, whose optimality
        is its result code.
    """

    rows: np.ndarray
    cols: np.ndarray
    mass: np.ndarray
    cost: float
    n: int
    m: int
    method: str = "dense"
    certified: bool = True
    u: np.ndarray | None = field(default=None, repr=False)
    v: np.ndarray | None = field(default=None, repr=False)
    gap: float = 0.0

    def __len__(self) -> int:
        return int(self.rows.shape[0])


def as_cloud(points, name: str = "points") -> np.ndarray:
    """Return ``points`` as a C-contiguous (N, 3) float64 array, or raise."""
    try:
        arr = np.ascontiguousarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be an (N, 3) array of numbers: {exc}") from None
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"{name} must be an (N, 3) array of points, got shape {arr.shape}.")
    if arr.shape[0] == 0:
        raise InputError(f"{name} is empty: a cloud needs at least one point.")
    if not np.isfinite(arr).all():
        raise InputError(f"{name} contains NaN or infinite coordinates.")
    return arr


def _integer_masses(n: int, m: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Masses of the paper's integer variant: 1 per point, surplus spread at random."""
    a = np.ones(n)
    b = np.ones(m)
    rng = np.random.default_rng(seed)
    small, big = (a, m) if n < m else (b, n)
    surplus = big - small.shape[0]
    if surplus > 0:
        k = small.shape[0]
        small += surplus // k
        extra = surplus % k
        if extra:
            small[rng.choice(k, size=extra, replace=False)] += 1
    return a, b


def _dense_fits(n: int, m: int) -> bool:
    """True when the dense solver's ``n * m`` arrays fit in 80% of free memory."""
    return DENSE_BYTES_PER_PAIR * n * m <= 0.8 * available_memory()


def _warm_potentials(warm: TransportPlan | None, n: int, m: int):
    """``(u, v)`` of a previous plan of the same sizes, else ``None``."""
    if warm is None or warm.u is None or warm.v is None:
        return None
    if warm.n != n or warm.m != m:
        return None
    return (np.asarray(warm.u, dtype=np.float64), np.asarray(warm.v, dtype=np.float64))


def _warm_source(warm: TransportPlan | None, n: int):
    """Source potentials ``u`` of a previous plan over the same source cloud, else ``None``."""
    if warm is None or warm.u is None or warm.n != n:
        return None
    return np.asarray(warm.u, dtype=np.float64)


def _solve_dense(A: np.ndarray, B: np.ndarray, a: np.ndarray, b: np.ndarray,
                 potentials=None, method: str = "dense") -> TransportPlan:
    """Exact network simplex on the full Euclidean cost matrix (POT ``emd``)."""
    n, m = A.shape[0], B.shape[0]
    if not _dense_fits(n, m):
        raise SolverError(
            f"the dense transport solver needs ~{DENSE_BYTES_PER_PAIR * n * m / 2**30:.1f} GiB "
            f"for {n} x {m} points, more than the memory available."
        )
    M = cdist(A, B)  # Euclidean, 5x faster than ot.dist and not squared
    G, log = ot.emd(a, b, M, numItermax=NUM_ITER_MAX, log=True, potentials_init=potentials)
    code = int(log.get("result_code", 0))
    if code != 1:  # 1 == OPTIMAL in POT's network simplex
        raise SolverError(
            f"exact transport solver failed on {A.shape[0]} x {B.shape[0]} points "
            f"(result code {code}: {log.get('warning')})."
        )
    rows, cols = np.nonzero(G > 0)
    mass = G[rows, cols]
    total = float(mass.sum())
    cost = float(np.dot(mass, M[rows, cols]) / total)
    return TransportPlan(
        rows.astype(np.int64), cols.astype(np.int64), mass, cost,
        A.shape[0], B.shape[0], method, True,
        np.asarray(log["u"], dtype=np.float64), np.asarray(log["v"], dtype=np.float64),
    )


def _solve_sparse(A: np.ndarray, B: np.ndarray, a: np.ndarray, b: np.ndarray,
                  a_units: np.ndarray, b_units: np.ndarray,
                  warm: TransportPlan | None) -> TransportPlan:
    """Certified sparse solve; the dense solver (with a warning) when it gives up."""
    n, m = A.shape[0], B.shape[0]
    pot = _warm_potentials(warm, n, m)
    support = None
    if warm is not None and warm.n == n and warm.m == m:
        support = (warm.rows, warm.cols)
    warm_u = pot[0] if pot is not None else _warm_source(warm, n)
    sol = _sparse_mcf.solve_sparse(
        A, B, a, b, a_units, b_units, k=SPARSE_K, max_rounds=MAX_ROUNDS,
        warm_u=warm_u, warm_v=None if pot is None else pot[1],
        warm_support=support, coarse=SPARSE_COARSE, factor=SPARSE_FACTOR,
    )
    if not sol.certified:
        warnings.warn(
            f"the sparse transport solver could not certify optimality on {n} x {m} points "
            f"in {sol.rounds} rounds (worst reduced cost {sol.worst_reduced_cost:.3g}); "
            f"using the dense solver instead.",
            TransportWarning, stacklevel=3,
        )
        return _solve_dense(A, B, a, b, method="dense-fallback")
    total = float(sol.mass.sum())
    cost = float(np.dot(sol.mass, sol.edge_cost) / total)
    return TransportPlan(sol.rows, sol.cols, sol.mass, cost, n, m, "sparse", True, sol.u, sol.v,
                         float(sol.gap) / total)


def transport_plan(A, B, *, measure: str = "uniform", seed: int = 0,
                   method: str = "auto",
                   warm_start: TransportPlan | None = None) -> TransportPlan:
    """Optimal transport plan between two clouds under the Euclidean cost.

    Parameters
    ----------
    A : (n, 3) float64 array_like
        Source points.
    B : (m, 3) float64 array_like
        Target points.
    measure : {"uniform", "integer"}
        ``"uniform"``: mass ``1/n`` per source, ``1/m`` per target.
        ``"integer"``: the paper's variant (Sec. 4), mass 1 per point with the
        surplus spread over the smaller set at random, seeded by ``seed``.
    seed : int
        Seed of the surplus distribution (integer measure only).
    method : {"auto", "dense", "sparse"}
        Solver; all are exact. ``"dense"`` is POT's network simplex on the
        full cost matrix (``O(n m)`` memory). ``"sparse"`` solves on a
        candidate graph and certifies the plan over all pairs with the dual
        potentials (``O((n + m) k)`` memory); if the certificate is not
        reached it falls back to the dense solver with a
        :class:`TransportWarning` (``method="dense-fallback"`` on the result).
        ``"auto"`` uses dense while the smaller cloud has at most
        ``AUTO_DENSE_MAX_SIDE`` (1000) points, where it is faster, and sparse
        above.
    warm_start : TransportPlan, optional
        A plan of a similar problem with the same sizes ``n, m`` (e.g. the
        previous step of a refinement, sharing one cloud). Its potentials
        ``u, v`` seed the network simplex and, for the sparse solver, its
        support joins the candidate graph. For the sparse solver a plan over
        the same source cloud but another target (``warm_start.n == n``,
        another ``m``: the previous window of a refinement) lends its source
        potentials ``u`` alone. It changes only the speed, never the result's
        optimality; a plan of other sizes is ignored. The speed-up is large
        only when the new optimum is close to the old one (measured at 4k
        points: none for a source-only warm start, so refinement does not
        pass one).

    Returns
    -------
    TransportPlan
        Non-zero entries ``(rows, cols, mass)`` (sorted by row, then column),
        the total cost, and the dual potentials ``u, v`` to warm-start the
        next, similar problem.

    Notes
    -----
    Sec. 4, "Minimum Cost Flow Distance" and "Minimum Cost Flow Interpolation".
    """
    A = as_cloud(A, "A")
    B = as_cloud(B, "B")
    check_choice("measure", measure, "transport_plan", ("uniform", "integer"))
    check_choice("method", method, "transport_plan", _METHODS)
    if warm_start is not None and not isinstance(warm_start, TransportPlan):
        raise ParameterError(
            f"The 'warm_start' parameter of transport_plan must be a TransportPlan or None. "
            f"Got {type(warm_start).__name__} instead."
        )
    n, m = A.shape[0], B.shape[0]
    if measure == "uniform":
        a = np.full(n, 1.0 / n)
        b = np.full(m, 1.0 / m)
        g = np.gcd(n, m)
        a_units = np.full(n, m // g, dtype=np.int64)  # the same masses as integers
        b_units = np.full(m, n // g, dtype=np.int64)
    else:
        a_units, b_units = (x.astype(np.int64) for x in _integer_masses(n, m, seed))
        total = max(n, m)
        a, b = a_units / total, b_units / total
    if method == "auto":
        dense = min(n, m) <= AUTO_DENSE_MAX_SIDE and _dense_fits(n, m) or not _sparse_mcf.available()
        method = "dense" if dense else "sparse"
    if method == "sparse" and not _sparse_mcf.available():
        raise SolverError("method='sparse' needs POT >= 0.9.6 (sparse network simplex): "
                          "pip install -U pot")
    if method == "dense":
        return _solve_dense(A, B, a, b, _warm_potentials(warm_start, n, m))
    return _solve_sparse(A, B, a, b, a_units, b_units, warm_start)


def mcf_distance(A, B, *, measure: str = "uniform", seed: int = 0,
                 method: str = "auto", warm_start: TransportPlan | None = None) -> float:
    """MCF distance between two clouds: the cost of the optimal plan.

    Translating a cloud by ``v`` gives ``|v|`` (for the uniform measure).
    See :func:`transport_plan` for the parameters.
    """
    return transport_plan(A, B, measure=measure, seed=seed, method=method,
                          warm_start=warm_start).cost
