"""``refinement="optimal"``: the fewest representatives, checked against brute force over all subsets.

Random per-window deviation tables stand in for geometry: ``dev[(f, l, o)]``
is node ``o``'s deviation from window ``[f, l]``'s interpolate. On every
table the exact optimum (no bounds) equals brute force over all subsets (the
fewest kept nodes, then the smallest largest deviation); the bounded search
(the default) is valid, never keeps more than the greedy and never fewer than
the optimum, and equals it where deviations only grow with the window.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from pcsel.refinement import refine_path

TABLES = 300


def _table(rng, n: int, kind: str) -> dict:
    """Deviation of every (f, l, o): uniform, coarse (many ties), or growing with l (monotone windows)."""
    dev = {}
    for f in range(n):
        for l in range(f + 2, n):
            for o in range(f + 1, l):
                x = float(rng.random()) * (1.0 + 0.15 * (l - f))
                dev[(f, l, o)] = round(x, 1) if kind == "coarse" else x
    if kind == "monotone":  # a window's deviations never fall as it grows: failures are final
        for f in range(n):
            for o in range(f + 1, n):
                run = 0.0
                for l in range(o + 1, n):
                    run = max(run, dev[(f, l, o)])
                    dev[(f, l, o)] = run
    return dev


def _run(n: int, dev: dict, eps: float, method: str, **bounds):
    """Segments of ``refine_path`` driven by the table, and the windows it tested."""
    windows = set()

    def window_deviation(f, l, o, t, bound):
        windows.add((f, l))
        return dev[(f, l, o)]

    segs = refine_path([np.zeros((1, 3))] * n, [1.0] * n, eps, method=method, window_deviation=window_deviation,
                       **bounds)
    return segs, windows


def _feasible(dev, eps, f, l) -> bool:
    return all(dev[(f, l, o)] <= eps for o in range(f + 1, l))


def _score(dev, kept) -> tuple[int, float]:
    """(kept nodes, largest deviation of a dropped node)."""
    worst = max((dev[(f, l, o)] for f, l in zip(kept, kept[1:]) for o in range(f + 1, l)), default=0.0)
    return len(kept), worst


def _brute_force(n: int, dev: dict, eps: float):
    """Every subset of the interior nodes: the best (kept, largest deviation), and all subsets reaching it."""
    if n == 1:
        return (1, 0.0), [(0,)]
    best, arg = None, []
    for r in range(n - 1):
        for inner in itertools.combinations(range(1, n - 1), r):
            kept = (0, *inner, n - 1)
            if all(_feasible(dev, eps, f, l) for f, l in zip(kept, kept[1:])):
                s = _score(dev, kept)
                if best is None or s < best:
                    best, arg = s, [kept]
                elif s == best:
                    arg.append(kept)
        if best is not None:  # more kept nodes cannot be better
            break
    return best, arg


def _kept(segs) -> tuple:
    return tuple([segs[0].start] + [s.end for s in segs])


def _check_valid(segs, dev, eps, n):
    assert segs[0].start == 0 and segs[-1].end == n - 1
    assert all(a.end == b.start for a, b in zip(segs, segs[1:]))
    for s in segs:
        assert s.deviations == tuple(dev[(s.start, s.end, o)] for o in range(s.start + 1, s.end))
        assert s.max_deviation <= eps


def _tables(seed: int):
    rng = np.random.default_rng(seed)
    for k in range(TABLES):
        n = int(rng.integers(1, 11))
        kind = ("uniform", "coarse", "monotone")[k % 3]
        yield n, _table(rng, n, kind), float(rng.uniform(0.2, 1.2)), kind


def test_exact_optimal_equals_brute_force_on_300_random_tables():
    stats = {"exact": 0, "greedy": 0}
    for n, dev, eps, _kind in _tables(17):
        segs, windows = _run(n, dev, eps, "optimal", max_failures=None, max_window=None)
        best, arg = _brute_force(n, dev, eps)
        if n > 1:
            _check_valid(segs, dev, eps, n)
            assert _score(dev, _kept(segs)) == best
            assert _kept(segs) in arg
        greedy, gwin = _run(n, dev, eps, "greedy")
        assert len(segs) <= len(greedy)
        stats["exact"] += len(windows)
        stats["greedy"] += len(gwin)
    # the exact search tests more windows than the greedy, far fewer than all of them
    assert stats["exact"] > stats["greedy"]


def test_bounded_optimal_guarantees_on_the_same_tables():
    """The default bound: valid, <= greedy, >= the optimum; equal to it on monotone tables."""
    differs = 0
    for n, dev, eps, kind in _tables(17):
        if n < 2:
            continue
        segs, _ = _run(n, dev, eps, "optimal")  # OPTIMAL_MAX_FAILURES consecutive failures per start
        _check_valid(segs, dev, eps, n)
        best, _arg = _brute_force(n, dev, eps)
        greedy, _ = _run(n, dev, eps, "greedy")
        got = _score(dev, _kept(segs))
        assert best <= got and len(segs) <= len(greedy)
        if kind == "monotone":
            assert got == best
            one, _ = _run(n, dev, eps, "optimal", max_failures=1)
            assert _score(dev, _kept(one)) == best
        differs += got != best
    assert differs < TABLES // 10  # a heuristic bound, rarely off on these tables


def test_max_window_bounds_the_windows_tried_and_still_never_beats_greedy_count():
    for n, dev, eps, _kind in itertools.islice(_tables(3), 60):
        if n < 2:
            continue
        segs, windows = _run(n, dev, eps, "optimal", max_failures=None, max_window=3)
        greedy, gwin = _run(n, dev, eps, "greedy")
        _check_valid(segs, dev, eps, n)
        assert len(segs) <= len(greedy)
        assert all(l - f <= 3 for f, l in windows - gwin)  # only the greedy incumbent's windows are longer


def test_ties_go_to_the_smallest_largest_deviation():
    # 5 nodes: keeping 0, 2, 4 or 0, 1, 4 or 0, 3, 4 -- all 3 kept; the largest deviations differ
    dev = {(f, l, o): 9.0 for f in range(5) for l in range(f + 2, 5) for o in range(f + 1, l)}
    dev.update({(0, 2, 1): 0.8, (2, 4, 3): 0.7,  # 0-2-4: worst 0.8
                (1, 4, 2): 0.3, (1, 4, 3): 0.4,  # 0-1-4: worst 0.4
                (0, 3, 1): 0.2, (0, 3, 2): 0.5})  # 0-3-4: worst 0.5
    segs, _ = _run(5, dev, 1.0, "optimal", max_failures=None)
    assert _kept(segs) == (0, 1, 4)
    greedy, _ = _run(5, dev, 1.0, "greedy")
    assert _kept(greedy) == (0, 3, 4)


def test_optimal_beats_greedy_where_greedy_commits_too_early():
    # greedy grows [0, 2] then fails [0, 3] and restarts at 2: 0-2-...; the optimum skips from 1
    n = 6
    dev = {(f, l, o): 5.0 for f in range(n) for l in range(f + 2, n) for o in range(f + 1, l)}
    dev.update({(0, 2, 1): 0.1, (1, 5, 2): 0.1, (1, 5, 3): 0.1, (1, 5, 4): 0.1})
    greedy, _ = _run(n, dev, 1.0, "greedy")
    segs, _ = _run(n, dev, 1.0, "optimal")
    assert _kept(greedy) == (0, 2, 3, 4, 5)
    assert _kept(segs) == (0, 1, 5)


def test_unknown_method_names_optimal_among_the_choices():
    from pcsel.errors import ParameterError

    with pytest.raises(ParameterError, match="'optimal'"):
        refine_path([np.zeros((1, 3))] * 3, [1.0] * 3, 1.0, method="best")


def test_optimal_on_geometry_keeps_no_more_than_greedy():
    """Real clouds (the samples deviation): growing spheres that turn into ellipsoids half-way."""
    rng = np.random.default_rng(8)
    u = rng.normal(size=(150, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    clouds, areas = [], []
    for k in range(9):
        r = 2.0 + 0.5 * k
        stretch = np.array([1.0 + 0.25 * max(0, k - 4), 1.0, 1.0])
        clouds.append(u * r * stretch)
        areas.append(4 * np.pi * r * r)
    for eps in (0.1, 0.3, 0.6):
        g = refine_path(clouds, areas, eps, method="greedy")
        o = refine_path(clouds, areas, eps, method="optimal", max_failures=None)
        assert len(o) <= len(g)
        assert all(s.max_deviation <= eps for s in o)
