"""Start-up stays cheap: ``import pcsel`` and the CLI's help/version load none of the heavy stack.

Each check runs in a fresh interpreter (this test process has long imported
everything) and reports ``sys.modules`` at exit. No timings here: those are
``benchmarks/bench_startup.py``'s.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

#: loaded only where a stage first needs them
HEAVY = ("ot", "open3d", "vtk", "sklearn")

_WRAPPER = """
import contextlib, io, json, sys
sys.argv = ["pcsel"] + json.loads(sys.argv[1])
out = io.StringIO()
code = 0
with contextlib.redirect_stdout(out):
    from pcsel.cli import main
    try:
        main()
    except SystemExit as exc:
        code = exc.code or 0
print(json.dumps({"code": code, "stdout": out.getvalue(), "modules": sorted(sys.modules)}))
"""


def _run(code: str, *args: str) -> dict:
    proc = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _heavy(modules) -> list[str]:
    return [m for m in modules if m.split(".")[0] in HEAVY]


@pytest.mark.parametrize("args", [["--help"], ["--version"], ["select", "--help"], ["sweep", "--help"],
                                  ["report", "--help"], ["view", "--help"], ["datasets", "list"]],
                         ids=" ".join)
def test_cli_does_not_load_heavy_stack(args):
    r = _run(_WRAPPER, json.dumps(args))
    assert r["code"] == 0, r["stdout"]
    assert r["stdout"].strip()
    assert _heavy(r["modules"]) == [], f"pcsel {' '.join(args)} imported {_heavy(r['modules'])}"


def test_version_is_printed():
    import pcsel

    r = _run(_WRAPPER, json.dumps(["--version"]))
    assert r["stdout"].strip() == f"pcsel {pcsel.__version__}"


def test_import_pcsel_is_light():
    r = _run("import json, sys, pcsel\nprint(json.dumps({'modules': sorted(sys.modules)}))")
    assert _heavy(r["modules"]) == []
    assert "numpy" not in r["modules"] and "scipy" not in r["modules"]


PUBLIC = ("select", "Selection", "Volume", "read_volume", "datasets", "mcf_distance", "transport_plan",
          "TransportPlan", "hausdorff", "surfaces", "Parametric", "Implicit", "BezierPatch", "BezierTriangle",
          "PcselError", "InputError", "ParameterError", "SolverError",
          "__version__")


def test_public_names_resolve_lazily():
    code = """
import json, sys, types
import pcsel
listed = dir(pcsel)
from pcsel import select
import pcsel.pipeline  # also imports the pcsel.hausdorff submodule
out = {n: type(getattr(pcsel, n)).__name__ for n in pcsel.__all__}
out["__listed__"] = listed
out["__select_same__"] = select is pcsel.select is pcsel.pipeline.select
out["__hausdorff_module__"] = sys.modules["pcsel.hausdorff"].hausdorff is pcsel.hausdorff
try:
    pcsel.no_such_name
except AttributeError:
    out["__missing__"] = "AttributeError"
print(json.dumps(out))
"""
    r = _run(code)
    for name in PUBLIC:
        assert name in r["__listed__"], name
        assert name in r, name
    assert r["select"] == r["hausdorff"] == r["read_volume"] == "function"  # not the hausdorff submodule
    assert r["datasets"] == "module"
    assert r["Selection"] == r["Volume"] == r["TransportPlan"] == "type"
    assert r["__version__"] == "str"
    assert r["__select_same__"] and r["__hausdorff_module__"]
    assert r["__missing__"] == "AttributeError"


def test_public_names_in_process():
    import pcsel

    assert set(PUBLIC) <= set(dir(pcsel)) and set(pcsel.__all__) == set(PUBLIC)
    assert callable(pcsel.select) and callable(pcsel.hausdorff)
    assert issubclass(pcsel.InputError, pcsel.PcselError) and issubclass(pcsel.PcselError, ValueError)
    from pcsel import Selection, datasets, select  # noqa: F401
    import pcsel.selection

    assert pcsel.Selection is pcsel.selection.Selection
