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


#: The README's pictures: script, the figure it writes under --out, what it prints.
FIGURES = [
    ("deviation_window", "deviation-window.png", ("surface deviation", "written to")),   # the surface deviation
    ("optimal_refinement", "optimal-refinement.png", ("greedy  :", "exact   :", "written to")),  # refinement="optimal"
    ("auto_levels", "auto-levels.png", ("auto from 8", "(within", "written to")),          # levels="auto"
]


@pytest.mark.parametrize("name, figure, printed", FIGURES, ids=[f[0] for f in FIGURES])
def test_readme_figure_runs_quick(name, figure, printed, tmp_path, monkeypatch, capsys):
    """A README picture's script (examples/<name>.py) writes its figure and says what it shows."""
    script = EXAMPLES / f"{name}.py"
    monkeypatch.setattr(sys, "argv", [str(script), "--quick", "--out", str(tmp_path)])
    runpy.run_path(str(script), run_name="__main__")
    assert (tmp_path / figure).stat().st_size > 10_000
    out = capsys.readouterr().out
    assert all(p in out for p in printed), [p for p in printed if p not in out]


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
