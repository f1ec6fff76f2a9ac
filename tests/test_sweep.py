"""Epsilon sweeps: refinement-only re-runs, counts that never rise, the salient surface kept."""

from __future__ import annotations

import csv
from dataclasses import replace

import numpy as np
import pytest

import pcsel
from pcsel import datasets
from pcsel import sweep as sweep_mod
from pcsel.errors import ParameterError


def _salient_level(sel, n):
    vk = datasets.distorted_sphere_kink(n)
    return max(i for i, lv in enumerate(sel.levels) if lv["value"] <= vk)


@pytest.fixture(scope="module")
def small_sphere_sweep():
    vol = datasets.distorted_sphere(32)
    return sweep_mod.sweep(vol, "0.25,1,1.5,2,3", levels=12, coarse_points=64, dense_points=1024, jobs=1)


def test_parse_epsilons():
    assert sweep_mod.parse_epsilons("0.5:4:8") == pytest.approx(list(np.linspace(0.5, 4, 8)))
    assert sweep_mod.parse_epsilons("2,1,2") == [1.0, 2.0]
    assert sweep_mod.parse_epsilons(1.5) == [1.5]
    for bad in ("4:0.5:8", "1:2", "a:b:c", "0,1", "", "1:2:0"):
        with pytest.raises(ParameterError, match="'epsilon' parameter of sweep"):
            sweep_mod.parse_epsilons(bad)


def test_distorted_sphere_counts_never_rise_and_the_salient_surface_stays(small_sphere_sweep):
    sw = small_sphere_sweep
    counts = sw.counts
    assert all(b <= a for a, b in zip(counts, counts[1:]))
    assert counts[0] > counts[-1]
    salient = _salient_level(sw.selection, 32)
    for p in sw.points:
        if 1.5 <= p.epsilon <= 2.0:
            assert salient in p.levels
    assert sw.selection.baselines["contour-tree"] == [(0, 0), (11, 0)]
    # every reported selection keeps each dropped node within its epsilon
    for e, sel in sw.selections.items():
        assert all(s.max_deviation <= e * sel.parameters["epsilon_unit"] + 1e-9 for s in sel.segments)


def test_refinement_only_rerun_matches_a_fresh_select(small_sphere_sweep):
    sw = small_sphere_sweep
    fresh = pcsel.select(datasets.distorted_sphere(32), epsilon=2.0, levels=12, coarse_points=64,
                         dense_points=1024, jobs=1)
    assert sw.selections[2.0].representatives == fresh.representatives


def test_sweep_from_a_results_folder(tmp_path, small_sphere_sweep):
    sw = small_sphere_sweep
    sw.selection.save(tmp_path / "res")
    again = sweep_mod.sweep(tmp_path / "res", "0.25,1,1.5,2,3")
    assert again.counts == sw.counts
    with pytest.raises(ParameterError, match="results folder"):
        sweep_mod.sweep(tmp_path / "res", "1,2", levels=4)
    paths = sweep_mod.write_sweep(again, tmp_path / "out", salient=[5])
    with open(paths["csv"]) as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["representatives"]) for r in rows] == sw.counts
    assert paths["plot"].stat().st_size > 1000
    assert "| epsilon |" in paths["markdown"].read_text()


def test_a_rising_greedy_count_is_replaced_by_the_smaller_epsilons_selection(monkeypatch, small_sphere_sweep):
    base = small_sphere_sweep.selection
    real = sweep_mod.refine_selection

    def fake(sel, epsilon, memo=None):
        out = real(sel, epsilon, memo=memo)
        if epsilon > 2.5:  # pretend the greedy picked more surfaces at a larger epsilon
            extra = [(i, 0) for i in range(len(sel.levels))]
            out = replace(out, representatives=extra)
        return out

    monkeypatch.setattr(sweep_mod, "refine_selection", fake)
    sw = sweep_mod.sweep(base, "1:3:5")
    last = sw.points[-1]
    assert last.greedy_count == len(base.levels)
    assert last.carried_from is not None and last.carried_from < last.epsilon
    assert last.count <= sw.points[-2].count
    assert all(b <= a for a, b in zip(sw.counts, sw.counts[1:]))


@pytest.mark.slow
def test_distorted_sphere_full_size_fig3():
    sw = sweep_mod.sweep("distorted-sphere", "1.5:4:6", levels=32)
    assert all(b <= a for a, b in zip(sw.counts, sw.counts[1:]))
    salient = _salient_level(sw.selection, 64)
    assert all(salient in p.levels for p in sw.points)
    assert sw.selection.baselines["contour-tree"] == [(0, 0), (31, 0)]


def test_cli_select_method_and_sweep(tmp_path):
    from typer.testing import CliRunner

    from pcsel.cli import app

    from .conftest import invoke_twice

    runner = CliRunner()
    res = invoke_twice(runner, ["select", "distorted-sphere", "--epsilon", "2", "--levels", "6", "--method",
                                "contour-tree", "--coarse-points", "32", "--dense-points", "256",
                                "--jobs", "1", "-q", "--out", str(tmp_path / "res")])
    assert res.exit_code == 0, res.output
    sel = pcsel.Selection.load(tmp_path / "res")
    assert sel.representatives == [(0, 0), (5, 0)] and "pcsel" in sel.baselines
    res = invoke_twice(runner, ["sweep", str(tmp_path / "res"), "--epsilon", "2:4:3", "-q",
                                "--out", str(tmp_path / "sw")])
    assert res.exit_code == 0, res.output
    rows = list(csv.DictReader(open(tmp_path / "sw" / "sweep.csv")))
    assert [float(r["epsilon"]) for r in rows] == [2.0, 3.0, 4.0]
    assert int(rows[0]["representatives"]) == len(sel.baselines["pcsel"])  # pcsel's, not the baseline's
    res = invoke_twice(runner, ["sweep", str(tmp_path / "res"), "--levels", "3", "--out", str(tmp_path / "x")])
    assert res.exit_code == 1 and "results folder" in res.output
    res = runner.invoke(app, ["datasets", "list"])
    assert "bucky-ball" in res.output and "value_range" in res.output


def test_cli_sweep_of_an_input_twice(tmp_path):
    """`pcsel sweep distorted-sphere --levels 16` run twice in one folder (the issue): all stages run once
    with the default cache on, then again from the cache -- same sweep (smaller here: 6 levels)."""
    from typer.testing import CliRunner

    from .conftest import invoke_twice

    runner = CliRunner()
    out = tmp_path / "sw"
    res = invoke_twice(runner, ["sweep", "distorted-sphere", "--levels", "6", "--dense-points", "256",
                                "--epsilon", "1:3:3", "--jobs", "1", "-q", "--out", str(out)])
    assert res.exit_code == 0, res.output
    rows = list(csv.DictReader(open(out / "sweep.csv")))
    assert [float(r["epsilon"]) for r in rows] == [1.0, 2.0, 3.0]
    counts = [int(r["representatives"]) for r in rows]
    assert all(b <= a for a, b in zip(counts, counts[1:]))
