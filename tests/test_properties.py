"""Property-based tests (hypothesis) over random volumes, clouds and parameters (issue 6).

Invariants, for any input hypothesis makes up:

- ``select`` either returns or raises a documented :class:`PcselError`;
  nothing else escapes (no numpy / Open3D / POT exception, no assert);
- the epsilon guarantee: every node dropped inside a segment is within
  ``epsilon_world`` of the MCF interpolate between the segment's ends,
  recomputed here from the stored dense clouds with :mod:`pcsel.transport`,
  :mod:`pcsel.interpolation` and :mod:`pcsel.hausdorff` directly;
- the same input and seed give bit-identical results.

CI runs a few examples per property (profile ``pcsel-ci``); run longer with
``HYPOTHESIS_PROFILE=long .venv/bin/python -m pytest tests/test_properties.py``.
"""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import pcsel
from pcsel import PcselError

from .guarantee import segment_deviations

settings.register_profile("pcsel-ci", max_examples=8, deadline=None, derandomize=True,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
settings.register_profile("long", max_examples=300, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
PROFILE = settings.get_profile(os.environ.get("HYPOTHESIS_PROFILE", "pcsel-ci"))

SMALL = dict(coarse_points=24, dense_points=96, cache=None, jobs=1)


# ----------------------------------------------------------------------------- strategies

@st.composite
def volumes(draw):
    """A small smooth field: a sum of 1-3 Gaussian blobs, sometimes with NaN holes or a flat region."""
    n = draw(st.integers(10, 16))
    ax = np.arange(n, dtype=np.float64)
    x, y, z = np.meshgrid(ax, ax, ax, indexing="ij")
    f = np.zeros((n, n, n))
    for _ in range(draw(st.integers(1, 3))):
        c = [draw(st.floats(0, n - 1)) for _ in range(3)]
        w = draw(st.floats(1.5, n / 2))
        a = draw(st.floats(0.2, 2.0))
        f += a * np.exp(-((x - c[0]) ** 2 + (y - c[1]) ** 2 + (z - c[2]) ** 2) / (2 * w * w))
    if draw(st.booleans()):
        k = draw(st.integers(0, n - 1))
        f[k, : draw(st.integers(1, n)), :] = np.nan
    if draw(st.booleans()):
        f = np.round(f, draw(st.integers(0, 2)))  # plateaus, possibly a constant volume
    return f.astype(draw(st.sampled_from([np.float32, np.float64])))


finite = st.floats(-5, 5, allow_nan=False, allow_infinity=False)


@st.composite
def cloud_levels(draw):
    """2-5 levels of 1-3 clouds: random, duplicated, coincident or translated points, some NaN."""
    levels = []
    base = np.array(draw(st.lists(st.tuples(finite, finite, finite), min_size=1, max_size=20)), float)
    for _ in range(draw(st.integers(2, 5))):
        level = []
        for _ in range(draw(st.integers(0, 3))):
            kind = draw(st.sampled_from(["same", "shift", "new", "dup", "nan"]))
            if kind == "same":
                pts = base.copy()
            elif kind == "shift":
                pts = base + np.array([draw(finite), draw(finite), draw(finite)]) * 0.1
            elif kind == "new":
                pts = np.array(draw(st.lists(st.tuples(finite, finite, finite), min_size=1, max_size=20)), float)
            elif kind == "dup":
                pts = np.repeat(base[:1], draw(st.integers(1, 8)), axis=0)
            else:
                pts = np.vstack([base, [[np.nan, 0.0, 0.0]]])
            level.append(pts)
        levels.append(level)
    return levels


# ----------------------------------------------------------------------------- checks

def check_epsilon_guarantee(sel) -> int:
    """Recompute every interior node's deviation; all must be <= epsilon_world. Returns #checked."""
    eps = sel.parameters["epsilon_world"]
    area = {c.node: c.area for c in sel.components}
    checked = 0
    for seg in sel.segments:
        nodes = seg.nodes
        assert len(seg.deviations) == max(len(nodes) - 2, 0)
        if len(nodes) < 3:
            continue
        for j, d in enumerate(segment_deviations(sel, seg), start=1):
            o = nodes[j]
            assert d <= eps * (1 + 1e-9) + 1e-12, (seg, o, d, eps)
            assert d == pytest.approx(seg.deviations[j - 1], rel=1e-6, abs=1e-9)
            checked += 1
    # every component is on exactly one path, and every path is covered by its segments
    on_paths = [n for p in sel.paths for n in p]
    assert sorted(on_paths) == sorted(area) and len(set(on_paths)) == len(on_paths)
    assert set(sel.representatives) <= set(area)
    return checked


def run_or_documented_error(source, **kw):
    try:
        return pcsel.select(source, **kw)
    except PcselError as exc:
        msg = str(exc)
        assert msg and "\n" not in msg, msg
        return None


# ----------------------------------------------------------------------------- properties

@settings(PROFILE)
@given(vol=volumes(), levels=st.integers(1, 5), epsilon=st.floats(0.05, 6),
       refinement=st.sampled_from(["greedy", "split"]), measure=st.sampled_from(["uniform", "integer"]),
       seed=st.integers(0, 2**31 - 1), deviation=st.sampled_from(["surface", "samples"]))
def test_random_volumes_hold_the_epsilon_guarantee(vol, levels, epsilon, refinement, measure, seed, deviation):
    sel = run_or_documented_error(vol, levels=levels, epsilon=epsilon, refinement=refinement, measure=measure,
                                  seed=seed, deviation=deviation, **SMALL)
    if sel is not None:
        check_epsilon_guarantee(sel)
        assert len(sel.levels) == levels
        if not np.isfinite(vol).all():
            assert any("NaN/inf" in n for n in sel.notes)


@settings(PROFILE)
@given(levels=cloud_levels(), epsilon=st.floats(1e-6, 3), refinement=st.sampled_from(["greedy", "split"]),
       sampling=st.sampled_from(["poisson", "vertices"]), deviation=st.sampled_from(["surface", "samples"]))
def test_random_clouds_hold_the_epsilon_guarantee(levels, epsilon, refinement, sampling, deviation):
    sel = run_or_documented_error(levels, epsilon=epsilon, refinement=refinement, sampling=sampling,
                                  deviation=deviation, **SMALL)
    if sel is not None:
        check_epsilon_guarantee(sel)
        assert [lv["components"] for lv in sel.levels] == [len(lv) for lv in levels]


@settings(PROFILE)
@given(vol=volumes(), seed=st.integers(0, 1000), measure=st.sampled_from(["uniform", "integer"]))
def test_fixed_seed_is_deterministic(vol, seed, measure):
    a = run_or_documented_error(vol, levels=3, epsilon=1.0, seed=seed, measure=measure, **SMALL)
    b = run_or_documented_error(vol, levels=3, epsilon=1.0, seed=seed, measure=measure, **SMALL)
    assert (a is None) == (b is None)
    if a is not None:
        assert json.dumps(a.to_dict(), sort_keys=True) == json.dumps(b.to_dict(), sort_keys=True)
        for node in a.dense:
            assert np.array_equal(a.dense[node], b.dense[node])


anything = st.one_of(st.none(), st.booleans(), st.integers(-3, 300), st.floats(allow_nan=True, allow_infinity=True),
                     st.text(max_size=6), st.lists(st.floats(-10, 10), max_size=4))


@settings(PROFILE)
@given(epsilon=anything, levels=anything, coarse=anything, dense=anything, seed=anything, min_area=anything,
       isovalues=st.one_of(st.none(), st.lists(st.floats(allow_nan=True), max_size=4)),
       value_range=st.one_of(st.none(), st.lists(st.floats(allow_nan=True), max_size=3)),
       spacing=st.one_of(st.none(), st.lists(st.floats(allow_nan=True), max_size=4)),
       max_memory=st.one_of(st.none(), st.sampled_from(["1K", "8G", "unlimited", "x", -1, 0, 1e12])),
       refinement=st.sampled_from(["greedy", "split", "nope"]), jobs=st.sampled_from([None, 1, 0, -2]))
def test_random_parameters_succeed_or_raise_documented_errors(epsilon, levels, coarse, dense, seed, min_area,
                                                             isovalues, value_range, spacing, max_memory,
                                                             refinement, jobs):
    vol = np.linalg.norm(np.mgrid[-6:6, -6:6, -6:6], axis=0)
    kw = dict(epsilon=epsilon, levels=levels, coarse_points=coarse, dense_points=dense, seed=seed,
              min_area=min_area, isovalues=isovalues, value_range=value_range, spacing=spacing,
              max_memory=max_memory, refinement=refinement, jobs=jobs, cache=None)
    if isinstance(coarse, int) and isinstance(dense, int) and (coarse > 64 or dense > 256):
        kw.update(coarse_points=min(coarse, 64), dense_points=min(dense, 256))  # keep examples fast
    sel = run_or_documented_error(vol, **kw)
    if sel is not None:
        assert math.isfinite(sel.parameters["epsilon_world"]) and sel.parameters["epsilon_world"] > 0
        check_epsilon_guarantee(sel)
