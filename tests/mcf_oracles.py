"""Test oracles for the sparse solver's certificate: the plain full scans it must agree with.

Kept out of :mod:`pcsel._sparse_mcf` (production code uses :class:`~pcsel._sparse_mcf.Certificate`).
"""

from __future__ import annotations

import os

import numpy as np
from scipy.spatial.distance import cdist

from pcsel._sparse_mcf import ADD_PER_LINE, Cells, Certificate, _scan_parallel

#: Rows per block of the full scan: 256 x m float64 stays in cache-ish sizes and lets two
#: threads overlap ``cdist`` (which releases the GIL).
BLOCK_ROWS = 256


def _scan_block(A: np.ndarray, B: np.ndarray, u: np.ndarray, v: np.ndarray,
                start: int, stop: int, tol: float, per_line: int):
    """Reduced costs of rows ``start:stop``: violators, worst value, column minima."""
    R = cdist(A[start:stop], B)
    R -= v[None, :]
    R -= u[start:stop, None]
    h = R.shape[0]
    row_arg = R.argmin(axis=1)
    row_min = R[np.arange(h), row_arg]
    col_arg = R.argmin(axis=0)
    col_min = R[col_arg, np.arange(R.shape[1])]
    bad = row_min < -tol
    vr, vc = [], []
    if bad.any():
        flat = np.flatnonzero(R < -tol)
        if flat.size <= per_line * h:  # few violators: take them all
            vr.append(flat // R.shape[1] + start)
            vc.append(flat % R.shape[1])
        else:  # many: the worst pair of each violating row (columns are added by certify)
            vr.append(np.flatnonzero(bad) + start)
            vc.append(row_arg[bad])
    return vr, vc, float(row_min.min()), col_min, col_arg + start


def certify(A: np.ndarray, B: np.ndarray, u: np.ndarray, v: np.ndarray, tol: float,
            per_line: int = ADD_PER_LINE, block_rows: int = BLOCK_ROWS,
            threads: int | None = None) -> tuple[float, np.ndarray, np.ndarray]:
    """Scan all pairs for reduced costs below ``-tol``.

    Returns
    -------
    worst : float
        The smallest reduced cost over all ``n * m`` pairs.
    rows, cols : (V,) int64 ndarray
        Violating pairs to add: the ``per_line`` most negative of every
        violating row, and the most negative of every violating column.
    """
    n, m = A.shape[0], B.shape[0]
    starts = range(0, n, block_rows)
    threads = threads or min(2, os.cpu_count() or 1)

    def work(s):
        return _scan_block(A, B, u, v, s, min(s + block_rows, n), tol, per_line)

    results, worst, rows, cols = _scan_parallel(work, starts, threads)
    col_min = np.stack([r[3] for r in results])
    col_arg = np.stack([r[4] for r in results])
    best = col_min.argmin(axis=0)
    cmin = col_min[best, np.arange(m)]
    bad_c = np.flatnonzero(cmin < -tol)
    if bad_c.size:
        rows.append(col_arg[best[bad_c], bad_c])
        cols.append(bad_c)
    if rows:
        return worst, np.concatenate(rows).astype(np.int64), np.concatenate(cols).astype(np.int64)
    empty = np.empty(0, dtype=np.int64)
    return worst, empty, empty


def certify_pruned(A: np.ndarray, B: np.ndarray, u: np.ndarray, v: np.ndarray, tol: float,
                   cells_a: Cells, cells_b: Cells, per_line: int = ADD_PER_LINE,
                   threads: int | None = None) -> tuple[float, np.ndarray, np.ndarray]:
    """:func:`certify` that skips cell pairs proven fine by the triangle inequality.

    One :meth:`Certificate.scan` without kept bounds: the same proof as the
    full scan (the same violating rows); ``worst`` is the smallest reduced
    cost among the pairs evaluated (all others are ``>= -tol``).
    """
    return Certificate(A, B, cells_a, cells_b, per_line, threads).scan(u, v, tol)
