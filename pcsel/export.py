"""Exporting a selection for other tools: ParaView / VTK files.

``export_vtk(sel, folder)`` (``pcsel export RES --format vtk``) writes a folder:

- ``representatives.vtm`` -- a VTK multiblock of one ``.vtp`` surface per
  representative (every component with ``all=True``), in
  ``representatives/``, each block named ``L{level}:{component}`` and
  carrying its facts as field data: ``level``, ``component``,
  ``level_value`` (the isovalue of a sweep, the time step's value or the
  surface level's value), ``isovalue`` (sweeps and time series),
  ``area``, ``deviation`` (from the interpolation between the
  representatives around it: 0 for a representative), ``max_deviation``
  (the largest deviation of the segments the block ends or lies on: what
  a representative stands for), ``path``, ``representative`` (1 or 0) and
  ``node`` (the name, a string). Meshes are polygons; a component without
  triangles (cloud input) is its points as vertex cells. The multiblock's
  own field data holds ``epsilon`` and ``epsilon_world``.
- ``graph.vtp`` -- the graph: one point per component at ``(level,
  component, 0)`` with a vertex cell, the node facts as point data (the
  ones above plus ``coarse_points``, ``dense_points``, ``centroid``, ``segment``
  and one ``baseline_<method>`` flag per baseline), then the matching edges
  and the segments (representative to representative) as lines, with cell
  data ``kind`` (0 node, 1 edge, 2 segment), ``distance`` (edges' coarse MCF
  distance), ``max_deviation`` (segments) and ``path``; NaN where a value
  does not apply. Field data: ``level_values`` (one per level), ``epsilon``,
  ``epsilon_world``.
- ``export.json`` -- what was written (pcsel version, format, nodes in block
  order); it marks the folder as pcsel's own, so ``overwrite=True`` may
  replace it, and nothing else.

The folder is written next to its place and renamed into it (as results
folders are), so it is never half-written.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError, check_choice

__all__ = ["FORMATS", "VtkExport", "export", "export_vtk", "check_export_folder", "MARKER"]

FORMATS = ("vtk",)

#: The file that marks an export folder (and lists what it holds).
MARKER = "export.json"

_KIND_NODE, _KIND_EDGE, _KIND_SEGMENT = 0, 1, 2


@dataclass(frozen=True)
class VtkExport:
    """What :func:`export_vtk` wrote.

    Attributes
    ----------
    folder : Path
    surfaces : Path
        ``representatives.vtm``.
    graph : Path
        ``graph.vtp``.
    nodes : list of (level, component)
        The multiblock's blocks, in order.
    """

    folder: Path
    surfaces: Path
    graph: Path
    nodes: list


def export(sel, folder, format: str = "vtk", **kwargs):
    """Export ``sel`` in ``format`` (only ``"vtk"`` so far: :func:`export_vtk`)."""
    check_choice("format", format, "export", FORMATS)
    return export_vtk(sel, folder, **kwargs)


def check_export_folder(folder, overwrite: bool = False, results=None) -> None:
    """Refuse an export folder whose replacement would lose anything that is not an export.

    Refused whatever ``overwrite`` says: a file; a non-empty folder without
    ``export.json`` (pcsel replaces only its own exports); the results folder
    ``results`` or a folder containing it; a folder containing the working
    directory. An existing export folder is replaced only with ``overwrite``.
    """
    out = Path(folder)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder.")
    dst = out.resolve()
    if results is not None:
        res = Path(results).resolve()
        if dst == res or dst in res.parents:
            raise InputError(f"{out}: is or contains the results folder {results}; replacing it would delete "
                             f"the results. Export somewhere else (default: {Path(results) / 'vtk'}).")
    if not out.exists():
        return
    try:
        foreign = any(out.iterdir()) and not (out / MARKER).is_file()
    except OSError as exc:
        raise InputError(f"{out}: cannot read the folder ({exc.strerror or exc}).") from None
    if foreign:
        raise InputError(f"{out}: exists and is not a pcsel export folder (no {MARKER}); pcsel only replaces "
                         f"its own. Export somewhere else.")
    if not overwrite:
        raise InputError(f"{out}: output folder exists; pass overwrite=True to replace it.")
    cwd = Path.cwd().resolve()
    if dst == cwd or dst in cwd.parents:
        raise InputError(f"{out}: output folder contains the working directory; replacing it would delete "
                         f"that. Export somewhere else.")


def export_vtk(sel, folder, *, all: bool = False, overwrite: bool = False, results=None) -> VtkExport:
    """Write ``sel`` as ParaView / VTK files (see the module docstring).

    Parameters
    ----------
    sel : Selection
        A fresh :func:`pcsel.select` result or a loaded results folder.
    folder : path
        The folder to write (``pcsel export`` default: ``RESULTS/vtk``).
    all : bool
        Every component in the multiblock, not only the representatives.
    overwrite : bool
        Replace an existing export folder (never any other folder).
    results : path, optional
        The results folder ``sel`` was loaded from: ``folder`` may not be it
        or contain it.

    Raises
    ------
    InputError
        The folder is refused (:func:`check_export_folder`) or cannot be
        written; nothing is then changed.
    """
    from .selection import write_folder

    out = Path(folder)
    check_export_folder(out, overwrite, results)
    nodes = write_folder(out, lambda tmp: _write(sel, tmp, all), "the export")
    return VtkExport(out, out / "representatives.vtm", out / "graph.vtp", nodes)


# ----------------------------------------------------------------------------- facts per node

def _node_facts(sel) -> dict:
    """(level, component) -> the values written for it (blocks' field data, graph point data)."""
    from .viz.report import node_deviations

    devs = node_deviations(sel)
    reps = set(map(tuple, sel.representatives))
    path_of = {tuple(n): k for k, p in enumerate(sel.paths) for n in p}
    bound = {}
    for s in sel.segments:  # the largest deviation of the segments a node ends or lies on
        for n in s.nodes:
            bound[tuple(n)] = max(bound.get(tuple(n), 0.0), s.max_deviation)
    values = {lv["index"]: float(lv["value"]) for lv in sel.levels}
    kind = sel.parameters.get("kind")
    iso = sel.parameters.get("isovalue")
    out = {}
    for c in sel.components:
        n = c.node
        seg, dev = devs.get(n, (None, 0.0))
        value = values.get(n[0], math.nan)
        isovalue = value if kind == "isovalues" else float(iso) if kind == "time-series" and iso is not None \
            else None
        out[n] = dict(level=n[0], component=n[1], level_value=value, isovalue=isovalue, area=float(c.area),
                      deviation=float(dev), max_deviation=float(bound.get(n, 0.0)),
                      path=path_of.get(n, -1), segment=-1 if seg is None else seg,
                      representative=int(n in reps), coarse_points=c.coarse_points, dense_points=c.dense_points,
                      centroid=[float(x) for x in c.centroid])
    return out


def _geometry(sel, node):
    """``(vertices, triangles)`` of a node: its mesh, else its dense (or coarse) cloud."""
    surf = sel.surfaces.get(node)
    if surf is not None and len(surf.vertices):
        return np.asarray(surf.vertices, np.float64), np.asarray(surf.triangles)
    for clouds in (sel.dense, sel.coarse):
        cloud = clouds.get(node)
        if cloud is not None and len(cloud):
            return np.asarray(cloud, np.float64), np.zeros((0, 3), np.int64)
    return np.zeros((0, 3)), np.zeros((0, 3), np.int64)


# ----------------------------------------------------------------------------- VTK objects

def _cells(counts, connectivity):
    """A vtkCellArray of cells with ``counts`` points each, from their concatenated point ids."""
    from vtkmodules.util.numpy_support import numpy_to_vtkIdTypeArray
    from vtkmodules.vtkCommonDataModel import vtkCellArray

    offsets = np.zeros(len(counts) + 1, np.int64)
    np.cumsum(counts, out=offsets[1:])
    cells = vtkCellArray()
    cells.SetData(numpy_to_vtkIdTypeArray(offsets.astype(np.int64), deep=True),
                  numpy_to_vtkIdTypeArray(np.ascontiguousarray(connectivity, np.int64), deep=True))
    return cells


def _points(xyz):
    from vtkmodules.util.numpy_support import numpy_to_vtk
    from vtkmodules.vtkCommonCore import vtkPoints

    pts = vtkPoints()
    pts.SetData(numpy_to_vtk(np.ascontiguousarray(xyz, np.float64).reshape(-1, 3), deep=True))
    return pts


def _array(name, values, dtype=np.float64):
    from vtkmodules.util.numpy_support import numpy_to_vtk

    arr = numpy_to_vtk(np.ascontiguousarray(np.asarray(values, dtype=dtype)), deep=True)
    arr.SetName(name)
    return arr


def _string(name, text):
    from vtkmodules.vtkCommonCore import vtkStringArray

    arr = vtkStringArray()
    arr.SetName(name)
    arr.InsertNextValue(text)
    return arr


def _surface(vertices, triangles):
    """vtkPolyData of a mesh (polygons) or a cloud (one vertex cell per point)."""
    from vtkmodules.vtkCommonDataModel import vtkPolyData

    pd = vtkPolyData()
    pd.SetPoints(_points(vertices))
    if len(triangles):
        pd.SetPolys(_cells(np.full(len(triangles), 3), np.asarray(triangles).reshape(-1)))
    elif len(vertices):
        pd.SetVerts(_cells(np.ones(len(vertices), np.int64), np.arange(len(vertices))))
    return pd


_INT_FIELDS = ("level", "component", "path", "segment", "representative", "coarse_points", "dense_points")
_FLOAT_FIELDS = ("level_value", "area", "deviation", "max_deviation")


def _write(sel, folder: Path, all_components: bool) -> list:
    from vtkmodules.vtkCommonCore import vtkObject
    from vtkmodules.vtkCommonDataModel import vtkCompositeDataSet, vtkMultiBlockDataSet, vtkPolyData
    from vtkmodules.vtkIOXML import vtkXMLMultiBlockDataWriter, vtkXMLPolyDataWriter

    from .selection import _safe_text

    vtkObject.GlobalWarningDisplayOff()
    facts = _node_facts(sel)
    order = [c.node for c in sel.components] if all_components else [tuple(n) for n in sel.representatives]
    eps = float(sel.parameters.get("epsilon", math.nan))
    eps_world = float(sel.parameters.get("epsilon_world", eps))

    # the surfaces: one block per node
    mb = vtkMultiBlockDataSet()
    mb.SetNumberOfBlocks(len(order))
    for i, n in enumerate(order):
        pd = _surface(*_geometry(sel, n))
        f = facts[n]
        fd = pd.GetFieldData()
        for key in _INT_FIELDS[:5]:
            fd.AddArray(_array(key, [f[key]], np.int64))
        for key in _FLOAT_FIELDS:
            fd.AddArray(_array(key, [f[key]]))
        if f["isovalue"] is not None:
            fd.AddArray(_array("isovalue", [f["isovalue"]]))
        fd.AddArray(_string("node", f"L{n[0]}:{n[1]}"))
        mb.SetBlock(i, pd)
        mb.GetMetaData(i).Set(vtkCompositeDataSet.NAME(), f"L{n[0]}:{n[1]}")
    mfd = mb.GetFieldData()
    mfd.AddArray(_array("epsilon", [eps]))
    mfd.AddArray(_array("epsilon_world", [eps_world]))
    mfd.AddArray(_string("source", _safe_text(str(sel.parameters.get("source", "")))))
    writer = vtkXMLMultiBlockDataWriter()
    writer.SetFileName(str(folder / "representatives.vtm"))
    writer.SetInputData(mb)
    if writer.Write() != 1:
        raise OSError(f"VTK could not write {folder / 'representatives.vtm'}")

    # the graph: nodes as points with a vertex cell each, then edges and segments as lines
    nodes = [c.node for c in sel.components]
    index = {n: k for k, n in enumerate(nodes)}
    g = vtkPolyData()
    g.SetPoints(_points([(n[0], n[1], 0.0) for n in nodes] or np.zeros((0, 3))))
    g.SetVerts(_cells(np.ones(len(nodes), np.int64), np.arange(len(nodes))))
    lines = [(index[tuple(e.source)], index[tuple(e.target)]) for e in sel.edges]
    segs = [(index[tuple(s.start)], index[tuple(s.end)]) for s in sel.segments if tuple(s.start) != tuple(s.end)]
    g.SetLines(_cells(np.full(len(lines) + len(segs), 2), np.asarray(lines + segs, np.int64).reshape(-1)))
    pdata = g.GetPointData()
    for key in _INT_FIELDS:
        pdata.AddArray(_array(key, [facts[n][key] for n in nodes], np.int64))
    for key in _FLOAT_FIELDS:
        pdata.AddArray(_array(key, [facts[n][key] for n in nodes]))
    pdata.AddArray(_array("isovalue", [math.nan if facts[n]["isovalue"] is None else facts[n]["isovalue"]
                                        for n in nodes]))
    cen = _array("centroid", np.asarray([facts[n]["centroid"] for n in nodes] or np.zeros((0, 3))).reshape(-1, 3))
    pdata.AddArray(cen)
    for name, chosen in sel.baselines.items():
        chosen = set(map(tuple, chosen))
        pdata.AddArray(_array(f"baseline_{_safe_text(name)}", [int(n in chosen) for n in nodes], np.int64))
    nan = math.nan
    real_segs = [s for s in sel.segments if tuple(s.start) != tuple(s.end)]
    path_of = {tuple(n): k for k, p in enumerate(sel.paths) for n in p}
    cdata = g.GetCellData()  # cells in VTK's order: vertices, then lines
    cdata.AddArray(_array("kind", [_KIND_NODE] * len(nodes) + [_KIND_EDGE] * len(lines)
                          + [_KIND_SEGMENT] * len(segs), np.int64))
    cdata.AddArray(_array("distance", [nan] * len(nodes) + [float(e.distance) for e in sel.edges]
                          + [nan] * len(segs)))
    cdata.AddArray(_array("max_deviation", [nan] * len(nodes) + [nan] * len(lines)
                          + [float(s.max_deviation) for s in real_segs]))
    cdata.AddArray(_array("path", [facts[n]["path"] for n in nodes]
                          + [path_of.get(tuple(e.source), -1) for e in sel.edges]
                          + [s.path for s in real_segs], np.int64))
    gfd = g.GetFieldData()
    gfd.AddArray(_array("level_values", [float(lv["value"]) for lv in sel.levels]))
    gfd.AddArray(_array("epsilon", [eps]))
    gfd.AddArray(_array("epsilon_world", [eps_world]))
    writer = vtkXMLPolyDataWriter()
    writer.SetFileName(str(folder / "graph.vtp"))
    writer.SetInputData(g)
    if writer.Write() != 1:
        raise OSError(f"VTK could not write {folder / 'graph.vtp'}")

    from . import __version__

    with open(folder / MARKER, "w", encoding="utf-8") as fh:
        json.dump(dict(pcsel_version=__version__, format="vtk", surfaces="representatives.vtm",
                       graph="graph.vtp", components="all" if all_components else "representatives",
                       nodes=[list(n) for n in order]), fh, indent=1)
    return order
