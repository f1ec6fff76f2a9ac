"""The surface deviation inside a selection: truths, the recomputed guarantee, cache behaviour.

The measure itself is tested in tests/test_deviation.py; these tests run
:func:`pcsel.select` with ``deviation="surface"`` (the default) and check what
a user relies on: noise-free inputs keep only the representatives the
geometry needs, every dropped node is within epsilon by the measure
(recomputed here from scratch), and the cache changes nothing but time.
"""

from __future__ import annotations

import numpy as np
import pytest

import pcsel
from pcsel import cache as _cache
from pcsel.deviation import Surfaces, default_radius, surface_deviation, window_motion
from pcsel.interpolation import interpolation_parameter
from pcsel.transport import transport_plan

from .conftest import sphere_field


def _spheres(n: int = 48) -> np.ndarray:
    return sphere_field(n)


def test_concentric_spheres_keep_only_the_ends_where_samples_keep_nearly_all():
    """Spheres r = 6..20 cells: a radial family the interpolation reproduces exactly (truth 0)."""
    vol = _spheres(48)
    iso = [6.0 + 1.4 * k for k in range(11)]
    surface = pcsel.select(vol, epsilon=0.5, isovalues=iso, jobs=1)
    assert surface.parameters["deviation"] == "surface"
    assert surface.representatives == [(0, 0), (10, 0)]
    assert max(s.max_deviation for s in surface.segments) < 0.25  # cells (spacing 1)
    samples = pcsel.select(vol, epsilon=0.5, isovalues=iso, jobs=1, deviation="samples")
    assert len(samples.representatives) >= 8  # decided by sampling noise


def _folded_sheet(phase: float, n: int = 40) -> tuple[np.ndarray, np.ndarray]:
    """A sheet folded like an accordion (z = 3 sin(x)), its folds moving with ``phase``."""
    u, v = np.meshgrid(np.linspace(0, 4 * np.pi, n), np.linspace(0, 10, n // 2), indexing="ij")
    verts = np.stack([u, v, 3.0 * np.sin(u + phase)], axis=-1).reshape(-1, 3)
    idx = np.arange(n * (n // 2)).reshape(n, n // 2)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    tris = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return verts, tris.astype(np.int64)


def test_linear_morph_between_folded_meshes_keeps_only_its_ends():
    """Two folded meshes of the same connectivity, every vertex moving linearly between them."""
    v0, tris = _folded_sheet(0.0)
    v1, _ = _folded_sheet(0.0)
    v1 = v1 * np.array([1.0, 1.0, 0.4]) + np.array([0.0, 0.0, 1.5])  # folds flatten and rise
    levels = [((1 - s) * v0 + s * v1, tris) for s in np.linspace(0, 1, 8)]
    sel = pcsel.select(levels, epsilon=0.5, jobs=1)
    assert sel.representatives == [(0, 0), (7, 0)], sel.segments


def test_every_dropped_node_is_within_epsilon_recomputed_from_scratch():
    """The guarantee, recomputed with the public pieces: plan, motion, surface deviation."""
    sel = pcsel.select("distorted-sphere", epsilon=1.0, levels=12, dense_points=2048, jobs=1)
    eps = sel.parameters["epsilon_world"]
    radius = default_radius(sel.parameters["resolution"])
    area = {c.node: c.area for c in sel.components}
    checked = 0
    for seg in sel.segments:
        f, l = seg.nodes[0], seg.nodes[-1]
        if len(seg.nodes) < 3:
            continue
        nodes = list(seg.nodes)
        surfaces = Surfaces([sel.surfaces[n] for n in nodes])
        plan = transport_plan(sel.dense[f], sel.dense[l])
        motion = window_motion(surfaces[0], surfaces[len(nodes) - 1], sel.dense[f], sel.dense[l], plan,
                               radius=radius)
        for k, node in enumerate(nodes[1:-1], start=1):
            t = interpolation_parameter(area[f], area[node], area[l], k / (len(nodes) - 1))
            d = surface_deviation(surfaces, k, 0, len(nodes) - 1, motion, t)
            assert d.exact and d.value <= eps
            assert d.value == pytest.approx(seg.deviations[k - 1], rel=1e-9, abs=1e-12)
            checked += 1
    assert checked > 0


def test_certified_windows_give_the_selection_of_exact_ones(monkeypatch):
    """Refinement decides windows on bounds (``certify``) and recomputes the dropped nodes exactly:
    the same segments and the same deviations as deciding every window on exact values."""
    kw = dict(levels=10, dense_points=1024, coarse_points=64, jobs=1)
    certified = pcsel.select("distorted-sphere", epsilon=1.0, **kw)
    import pcsel.deviation as dv

    exact = dv.surface_deviation
    monkeypatch.setattr(dv, "surface_deviation", lambda *a, certify=False, **k: exact(*a, **k))
    plain = pcsel.select("distorted-sphere", epsilon=1.0, **kw)
    assert certified.to_dict() == plain.to_dict()
    assert any(len(s.nodes) > 2 for s in plain.segments)


def test_cache_gives_identical_results_and_a_new_epsilon_recomputes_only_new_windows(tmp_path):
    kw = dict(levels=10, dense_points=1024, coarse_points=64, jobs=1)
    plain = pcsel.select("distorted-sphere", epsilon=1.0, **kw)
    _cache.COMPUTED.clear()
    cold = pcsel.select("distorted-sphere", epsilon=1.0, cache=tmp_path / "c", **kw)
    assert cold.to_dict() == plain.to_dict()
    assert _cache.COMPUTED["motion"] > 0 and _cache.COMPUTED["surface-deviation"] > 0
    _cache.COMPUTED.clear()
    warm = pcsel.select("distorted-sphere", epsilon=1.0, cache=tmp_path / "c", **kw)
    assert warm.to_dict() == plain.to_dict()
    assert _cache.COMPUTED["refinement"] == 0 and _cache.COMPUTED["motion"] == 0
    # a new epsilon: the refinement runs again, reusing every window it has seen
    reuse = _cache.Reuse()
    other = pcsel.select("distorted-sphere", epsilon=2.0, cache=tmp_path / "c", reuse=reuse, **kw)
    fresh = _cache.Reuse()
    alone = pcsel.select("distorted-sphere", epsilon=2.0, cache=tmp_path / "fresh", reuse=fresh, **kw)
    assert other.to_dict() == alone.to_dict()
    assert reuse.reused["surface-deviation"] > 0
    # windows seen under epsilon 1 solve nothing again: fewer plans and deviations than a cold run
    assert reuse.computed["plan"] < fresh.computed["plan"]
    assert reuse.computed["surface-deviation"] < fresh.computed["surface-deviation"]


def test_samples_deviation_is_the_papers_reading_and_recorded():
    sel = pcsel.select(_spheres(24), epsilon=2, isovalues=[3, 5, 7, 9], coarse_points=64, dense_points=512,
                       jobs=1, deviation="samples")
    assert sel.parameters["deviation"] == "samples"
    with pytest.raises(pcsel.ParameterError, match="'deviation' parameter of select"):
        pcsel.select(_spheres(24), epsilon=2, deviation="mesh")
