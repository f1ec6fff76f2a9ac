"""pcsel as a package: ``python -m build`` makes a wheel, and the demo runs from that wheel.

How the wheel is exercised without a slow fresh virtual environment (installing pcsel's
dependencies -- Open3D, VTK, POT, ... -- takes minutes): the wheel is installed with ``pip install
--no-deps --target WHEEL`` and run, from a folder outside the repository, by the venv's Python with
``PYTHONPATH=WHEEL`` (before site-packages, where the editable install's path entry to this
checkout is) and with the checkout's path removed from ``sys.path`` before anything is imported; the
run asserts that ``pcsel`` comes from ``WHEEL`` and starts the console script the wheel declares
(its ``entry_points.txt``). A module or data file (the report template) missing from the wheel is
then an error: a package is found once, so nothing falls back to the checkout. Only the
dependencies are the venv's. (A clean ``pip install dist/pcsel-*.whl`` into a fresh venv and
``pcsel demo``, ``report``, ``export`` from /tmp were checked by hand; see the README.)
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytest.importorskip("build", reason="needs the 'build' package (the test extra)")
pytest.importorskip("hatchling", reason="needs hatchling (the test extra): the wheel is built without isolation")

#: the wheel's run: drop the checkout from sys.path, check where pcsel comes from, run its console script
BOOT = r"""
import json, os, sys
root, wheel, argv = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
sys.path[:] = [p for p in sys.path if os.path.realpath(p or os.getcwd()) != root]
import pcsel
assert os.path.realpath(pcsel.__file__).startswith(wheel + os.sep), pcsel.__file__
from importlib.metadata import distributions
dist = next(d for d in distributions(path=[wheel]) if d.metadata["Name"] == "pcsel")
main = next(ep for ep in dist.entry_points if ep.group == "console_scripts" and ep.name == "pcsel").load()
if argv:
    sys.argv = ["pcsel", *argv]
    main()
else:  # a Python snippet instead of a command
    exec(sys.argv[4])
"""


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """``python -m build`` (sdist, then the wheel from it), installed into a folder of its own."""
    out = tmp_path_factory.mktemp("dist")
    r = subprocess.run([sys.executable, "-m", "build", "--no-isolation", "--outdir", str(out), str(ROOT)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    wheels = list(out.glob("pcsel-*-py3-none-any.whl"))
    assert len(wheels) == 1 and list(out.glob("pcsel-*.tar.gz")), sorted(p.name for p in out.iterdir())
    target = tmp_path_factory.mktemp("wheel-site")
    r = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-index", "--no-compile",
                        "--disable-pip-version-check", "--target", str(target), str(wheels[0])],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return wheels[0], target.resolve()


def test_wheel_holds_the_package_and_its_data(wheel):
    whl, _ = wheel
    names = zipfile.ZipFile(whl).namelist()
    package = {n for n in names if n.startswith("pcsel/")}
    here = {str(p.relative_to(ROOT)) for p in (ROOT / "pcsel").rglob("*")
            if p.is_file() and "__pycache__" not in p.parts and p.suffix != ".pyc"}
    assert here <= package, sorted(here - package)
    assert "pcsel/viz/report_template.html" in package
    assert not any(n.startswith(("tests/", "benchmarks/", "cache/")) for n in names)
    meta = next(n for n in names if n.endswith(".dist-info/entry_points.txt"))
    assert "pcsel = pcsel.cli:main" in zipfile.ZipFile(whl).read(meta).decode()


def test_demo_runs_from_the_wheel_outside_the_checkout(wheel, tmp_path):
    _, site = wheel
    env = {k: v for k, v in os.environ.items() if k not in ("PCSEL_CACHE", "PYTHONHOME", "PCSEL_SHARED_DATA")}
    env["PYTHONPATH"] = str(site)
    env["_TYPER_STANDARD_TRACEBACK"] = "1"

    def run(*argv, timeout=240):
        r = subprocess.run([sys.executable, "-c", BOOT, str(ROOT), str(site), json.dumps(list(argv))],
                           cwd=tmp_path, env=env, capture_output=True, text=True, timeout=timeout)
        assert r.returncode == 0, f"pcsel {' '.join(argv)} from the wheel:\n{r.stdout[-3000:]}{r.stderr[-3000:]}"
        return r.stdout

    out = run("demo", "--out", "x", "-q")  # the default cache: ./cache of this (temporary) folder
    assert "results written to" in out and (tmp_path / "x" / "selection.json").is_file()
    doc = json.loads((tmp_path / "x" / "selection.json").read_text())
    assert len(doc["levels"]) == 32 and doc["representatives"]
    out = run("export", "x")
    assert (tmp_path / "x" / "vtk" / "representatives.vtm").is_file()
    # the report's page (its template is package data) from the wheel, as the notebook repr shows it
    snippet = "sel = pcsel.Selection.load('x'); html = sel._repr_html_(); assert 'pcsel-data' in html"
    r = subprocess.run([sys.executable, "-c", BOOT, str(ROOT), str(site), "[]", snippet], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
