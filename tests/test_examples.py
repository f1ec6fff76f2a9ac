"""The examples gallery runs, reduced (``--quick``), in this process."""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
SCRIPTS = sorted(EXAMPLES.glob("fig*.py"))


def test_one_script_per_figure():
    names = {p.stem for p in SCRIPTS}
    assert names == {"fig3_distorted_sphere", "fig4a_gauss_blob", "fig4b_bucky_ball",
                     "fig4c_rayleigh_taylor", "fig4d_5jets"}
    for p in SCRIPTS:
        text = p.read_text()
        assert text.startswith('"""') and "# %%" in text and "--quick" in text


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.stem)
def test_example_runs_quick(script, tmp_path, monkeypatch, capsys):
    out = tmp_path / script.stem
    monkeypatch.setattr(sys, "argv", [str(script), "--quick", "--out", str(out)])
    runpy.run_path(str(script), run_name="__main__")
    assert (out / "results" / "selection.json").is_file()
    for name in ("sweep.csv", "sweep.md", "sweep.png"):
        assert (out / "sweep" / name).stat().st_size > 0
    assert "written to" in capsys.readouterr().out


def test_deviation_window_figure_runs_quick(tmp_path, monkeypatch, capsys):
    """The README's picture of the surface deviation (examples/deviation_window.py)."""
    script = EXAMPLES / "deviation_window.py"
    monkeypatch.setattr(sys, "argv", [str(script), "--quick", "--out", str(tmp_path)])
    runpy.run_path(str(script), run_name="__main__")
    assert (tmp_path / "deviation-window.png").stat().st_size > 10_000
    out = capsys.readouterr().out
    assert "surface deviation" in out and "written to" in out


def test_torus_genus_change_runs(monkeypatch, capsys):
    """examples/torus_genus_change.py: analytic tori (Parametric, then Implicit past the genus change)
    against the marching cubes of the same family as a volume."""
    script = EXAMPLES / "torus_genus_change.py"
    monkeypatch.setattr(sys, "argv", [str(script), "--quick"])
    runpy.run_path(str(script), run_name="__main__")
    out = capsys.readouterr().out
    assert "genus 1 -> 0 between level 6" in out
    assert "analytic (Parametric / Implicit): representatives at levels [0," in out
    assert "marching cubes of the volume:     representatives at levels [0," in out
    assert out.count("Parametric  1.0000 |") == 7  # quadrature areas of the tori: exact


def test_optimal_refinement_figure_runs_quick(tmp_path, monkeypatch, capsys):
    """The README's picture of refinement="optimal" (examples/optimal_refinement.py)."""
    script = EXAMPLES / "optimal_refinement.py"
    monkeypatch.setattr(sys, "argv", [str(script), "--quick", "--out", str(tmp_path)])
    runpy.run_path(str(script), run_name="__main__")
    assert (tmp_path / "optimal-refinement.png").stat().st_size > 10_000
    out = capsys.readouterr().out
    assert "greedy  :" in out and "exact   :" in out and "written to" in out


def test_auto_levels_figure_runs_quick(tmp_path, monkeypatch, capsys):
    """The README's picture of levels="auto" (examples/auto_levels.py)."""
    script = EXAMPLES / "auto_levels.py"
    monkeypatch.setattr(sys, "argv", [str(script), "--quick", "--out", str(tmp_path)])
    runpy.run_path(str(script), run_name="__main__")
    assert (tmp_path / "auto-levels.png").stat().st_size > 10_000
    out = capsys.readouterr().out
    assert "auto from 8" in out and "(within" in out and "written to" in out
