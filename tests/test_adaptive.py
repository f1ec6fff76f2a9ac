"""``levels="auto"`` (pcsel.adaptive): merges bracketed, the salient surface found, levels reused from the cache."""

from __future__ import annotations

import json

import numpy as np
import pytest

import pcsel
from pcsel import datasets
from pcsel.adaptive import WHY, auto_levels, matched_hausdorff
from pcsel.cache import Reuse
from pcsel.errors import ParameterError
from pcsel.pipeline import sampled_levels
from pcsel.selection import Selection


# ----------------------------------------------------------------------------- the Gauss blob's merges

def test_derived_merge_values():
    m = datasets.gauss_blob_merges()
    assert len(m) == 2
    assert m == pytest.approx([0.2593, 0.4615], abs=2e-4)


def test_gauss_blob_auto_brackets_every_merge_within_the_event_tolerance():
    auto = auto_levels("gauss-blob", epsilon=4)  # the events do not depend on epsilon; fewer changes to insert
    vals, counts = auto.values, [len(b[0]) for b in auto.built]
    grid = [v for v, w in zip(vals, auto.why) if w == "grid"]
    assert len(grid) == 16 and set(auto.why) <= set(WHY) and len(vals) <= 128
    step = (grid[-1] - grid[0]) / 15
    tol = 0.005 * (grid[-1] - grid[0] + 2 * step)
    events = [(a, b) for a, b, ca, cb in zip(vals, vals[1:], counts, counts[1:]) if ca != cb]
    assert all(b - a <= tol for a, b in events)  # every count change bracketed
    for s in datasets.gauss_blob_merges():
        # (the grid's trilinear field has its saddles within ~1e-3 of the analytic ones: inside at 64^3)
        assert any(a <= s <= b for a, b in events), (s, events)
    assert auto.open == 0  # converged within the budget
    # 1 -> 2 -> 3 -> 2 -> 1 components going up
    assert [c for k, c in enumerate(counts) if k == 0 or c != counts[k - 1]] == [1, 2, 3, 2, 1]


def test_budget_stops_the_search_and_says_so():
    auto = auto_levels(datasets.gauss_blob(24), epsilon=2, max_levels=20)
    assert len(auto.values) == 20 and auto.open > 0
    assert any("max_levels 20" in n for n in auto.notes)


# ----------------------------------------------------------------------------- the distorted sphere's kink

def test_distorted_sphere_auto_from_8_levels_keeps_the_salient_surface():
    n = 32
    vol, kink = datasets.distorted_sphere(n), datasets.distorted_sphere_kink(n)
    kw = dict(epsilon=1.5, jobs=1, dense_points=768, coarse_points=96)
    auto = pcsel.select(vol, levels="auto", grid_levels=8, **kw)
    uniform = pcsel.select(vol, levels=8, **kw)
    lo, hi = vol.finite_range
    tol = 0.005 * (hi - lo)

    def kept(sel):
        return [sel.levels[lv]["value"] for lv, _ in sel.representatives]

    assert any(abs(v - kink) <= tol for v in kept(auto)), (kept(auto), kink)
    assert not any(abs(v - kink) <= 10 * tol for v in kept(uniform)), kept(uniform)  # 4.93: 0.57 below
    assert sum(1 for lv in auto.levels if lv["why"] == "grid") == 8
    assert "why" not in uniform.levels[0]


# ----------------------------------------------------------------------------- inputs and options

def test_only_volume_sweeps_take_auto_levels():
    cloud = np.random.default_rng(0).normal(size=(50, 3))
    with pytest.raises(ParameterError, match="'levels'"):
        pcsel.select([cloud, cloud + 1], epsilon=1, levels="auto")
    vols = [datasets.gauss_blob(12), datasets.gauss_blob(12)]
    with pytest.raises(ParameterError, match="'levels'"):
        pcsel.select(vols, epsilon=1, levels="auto", isovalue=0.5)
    with pytest.raises(ParameterError, match="'levels'"):
        pcsel.select(vols, epsilon=1, levels="auto")


@pytest.mark.parametrize("kw, name", [
    (dict(levels=16, max_levels=40), "max_levels"),
    (dict(grid_levels=8), "grid_levels"),
    (dict(levels="auto", grid_levels=1), "grid_levels"),
    (dict(levels="auto", max_levels=8, grid_levels=16), "max_levels"),
    (dict(levels="auto", event_tolerance=0), "event_tolerance"),
    (dict(levels="auto", event_tolerance=1.5), "event_tolerance"),
    (dict(levels="many"), "levels"),
])
def test_bad_auto_options_name_the_parameter(kw, name):
    with pytest.raises(ParameterError, match=f"'{name}'"):
        pcsel.select(np.zeros((4, 4, 4)), epsilon=1, **kw)


def test_cli_levels_takes_auto_or_a_number():
    from typer.testing import CliRunner

    from pcsel.cli import app

    r = CliRunner().invoke(app, ["select", "gauss-blob", "--epsilon", "1", "--levels", "abc"])
    assert r.exit_code == 2 and "auto" in r.output
    r = CliRunner().invoke(app, ["select", "gauss-blob", "--epsilon", "1", "--max-levels", "40"])
    assert r.exit_code == 1 and "max_levels" in r.output


# ----------------------------------------------------------------------------- matching, cache, results

def test_lazy_matching_equals_the_full_table():
    rng = np.random.default_rng(3)
    for _ in range(30):
        n, m = int(rng.integers(0, 5)), int(rng.integers(0, 5))
        table = np.round(rng.random((n, m)), 1)  # ties
        bound = table * rng.uniform(0, 1, size=table.shape)
        got = matched_hausdorff(list(range(n)), list(range(m)), distance=lambda s, t: table[s, t],
                                bound=lambda s, t: bound[s, t])
        from pcsel.matching import match_levels

        want = [(e.source[1], e.target[1], e.distance) for e in match_levels(0, table)]
        assert got == want


def test_refining_further_reuses_every_cached_level(tmp_path):
    vol = datasets.gauss_blob(24)
    r1, r2, r3 = Reuse(), Reuse(), Reuse()
    small = auto_levels(vol, epsilon=2, max_levels=20, cache=tmp_path, reuse=r1)
    assert r1.computed["levels"] == 20
    big = auto_levels(vol, epsilon=2, cache=tmp_path, reuse=r2)  # converges below the default budget
    assert big.open == 0
    assert set(small.values) <= set(big.values)
    assert r2.reused["levels"] == 20 and r2.computed["levels"] == len(big.values) - 20
    finer = auto_levels(vol, epsilon=1, cache=tmp_path, reuse=r3)  # a smaller epsilon splits a superset
    assert set(big.values) <= set(finer.values)
    assert r3.reused["levels"] == len(big.values)
    # a uniform sweep on the same volume shares the grid levels' keys
    r4 = Reuse()
    sampled_levels(vol, levels=16, cache=tmp_path, reuse=r4, jobs=1, dense_points=64, coarse_points=16)
    assert r4.reused["levels"] == 16


def test_select_auto_with_optimal_saves_why_and_loads(tmp_path):
    vol = datasets.gauss_blob(24)
    sel = pcsel.select(vol, epsilon=2, levels="auto", grid_levels=6, max_levels=14, refinement="optimal",
                       jobs=1, dense_points=256, coarse_points=48, deviation="samples")
    assert [lv["why"] for lv in sel.levels].count("grid") == 6 and len(sel.levels) <= 14
    assert sel.parameters["levels"] == "auto" and sel.parameters["max_levels"] == 14
    sel.save(tmp_path / "res")
    back = Selection.load(tmp_path / "res")
    assert [lv["why"] for lv in back.levels] == [lv["why"] for lv in sel.levels]
    doc = json.loads((tmp_path / "res" / "selection.json").read_text())
    doc["levels"][0]["why"] = "because"
    (tmp_path / "res" / "selection.json").write_text(json.dumps(doc))
    from pcsel.errors import InputError

    with pytest.raises(InputError, match=r"levels\[0\]\.why"):
        Selection.load(tmp_path / "res")
    from pcsel.viz.report import report_data

    data = report_data(sel, {})
    assert {lv["why"] for lv in data["levels"]} <= set(WHY)
    from pcsel.sweep import sweep

    sw = sweep(sel, "2,3")
    assert sw.counts[1] <= sw.counts[0]
