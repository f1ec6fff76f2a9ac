"""The pcsel command line, as a user runs it."""

from __future__ import annotations

import json

import numpy as np
from typer.testing import CliRunner

import pcsel
from pcsel.cli import app

from .conftest import invoke_twice, sphere_field

runner = CliRunner()


def test_version_and_help():
    r = runner.invoke(app, ["--version"])
    assert r.exit_code == 0 and pcsel.__version__ in r.stdout
    r = runner.invoke(app, ["select", "--help"])
    assert r.exit_code == 0
    for opt in ("--epsilon", "--levels", "--isovalues", "--range", "--isovalue", "--shape", "--dtype",
                "--spacing", "--coarse-points", "--dense-points", "--sampling", "--min-area", "--measure",
                "--refinement", "--seed", "--out", "--overwrite"):
        assert opt in r.stdout


def test_select_round_trip_matches_api(tmp_path):
    np.save(tmp_path / "sphere.npy", sphere_field(24))
    out = tmp_path / "res"
    args = ["select", str(tmp_path / "sphere.npy"), "--epsilon", "2", "--isovalues", "3,5,7,9",
            "--coarse-points", "64", "--dense-points", "1024", "--out", str(out), "-q"]
    r = invoke_twice(runner, args)
    assert r.exit_code == 0, r.output
    assert "representatives" in r.stdout and str(out) in r.stdout
    doc = json.loads((out / "selection.json").read_text())
    api = pcsel.select(tmp_path / "sphere.npy", epsilon=2, isovalues=[3, 5, 7, 9], coarse_points=64,
                       dense_points=1024)
    assert doc["representatives"] == [list(n) for n in api.representatives]
    assert doc["components"] == api.to_dict()["components"]
    # refuses to overwrite without --overwrite, with one line
    r = invoke_twice(runner, args)
    assert r.exit_code == 1 and "--overwrite" in r.output
    assert "Traceback" not in r.output
    r = invoke_twice(runner, args + ["--overwrite"])
    assert r.exit_code == 0


def test_raw_volume_with_spacing(tmp_path):
    """A .raw volume with --shape/--dtype/--spacing (the README's skull line), cache on, cold then warm."""
    sphere_field(16).tofile(tmp_path / "v.raw")
    out = tmp_path / "res"
    r = invoke_twice(runner, ["select", str(tmp_path / "v.raw"), "--shape", "16,16,16", "--dtype", "float32",
                              "--spacing", "1.5,1.5,2", "--levels", "4", "--epsilon", "1.5", "--coarse-points",
                              "32", "--dense-points", "256", "-q", "--out", str(out)])
    assert r.exit_code == 0, r.output
    doc = json.loads((out / "selection.json").read_text())
    assert doc["parameters"]["epsilon_unit"] == 1.5 and len(doc["levels"]) == 4


def test_errors_are_one_line_with_exit_code_1(tmp_path):
    for args, needle in (
        (["select", str(tmp_path / "missing.npy"), "--epsilon", "1"], "missing.npy"),
        (["select", "distorted-sphere", "--epsilon", "-1"], "'epsilon'"),
        (["select", "distorted-sphere", "--epsilon", "1", "--refinement", "magic"], "'refinement'"),
    ):
        r = invoke_twice(runner, args + ["--out", str(tmp_path / "o")])
        assert r.exit_code == 1, r.output
        assert needle in r.output and "Traceback" not in r.output
        assert len([ln for ln in r.output.strip().splitlines() if ln.strip()]) == 1
    assert not (tmp_path / "o").exists()


def test_usage_error_is_exit_code_2():
    r = invoke_twice(runner, ["select", "distorted-sphere"])  # --epsilon missing
    assert r.exit_code == 2


def test_datasets_list():
    r = runner.invoke(app, ["datasets", "list"])
    assert r.exit_code == 0 and "distorted-sphere" in r.stdout and "gauss-blob" in r.stdout


def test_demo_writes_the_results_folder(tmp_path):
    r = invoke_twice(runner, ["demo", "--out", str(tmp_path / "demo"), "-q"])
    assert r.exit_code == 0, r.output
    doc = json.loads((tmp_path / "demo" / "selection.json").read_text())
    assert len(doc["levels"]) == 32 and doc["parameters"]["source"] == "distorted-sphere"
    reps = doc["representatives"]
    assert [0, 0] in reps and [31, 0] in reps and 2 < len(reps) < 32
    assert len(list((tmp_path / "demo" / "representatives").iterdir())) == len(reps)
