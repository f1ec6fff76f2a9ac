"""ParaView / VTK: ``pcsel export --format vtk`` and ``.vtp .vtk .vtu`` surfaces as input.

The exported files are read back with VTK's own readers (vtkXMLMultiBlockDataReader,
vtkXMLPolyDataReader) and compared with the selection; the same meshes written as .ply, .vtp,
legacy .vtk (polydata and unstructured grid) and .vtu give the same selection; malformed VTK
files are one InputError line naming the file (a reader that aborts runs in a child process).
"""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import pcsel
from pcsel.cli import app
from pcsel.errors import InputError, ParameterError
from pcsel.export import export, export_vtk
from pcsel.io import read_surface_file, write_ply

vtk_np = pytest.importorskip("vtkmodules.util.numpy_support")
from vtkmodules.vtkCommonCore import vtkPoints  # noqa: E402
from vtkmodules.vtkCommonDataModel import (  # noqa: E402
    VTK_TETRA, VTK_TRIANGLE, vtkCellArray, vtkCompositeDataSet, vtkPolyData, vtkUnstructuredGrid)
from vtkmodules.vtkIOLegacy import vtkPolyDataWriter, vtkUnstructuredGridWriter  # noqa: E402
from vtkmodules.vtkIOXML import (  # noqa: E402
    vtkXMLMultiBlockDataReader, vtkXMLPolyDataReader, vtkXMLPolyDataWriter, vtkXMLUnstructuredGridWriter)

runner = CliRunner()
SMALL = dict(epsilon=0.3, coarse_points=64, dense_points=256, jobs=1)


# ----------------------------------------------------------------------------- meshes in every format

def uv_sphere(radius: float, shift: float, n: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """A closed float32 UV sphere: poles + rings, triangles only."""
    th = np.linspace(0, np.pi, n + 1)[1:-1]
    ph = np.linspace(0, 2 * np.pi, 2 * n, endpoint=False)
    t, p = np.meshgrid(th, ph, indexing="ij")
    ring = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], -1).reshape(-1, 3)
    verts = np.vstack([[0, 0, 1], ring, [0, 0, -1]]) * radius + [shift, 0, 0]
    m, r = 2 * n, n - 1
    idx = lambda i, j: 1 + i * m + j % m  # noqa: E731
    tris = [(0, idx(0, j), idx(0, j + 1)) for j in range(m)]
    for i in range(r - 1):
        for j in range(m):
            tris += [(idx(i, j), idx(i + 1, j), idx(i + 1, j + 1)), (idx(i, j), idx(i + 1, j + 1), idx(i, j + 1))]
    last = len(verts) - 1
    tris += [(idx(r - 1, j), last, idx(r - 1, j + 1)) for j in range(m)]
    return verts.astype(np.float32), np.asarray(tris, np.int64)


def to_polydata(verts, tris) -> vtkPolyData:
    pts = vtkPoints()
    pts.SetData(vtk_np.numpy_to_vtk(np.ascontiguousarray(verts), deep=True))
    cells = vtkCellArray()
    offsets = np.arange(0, 3 * len(tris) + 1, 3, dtype=np.int64)
    cells.SetData(vtk_np.numpy_to_vtkIdTypeArray(offsets, deep=True),
                  vtk_np.numpy_to_vtkIdTypeArray(np.ascontiguousarray(tris, np.int64).reshape(-1), deep=True))
    pd = vtkPolyData()
    pd.SetPoints(pts)
    pd.SetPolys(cells)
    return pd


def to_grid(verts, tris, cell_type=VTK_TRIANGLE) -> vtkUnstructuredGrid:
    pd = to_polydata(verts, tris)
    g = vtkUnstructuredGrid()
    g.SetPoints(pd.GetPoints())
    g.SetCells(cell_type, pd.GetPolys())
    return g


def write_vtk(path: Path, data, binary: bool = True) -> Path:
    if path.suffix == ".vtp":
        w = vtkXMLPolyDataWriter()
    elif path.suffix == ".vtu":
        w = vtkXMLUnstructuredGridWriter()
    else:
        w = vtkPolyDataWriter() if isinstance(data, vtkPolyData) else vtkUnstructuredGridWriter()
        if binary:
            w.SetFileTypeToBinary()
    w.SetFileName(str(path))
    w.SetInputData(data)
    assert w.Write() == 1
    return path


MESHES = [uv_sphere(2.0 + 0.25 * k, 0.1 * k) for k in range(6)]


@pytest.fixture(scope="module")
def folders(tmp_path_factory) -> dict:
    """The six spheres as .ply, .vtp, legacy .vtk polydata, .vtu and legacy .vtk unstructured grid."""
    root = tmp_path_factory.mktemp("vtk-inputs")
    out = {}
    for fmt in ("ply", "vtp", "vtk", "vtu", "vtk-grid"):
        d = root / fmt
        d.mkdir()
        for k, (v, t) in enumerate(MESHES):
            name = d / f"sphere_{k}.{fmt.split('-')[0]}"
            if fmt == "ply":
                write_ply(name, v, t)
            else:
                write_vtk(name, to_grid(v, t) if fmt in ("vtu", "vtk-grid") else to_polydata(v, t))
        out[fmt] = d
    mixed = root / "mixed"  # every reader in one folder: .vtp, .vtk polydata, .vtu, .vtk grid, ...
    mixed.mkdir()
    for k, fmt in enumerate(["vtp", "vtk", "vtu", "vtk-grid", "vtp", "vtu"]):
        src = next(out[fmt].glob(f"sphere_{k}.*"))
        (mixed / src.name).write_bytes(src.read_bytes())
    out["mixed"] = mixed
    return out


@pytest.fixture(scope="module")
def ply_selection(folders):
    return pcsel.select(str(folders["ply"]), **SMALL)


def comparable(sel) -> dict:
    doc = sel.to_dict()
    doc["parameters"].pop("source")
    for lv in doc["levels"]:
        lv.pop("source")
    return doc


def test_vtk_inputs_give_the_ply_selection(folders, ply_selection):
    for fmt in ("vtp", "vtk", "vtu", "vtk-grid"):  # the very same vertices and triangles, in file order
        for k, (v, t) in enumerate(MESHES):
            (comp,), _ = read_surface_file(next(folders[fmt].glob(f"sphere_{k}.*")))
            assert np.array_equal(comp.vertices, v) and np.array_equal(comp.triangles, t), (fmt, k)
    for fmt in ("vtp", "mixed"):  # and so the same selection (mixed: each level another reader)
        sel = pcsel.select(str(folders[fmt]), **SMALL)
        assert comparable(sel) == comparable(ply_selection), fmt
        for n in sel.dense:
            assert np.array_equal(sel.dense[n], ply_selection.dense[n])
            assert np.array_equal(sel.surfaces[n].vertices, ply_selection.surfaces[n].vertices)


def test_polygons_strips_tetrahedra_clouds_and_ascii(tmp_path):
    # a quad and a triangle strip, triangulated by vtkTriangleFilter: the area of the unit square, twice
    pts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [0, 1, 1], [1, 1, 1]], float)
    pd = vtkPolyData()
    p = vtkPoints()
    p.SetData(vtk_np.numpy_to_vtk(pts, deep=True))
    pd.SetPoints(p)
    quad, strip = vtkCellArray(), vtkCellArray()
    quad.InsertNextCell(4, [0, 1, 2, 3])
    strip.InsertNextCell(4, [4, 5, 6, 7])
    pd.SetPolys(quad)
    pd.SetStrips(strip)
    for name in ("quads.vtp", "quads.vtk"):
        comps, _ = read_surface_file(write_vtk(tmp_path / name, pd, binary=False))
        assert sorted(c.triangles.shape[0] for c in comps) == [2, 2]
        assert [c.area for c in comps] == pytest.approx([1.0, 1.0])
    # a tetrahedron in an unstructured grid: its four faces (vtkGeometryFilter)
    g = vtkUnstructuredGrid()
    g.SetPoints(p)
    g.InsertNextCell(VTK_TETRA, 4, [0, 1, 3, 4])
    for name in ("tet.vtu", "tet.vtk"):
        (comp,), _ = read_surface_file(write_vtk(tmp_path / name, g, binary=False))
        assert comp.triangles.shape == (4, 3)
        assert comp.area == pytest.approx(1.5 + np.sqrt(3) / 2)
    # points with vertex cells only: a point cloud
    cloud = vtkPolyData()
    cloud.SetPoints(p)
    verts = vtkCellArray()
    for i in range(len(pts)):
        verts.InsertNextCell(1, [i])
    cloud.SetVerts(verts)
    (comp,), _ = read_surface_file(write_vtk(tmp_path / "cloud.vtp", cloud))
    assert comp.is_cloud and np.array_equal(comp.vertices, pts)
    # ASCII legacy and ASCII XML read the same mesh (values as printed)
    v, t = MESHES[0]
    for name, binary in (("ascii.vtk", False),):
        (comp,), _ = read_surface_file(write_vtk(tmp_path / name, to_polydata(v, t), binary=binary))
        assert np.array_equal(comp.triangles, t) and np.allclose(comp.vertices, v, atol=1e-5)
    w = vtkXMLPolyDataWriter()
    w.SetFileName(str(tmp_path / "ascii.vtp"))
    w.SetDataModeToAscii()
    w.SetInputData(to_polydata(v, t))
    w.Write()
    (comp,), _ = read_surface_file(tmp_path / "ascii.vtp")
    assert np.array_equal(comp.triangles, t) and np.allclose(comp.vertices, v, atol=1e-5)


def _malformed(tmp_path: Path) -> dict:
    v, t = MESHES[0]
    good = {s: write_vtk(tmp_path / f"good{s}", to_grid(v, t) if s == ".vtu" else to_polydata(v, t),
                         binary=False) for s in (".vtp", ".vtk", ".vtu")}
    text = {s: p.read_bytes() for s, p in good.items()}
    # an ASCII .vtp whose last cell offset is 10^11: VTK's reader aborts on it (std::bad_alloc)
    w = vtkXMLPolyDataWriter()
    w.SetDataModeToAscii()
    w.SetFileName(str(tmp_path / "ascii.vtp"))
    w.SetInputData(to_polydata(v, t))
    w.Write()
    asc = (tmp_path / "ascii.vtp").read_text()
    head, tail = asc.rsplit('Name="offsets"', 1)
    tail = tail.replace(f" {3 * len(t)}\n", " 100000000000\n", 1)
    assert tail != asc.rsplit('Name="offsets"', 1)[1]
    cases = {
        "garbage.vtp": bytes(range(256)) * 8,
        "garbage.vtk": b"\x00\xff" * 500,
        "garbage.vtu": b"<?xml version='1.0'?><nothing/>",
        "truncated.vtp": text[".vtp"][: len(text[".vtp"]) // 2],
        "truncated.vtu": text[".vtu"][: len(text[".vtu"]) // 2],
        "truncated.vtk": text[".vtk"][: len(text[".vtk"]) // 3],
        "trillion.vtp": text[".vtp"].replace(b'NumberOfPoints="', b'NumberOfPoints="1000000000000', 1),
        "trillion.vtk": text[".vtk"].replace(b"POINTS ", b"POINTS 1000000000000", 1),
        "wrongtype.vtp": text[".vtu"],
        "image.vtk": b"# vtk DataFile Version 3.0\nimage\nASCII\nDATASET STRUCTURED_POINTS\nDIMENSIONS 2 2 2\n",
        "offsets.vtp": (head + 'Name="offsets"' + tail).encode(),
        "badindex.vtk": re.sub(rb"(CONNECTIVITY \w+\s+)\d+", rb"\g<1>999999", text[".vtk"], count=1),
    }
    files = {}
    for name, data in cases.items():
        (tmp_path / name).write_bytes(data)
        files[name] = tmp_path / name
    return files


def test_malformed_vtk_files_are_one_line_errors(tmp_path):
    files = _malformed(tmp_path)
    assert files["badindex.vtk"].read_bytes() != (tmp_path / "good.vtk").read_bytes()
    for name, path in files.items():
        with pytest.raises(InputError) as e:
            read_surface_file(path)
        msg = str(e.value)
        assert msg.startswith(str(path)) and "\n" not in msg, (name, msg)
    # the reader that aborts is reported as such, and this process lives on
    with pytest.raises(InputError, match="VTK's reader failed on it: killed by SIGABRT"):
        read_surface_file(files["offsets.vtp"])
    with pytest.raises(InputError, match="STRUCTURED_POINTS"):
        read_surface_file(files["image.vtk"])
    with pytest.raises(InputError, match="1000000000000"):
        read_surface_file(files["trillion.vtp"])


def test_a_bad_vtk_file_in_a_surface_folder_is_one_line_on_the_command_line(tmp_path, folders):
    import shutil

    d = tmp_path / "levels"
    shutil.copytree(folders["vtp"], d)
    (d / "sphere_3.vtp").write_bytes((d / "sphere_3.vtp").read_bytes()[:300])
    r = runner.invoke(app, ["select", str(d), "--epsilon", "0.3", "--no-cache", "-q", "--jobs", "1",
                            "--out", str(tmp_path / "r")])
    assert r.exit_code == 1
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and "sphere_3.vtp" in lines[0] and lines[0].startswith("error:"), r.output


# ----------------------------------------------------------------------------- export

def read_multiblock(path: Path):
    r = vtkXMLMultiBlockDataReader()
    r.SetFileName(str(path))
    r.Update()
    return r.GetOutput()


def read_polydata(path: Path):
    r = vtkXMLPolyDataReader()
    r.SetFileName(str(path))
    r.Update()
    assert r.GetErrorCode() == 0
    return r.GetOutput()


def field(fd, name):
    arr = fd.GetAbstractArray(name)
    assert arr is not None, name
    if arr.IsA("vtkStringArray"):
        return arr.GetValue(0)
    return vtk_np.vtk_to_numpy(arr)


def check_blocks(out, sel, nodes, kind_values=None):
    from pcsel.viz.report import node_deviations

    mb = read_multiblock(out / "representatives.vtm")
    assert mb.GetNumberOfBlocks() == len(nodes)
    devs = node_deviations(sel)
    comps = {c.node: c for c in sel.components}
    for i, n in enumerate(nodes):
        block = mb.GetBlock(i)
        assert mb.GetMetaData(i).Get(vtkCompositeDataSet.NAME()) == f"L{n[0]}:{n[1]}"
        fd = block.GetFieldData()
        assert field(fd, "level")[0] == n[0] and field(fd, "component")[0] == n[1]
        assert field(fd, "level_value")[0] == sel.levels[n[0]]["value"]
        assert field(fd, "area")[0] == comps[n].area
        assert field(fd, "deviation")[0] == devs[n][1]
        bound = max((s.max_deviation for s in sel.segments if n in s.nodes), default=0.0)
        assert field(fd, "max_deviation")[0] == bound
        assert field(fd, "representative")[0] == int(n in sel.representatives)
        assert field(fd, "node") == f"L{n[0]}:{n[1]}"
        if kind_values is not None:
            assert field(fd, "isovalue")[0] == kind_values(n)
        surf = sel.surfaces[n]
        pts = vtk_np.vtk_to_numpy(block.GetPoints().GetData())
        assert np.array_equal(pts, np.asarray(surf.vertices, np.float64))
        if surf.is_cloud:
            assert block.GetNumberOfPolys() == 0 and block.GetNumberOfVerts() == len(pts)
        else:
            conn = vtk_np.vtk_to_numpy(block.GetPolys().GetConnectivityArray()).reshape(-1, 3)
            assert np.array_equal(conn, surf.triangles)
    eps = mb.GetFieldData()
    assert field(eps, "epsilon")[0] == sel.parameters["epsilon"]
    assert field(eps, "epsilon_world")[0] == sel.parameters["epsilon_world"]


def check_graph(out, sel):
    g = read_polydata(out / "graph.vtp")
    nodes = [c.node for c in sel.components]
    pts = vtk_np.vtk_to_numpy(g.GetPoints().GetData())
    assert np.array_equal(pts, [(lv, c, 0) for lv, c in nodes])
    pd = g.GetPointData()
    assert field(pd, "area").tolist() == [c.area for c in sel.components]
    assert field(pd, "level_value").tolist() == [sel.levels[lv]["value"] for lv, _ in nodes]
    assert field(pd, "representative").tolist() == [int(n in sel.representatives) for n in nodes]
    assert field(pd, "dense_points").tolist() == [c.dense_points for c in sel.components]
    path_of = {n: k for k, p in enumerate(sel.paths) for n in p}
    assert field(pd, "path").tolist() == [path_of[n] for n in nodes]
    for name, chosen in sel.baselines.items():
        assert field(pd, f"baseline_{name}").tolist() == [int(n in chosen) for n in nodes]
    # cells: one vertex per node, then the edges, then the segments (representative to representative)
    segs = [s for s in sel.segments if s.start != s.end]
    assert g.GetNumberOfVerts() == len(nodes) and g.GetNumberOfLines() == len(sel.edges) + len(segs)
    lines = vtk_np.vtk_to_numpy(g.GetLines().GetConnectivityArray()).reshape(-1, 2)
    want = [(nodes.index(e.source), nodes.index(e.target)) for e in sel.edges] + \
        [(nodes.index(s.start), nodes.index(s.end)) for s in segs]
    assert lines.tolist() == [list(x) for x in want]
    cd = g.GetCellData()
    kind = field(cd, "kind")
    assert kind.tolist() == [0] * len(nodes) + [1] * len(sel.edges) + [2] * len(segs)
    dist = field(cd, "distance")
    assert dist[kind == 1].tolist() == [e.distance for e in sel.edges] and np.isnan(dist[kind != 1]).all()
    assert field(cd, "max_deviation")[kind == 2].tolist() == [s.max_deviation for s in segs]
    assert field(g.GetFieldData(), "level_values").tolist() == [lv["value"] for lv in sel.levels]


def test_export_reads_back_with_vtk_readers(ply_selection, tmp_path):
    sel = ply_selection
    done = export_vtk(sel, tmp_path / "vtk")
    assert done.nodes == list(sel.representatives)
    check_blocks(tmp_path / "vtk", sel, sel.representatives)
    check_graph(tmp_path / "vtk", sel)
    doc = json.loads((tmp_path / "vtk" / "export.json").read_text())
    assert doc["nodes"] == [list(n) for n in sel.representatives] and doc["format"] == "vtk"
    # every component, interior nodes carrying their deviation
    export_vtk(sel, tmp_path / "all", all=True)
    check_blocks(tmp_path / "all", sel, [c.node for c in sel.components])
    # an exported surface is an input pcsel reads
    (comp,), _ = read_surface_file(next((tmp_path / "vtk" / "representatives").glob("*.vtp")))
    assert comp.triangles.shape[1] == 3


def test_export_of_a_loaded_selection_and_isovalues(ply_selection, tmp_path):
    loaded = pcsel.Selection.load(ply_selection.save(tmp_path / "res"))
    export(loaded, tmp_path / "vtk", "vtk")
    check_blocks(tmp_path / "vtk", loaded, loaded.representatives)
    check_graph(tmp_path / "vtk", loaded)
    # isovalue: the level's value for a sweep, the one isovalue for a time series
    sweep = dataclasses.replace(ply_selection, parameters={**ply_selection.parameters, "kind": "isovalues"})
    export_vtk(sweep, tmp_path / "sweep")
    check_blocks(tmp_path / "sweep", sweep, sweep.representatives, lambda n: sweep.levels[n[0]]["value"])
    series = dataclasses.replace(ply_selection, parameters={**ply_selection.parameters, "kind": "time-series",
                                                            "isovalue": 0.25})
    export_vtk(series, tmp_path / "series")
    check_blocks(tmp_path / "series", series, series.representatives, lambda n: 0.25)
    with pytest.raises(ParameterError, match="'format' parameter of export"):
        export(loaded, tmp_path / "x", "obj")


def test_export_of_point_cloud_results(tmp_path):
    rng = np.random.default_rng(0)
    d = tmp_path / "clouds"
    d.mkdir()
    for k in range(4):
        p = rng.normal(size=(200, 3))
        np.save(d / f"cloud_{k}.npy", p / np.linalg.norm(p, axis=1, keepdims=True) * (2 + 0.3 * k))
    sel = pcsel.select(str(d), **SMALL)
    export_vtk(sel, tmp_path / "vtk", all=True)
    check_blocks(tmp_path / "vtk", sel, [c.node for c in sel.components])
    check_graph(tmp_path / "vtk", sel)


def test_export_command_refuses_what_it_must_not_replace(ply_selection, tmp_path, monkeypatch):
    res = ply_selection.save(tmp_path / "res")
    r = runner.invoke(app, ["export", str(res)])
    assert r.exit_code == 0, r.output
    assert (res / "vtk" / "representatives.vtm").is_file() and (res / "vtk" / "graph.vtp").is_file()
    assert "representatives.vtm" in "".join(r.output.split())  # (rich wraps long paths)
    r = runner.invoke(app, ["export", str(res), "--format", "vtk"])  # exists: refused without --overwrite
    assert r.exit_code == 1 and "--overwrite" in r.output and len(r.output.strip().splitlines()) == 1
    before = (res / "vtk" / "export.json").stat().st_mtime_ns
    r = runner.invoke(app, ["export", str(res), "--overwrite", "--all"])
    assert r.exit_code == 0, r.output
    assert (res / "vtk" / "export.json").stat().st_mtime_ns != before
    assert json.loads((res / "vtk" / "export.json").read_text())["components"] == "all"
    other = tmp_path / "mine"
    other.mkdir()
    (other / "notes.txt").write_text("keep me")
    for args, why in [(["--out", str(other), "--overwrite"], "not a pcsel export folder"),
                      (["--out", str(res), "--overwrite"], "results folder"),
                      (["--out", str(tmp_path), "--overwrite"], "results folder"),
                      (["--format", "obj"], "'format' parameter of export"),
                      (["--out", str(tmp_path / "f.txt")], "is not a folder")]:
        (tmp_path / "f.txt").write_text("x")
        r = runner.invoke(app, ["export", str(res), *args])
        assert r.exit_code == 1 and why in r.output, (args, r.output)
        assert len(r.output.strip().splitlines()) == 1, r.output
    assert (other / "notes.txt").read_text() == "keep me" and (res / "selection.json").is_file()
    r = runner.invoke(app, ["export", str(tmp_path / "nothing")])
    assert r.exit_code == 1 and "no such results folder" in r.output
    # an export folder that holds the working directory is never replaced
    monkeypatch.chdir(res / "vtk" / "representatives")
    r = runner.invoke(app, ["export", str(res), "--overwrite"])
    assert r.exit_code == 1 and "working directory" in r.output
