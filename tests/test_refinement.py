"""Path subdivision (Sec. 6): the paper's greedy windows, split, and the epsilon guarantee."""

from __future__ import annotations

import numpy as np
import pytest

import pcsel
from pcsel.interpolation import interpolate, interpolation_parameter
from pcsel.refinement import refine_path
from pcsel.transport import transport_plan


def _unit_sphere(n, rng):
    u = rng.normal(size=(n, 3))
    return u / np.linalg.norm(u, axis=1, keepdims=True)


def _table_refine(n, dev, eps, method):
    """Run refine_path with deviations from a table dev[(f, l, o)] instead of geometry."""
    clouds = [np.zeros((1, 3))] * n
    window = {}

    def plan_fn(f, l):
        window["fl"] = (f, l)
        return transport_plan(np.zeros((1, 3)), np.zeros((1, 3)))

    def deviation_fn(o, pts):
        return dev(*window["fl"], o)

    segs = refine_path(clouds, [1.0] * n, eps, method=method, plan_fn=plan_fn, deviation_fn=deviation_fn)
    return [(s.start, s.end) for s in segs], segs


def _reference_greedy(n, dev, eps):
    """The issue's words, literally."""
    f, out = 0, []
    if n == 1:
        return [(0, 0)]
    l = f + 2
    while True:
        if l > n - 1:
            out.append((f, n - 1))
            return out
        if all(dev(f, l, o) <= eps for o in range(f + 1, l)):
            l += 1
        else:
            out.append((f, l - 1))
            f = l - 1
            l = f + 2


def test_greedy_matches_the_issue_text_on_random_tables():
    rng = np.random.default_rng(0)
    for _ in range(200):
        n = int(rng.integers(1, 12))
        vals = {}

        def dev(f, l, o):
            return vals.setdefault((f, l, o), float(rng.random()))
        eps = float(rng.random())
        got, _ = _table_refine(n, dev, eps, "greedy")
        assert got == _reference_greedy(n, dev, eps)


def test_split_splits_at_worst_node():
    def dev(f, l, o):
        return {(0, 4): [0.1, 0.9, 0.2]}.get((f, l), [0.0] * 9)[o - f - 1]
    got, segs = _table_refine(5, dev, 0.5, "split")
    assert got == [(0, 2), (2, 4)]
    assert segs[0].deviations == (0.0,)


def test_single_node_and_pair():
    assert _table_refine(1, lambda *a: 1.0, 0.1, "greedy")[0] == [(0, 0)]
    assert _table_refine(2, lambda *a: 1.0, 0.1, "greedy")[0] == [(0, 1)]
    assert _table_refine(2, lambda *a: 1.0, 0.1, "split")[0] == [(0, 1)]


def test_linearly_growing_sphere_keeps_only_ends():
    rng = np.random.default_rng(2)
    u = _unit_sphere(400, rng)
    radii = np.linspace(2.0, 6.0, 9)
    clouds = [r * u for r in radii]  # same directions: the plan is the identity
    areas = [4 * np.pi * r * r for r in radii]
    for method in ("greedy", "split"):
        segs = refine_path(clouds, areas, 1e-6, method=method)
        assert [(s.start, s.end) for s in segs] == [(0, 8)]
        assert max(segs[0].deviations) < 1e-9


@pytest.mark.parametrize("method", ["greedy", "split"])
def test_epsilon_guarantee_on_random_paths(method):
    rng = np.random.default_rng(5)
    for trial in range(6):
        n = int(rng.integers(3, 8))
        clouds, areas = [], []
        for k in range(n):
            r = 2.0 + k * rng.uniform(0.2, 1.0)
            stretch = np.array([1.0 + rng.uniform(0, 0.8) * (k > n // 2), 1.0, 1.0])
            c = _unit_sphere(int(rng.integers(60, 120)), rng) * r * stretch
            clouds.append(c + rng.normal(scale=0.3, size=3))
            areas.append(4 * np.pi * r * r)
        eps = float(rng.uniform(0.3, 1.5))
        segs = refine_path(clouds, areas, eps, method=method)
        assert segs[0].start == 0 and segs[-1].end == n - 1
        assert all(a.end == b.start for a, b in zip(segs, segs[1:]))
        for s in segs:  # recompute every dropped node independently
            plan = transport_plan(clouds[s.start], clouds[s.end])
            for o in range(s.start + 1, s.end):
                t = interpolation_parameter(areas[s.start], areas[o], areas[s.end],
                                            (o - s.start) / (s.end - s.start))
                d = pcsel.hausdorff(clouds[o], interpolate(clouds[s.start], clouds[s.end], plan, t))
                assert d <= eps + 1e-12
                assert d == pytest.approx(s.deviations[o - s.start - 1], abs=1e-12)


def test_cloud_tree_equals_open3d_hausdorff_exactly():
    """The kept k-d tree gives bit-identical distances to Open3D's (results stay identical)."""
    from pcsel.hausdorff import CloudTree, CloudTrees, hausdorff, nearest_distances

    rng = np.random.default_rng(31)
    A = rng.normal(size=(3000, 3)) * [1.0, 2.0, 0.5]
    tree = CloudTree(A)
    for shift in (0.0, 0.01, 0.3):
        B = A[rng.choice(3000, 2500)] + shift * rng.normal(size=(2500, 3))
        assert np.array_equal(tree.distances_from(B), nearest_distances(B, A))
        assert tree.hausdorff(B) == hausdorff(A, B)
    trees = CloudTrees([A, A + 1.0])
    assert trees[1] is trees[1]  # built once
    assert trees.hausdorff(1, A) == hausdorff(A + 1.0, A)


def test_default_deviation_reuses_one_tree_per_node(monkeypatch):
    import importlib

    haus = importlib.import_module("pcsel.hausdorff")

    built = []
    real = haus.cKDTree

    def counting(points, *a, **kw):
        built.append(len(points))
        return real(points, *a, **kw)

    monkeypatch.setattr(haus, "cKDTree", counting)
    rng = np.random.default_rng(32)
    base = rng.normal(size=(300, 3))
    clouds = [base * (1 + 0.05 * k) for k in range(8)]
    areas = [float((1 + 0.05 * k) ** 2) for k in range(8)]
    segs = refine_path(clouds, areas, epsilon=1.0)
    assert [(s.start, s.end) for s in segs] == [(0, 7)]
    assert len(built) == 6  # the six interior nodes, each once, over all windows


def _table_window(n, dev):
    """A window_deviation reading a table dev(f, l, o), recording the windows it is asked."""
    asked = []

    def window_deviation(f, l, o, t, bound):
        asked.append((f, l))
        return dev(f, l, o)
    return window_deviation, asked


@pytest.mark.parametrize("chunks", [2, 3, 5])
def test_chunked_greedy_walks_join_into_the_walk_from_0(chunks):
    """join_chunks of walks begun at chunk_starts gives _greedy's segments exactly (values included), on
    random tables whose segments are short (the walks meet), long (they do not: resume walks on) or mixed."""
    from pcsel.refinement import chunk_starts, join_chunks

    rng = np.random.default_rng(chunks)
    resumed = 0
    for trial in range(150):
        n = int(rng.integers(2, 40))
        p = [0.9, 0.5, 0.1][trial % 3]  # chance that a node is within epsilon: long or short segments
        vals = {}

        def dev(f, l, o):
            return vals.setdefault((f, l, o), float(rng.random() < p) * 0.5 + float(rng.random()))
        wd, _ = _table_window(n, dev)
        whole = refine_path([np.zeros((1, 3))] * n, [1.0] * n, 1.0, window_deviation=wd)
        starts = chunk_starts(n, chunks, rng.random(n) + 0.5)
        assert starts[0] == 0 and starts == sorted(set(starts))
        parts = []
        for c, s in enumerate(starts):
            until = starts[c + 1] if c + 1 < len(starts) else None
            parts.append((s, refine_path([np.zeros((1, 3))] * n, [1.0] * n, 1.0, window_deviation=wd,
                                         start=s, until=until)))

        def resume(pos, targets):
            nonlocal resumed
            resumed += 1
            assert pos not in targets and all(t > pos for t in targets)
            return refine_path([np.zeros((1, 3))] * n, [1.0] * n, 1.0, window_deviation=wd, start=pos,
                               until=targets)
        assert join_chunks(n, parts, resume) == whole
    assert resumed > 0  # some walks did not meet, and were walked on


def test_chunk_starts_keep_chunks_of_min_chunk_nodes():
    from pcsel.refinement import MIN_CHUNK, chunk_starts

    assert chunk_starts(7, 2) == [0]  # too short to split
    assert chunk_starts(32, 2) == [0, 16]
    assert chunk_starts(32, 2, [1.0] * 16 + [3.0] * 16) == [0, 22]  # the first node with half the weight before it
    for n in range(1, 60):
        for k in range(1, 6):
            s = chunk_starts(n, k)
            assert all(b - a >= MIN_CHUNK for a, b in zip(s, s[1:])) and (len(s) == 1 or n - 1 - s[-1] >= MIN_CHUNK)


def test_start_and_until_are_greedy_only():
    from pcsel.errors import ParameterError

    wd, _ = _table_window(10, lambda f, l, o: 0.0)
    with pytest.raises(ParameterError, match="'start' and 'until'"):
        refine_path([np.zeros((1, 3))] * 10, [1.0] * 10, 1.0, window_deviation=wd, method="split", start=3)
    with pytest.raises(ParameterError, match="'start' and 'until'"):
        refine_path([np.zeros((1, 3))] * 10, [1.0] * 10, 1.0, window_deviation=wd, start=10)
