"""The result of a selection and its results folder.

A results folder holds:

- ``selection.json`` -- parameters, levels, components, edges, paths,
  segments and representatives (schema in the README; stable).
- ``representatives/`` -- every selected component as a PLY mesh (a PLY
  cloud for cloud input), named ``level{L:03d}_component{C:03d}.ply``.
- ``clouds.zarr`` -- the coarse and dense clouds used, per component, in a
  CSR-like layout (``points``, ``offsets``, ``nodes``), so anyone can re-check.
- ``surfaces.zarr`` -- every component's mesh in the same layout (for the
  viewers and reports).

The folder is written next to its final place and renamed into it, so an
error never leaves a half-written folder.

Everything :meth:`Selection.load` reads back is checked before it is used:
``selection.json`` against schema 1 (:func:`validate_document`: a small
declarative schema -- types, finite numbers, ranges, that every node an edge,
path, segment, representative or baseline names is a listed component, that
segments lie on their paths -- with one message template), and every array of
``clouds.zarr`` and ``surfaces.zarr`` against the BLAKE2b-160 checksum that
``selection.json`` records for it under ``checksums`` (written last, after the
arrays). Any failure is an :class:`~pcsel.errors.InputError` of one line
naming the file.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .components import Component
from .errors import InputError, ParameterError
from .matching import Edge, Node

__all__ = ["Selection", "ComponentRecord", "SegmentRecord", "SCHEMA_VERSION", "check_output", "validate_document"]

SCHEMA_VERSION = 1


@dataclass(frozen=True)
class ComponentRecord:
    """Per-component facts stored in ``selection.json``."""

    level: int
    component: int
    area: float
    coarse_points: int
    dense_points: int
    centroid: tuple[float, float, float]

    @property
    def node(self) -> Node:
        return (self.level, self.component)


@dataclass(frozen=True)
class SegmentRecord:
    """An accepted sub-path: its nodes and the deviation of each interior node."""

    path: int
    nodes: tuple[Node, ...]
    deviations: tuple[float, ...]

    @property
    def start(self) -> Node:
        return self.nodes[0]

    @property
    def end(self) -> Node:
        return self.nodes[-1]

    @property
    def max_deviation(self) -> float:
        return max(self.deviations, default=0.0)


@dataclass(eq=False)
class Selection:
    """Representatives of a set of surfaces, with everything that led to them.

    Attributes
    ----------
    parameters : dict
        Every parameter of the run (epsilon in user units and world units).
    levels : list of dict
        ``index``, ``value``, ``source``, ``components``, ``dropped`` (areas).
    components : list of ComponentRecord
    edges : list of Edge
        Matching edges between consecutive levels, with coarse MCF distance.
    paths : list of list of (level, component)
    segments : list of SegmentRecord
    representatives : list of (level, component)
        Both ends of every segment (every path of one included), sorted.
    surfaces : dict (level, component) -> Component
    coarse, dense : dict (level, component) -> (N, 3) float64 ndarray
    notes : list of str
        Warnings about the run a user should read (e.g. epsilon below the
        sampling resolution).
    baselines : dict of str -> list of (level, component)
        Representatives other methods (e.g. ``"contour-tree"``) choose on the
        same components, for comparison in reports and figures.
    """

    version: str
    parameters: dict
    levels: list
    components: list
    edges: list
    paths: list
    segments: list
    representatives: list
    surfaces: dict = field(default_factory=dict, repr=False)
    coarse: dict = field(default_factory=dict, repr=False)
    dense: dict = field(default_factory=dict, repr=False)
    notes: list = field(default_factory=list)
    baselines: dict = field(default_factory=dict)

    # ------------------------------------------------------------------ views
    def __repr__(self) -> str:
        return (f"Selection({len(self.representatives)} representatives of {len(self.components)} "
                f"components on {len(self.levels)} levels, {len(self.paths)} paths, "
                f"epsilon={self.parameters.get('epsilon')})")

    def summary(self) -> str:
        """A few lines for humans."""
        dropped = sum(len(lv["dropped"]) for lv in self.levels)
        empty = sum(1 for lv in self.levels if lv["components"] == 0)
        lines = [
            f"{len(self.levels)} levels, {len(self.components)} components"
            + (f" ({dropped} below min_area {self.parameters['min_area']:.3g} dropped)" if dropped else "")
            + (f", {empty} empty levels" if empty else ""),
            f"{len(self.paths)} paths, {len(self.segments)} segments",
            f"{len(self.representatives)} representatives (epsilon {self.parameters['epsilon']:g}"
            + (f" = {self.parameters['epsilon_world']:.4g} world units)" if self.parameters["epsilon_unit"] != 1 else ")"),
        ]
        return "\n".join(lines)

    def is_representative(self, node) -> bool:
        return tuple(node) in set(self.representatives)

    # ------------------------------------------------------------------ Open3D
    def _node(self, node, func: str) -> tuple[int, int]:
        try:
            key = (int(node[0]), int(node[1]))
            ok = len(node) == 2
        except (TypeError, ValueError, IndexError):
            ok = False
        if not ok or key not in {c.node for c in self.components}:
            raise ParameterError(f"The 'node' parameter of Selection.{func} must be a (level, component) of the "
                                 f"selection's components. Got {node!r} instead.")
        return key

    def _surface(self, node, func: str) -> Component:
        key = self._node(node, func)
        comp = self.surfaces.get(key)
        if comp is None:
            raise InputError(f"L{key[0]}:{key[1]}: the selection holds no surface for it (loaded from a results "
                             f"folder without surfaces.zarr?).")
        return comp

    def mesh(self, node):
        """The component's surface as an ``open3d.geometry.TriangleMesh`` (a new copy).

        The triangles the run used: the marching-cubes mesh of a volume level,
        the mesh a level gave, or the tessellation of an analytic surface
        (:mod:`pcsel.surfaces`). No normals are set (``mesh.compute_vertex_normals()``).

        Raises
        ------
        ParameterError
            ``node`` is not one of the selection's components.
        InputError
            The component is a point cloud (its level gave no triangles): it has
            no mesh; :meth:`cloud` gives its points (``stage="vertices"``).
        """
        import open3d as o3d

        from .sampling import _buffer

        comp = self._surface(node, "mesh")
        if comp.is_cloud:
            key = self._node(node, "mesh")
            raise InputError(f"L{key[0]}:{key[1]}: a point cloud (its level gave no triangles) has no mesh; "
                             f"use sel.cloud(node, stage='vertices') for its points.")
        return o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(_buffer(comp.vertices, np.float64)),
                                         o3d.utility.Vector3iVector(_buffer(comp.triangles, np.int32)))

    def cloud(self, node, stage: str = "dense"):
        """One of the component's point clouds as an ``open3d.geometry.PointCloud`` (a new copy).

        ``stage``: ``"dense"`` (refinement, the default) or ``"coarse"``
        (matching) -- the clouds the run sampled --, or ``"vertices"``: the
        component's own vertices (a cloud input's points).
        """
        import open3d as o3d

        from .errors import check_choice
        from .sampling import _buffer

        check_choice("stage", stage, "Selection.cloud", ("dense", "coarse", "vertices"))
        if stage == "vertices":
            pts = self._surface(node, "cloud").vertices
        else:
            key = self._node(node, "cloud")
            store = self.dense if stage == "dense" else self.coarse
            if key not in store:
                raise InputError(f"L{key[0]}:{key[1]}: the selection holds no {stage} cloud for it.")
            pts = store[key]
        return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(_buffer(pts, np.float64)))

    def representative_meshes(self) -> list:
        """:meth:`mesh` of every representative, in the order of :attr:`representatives`."""
        return [self.mesh(n) for n in self.representatives]

    # ------------------------------------------------------------------ json
    def to_dict(self) -> dict:
        """The content of ``selection.json``."""
        # file names that are not UTF-8 (surrogate escapes) are written as escaped text: every
        # writer (json, HTML, matplotlib) takes them, and the document stays valid UTF-8
        return {
            "pcsel_version": _safe_strings(self.version),
            "schema": SCHEMA_VERSION,
            "parameters": _safe_strings(self.parameters),
            "levels": _safe_strings(self.levels),
            "components": [dict(level=c.level, component=c.component, area=c.area,
                                points=dict(coarse=c.coarse_points, dense=c.dense_points),
                                centroid=list(c.centroid)) for c in self.components],
            "edges": [{"from": list(e.source), "to": list(e.target), "distance": e.distance}
                      for e in self.edges],
            "paths": [[list(n) for n in p] for p in self.paths],
            "segments": [dict(path=s.path, start=list(s.start), end=list(s.end),
                              max_deviation=s.max_deviation, nodes=[list(n) for n in s.nodes],
                              deviations=list(s.deviations)) for s in self.segments],
            "representatives": [list(n) for n in self.representatives],
            "notes": _safe_strings(list(self.notes)),
            "baselines": {_safe_text(k): [list(n) for n in v] for k, v in self.baselines.items()},
        }

    @classmethod
    def from_dict(cls, d: dict) -> "Selection":
        def node(x):
            return (int(x[0]), int(x[1]))
        return cls(
            version=d["pcsel_version"], parameters=d["parameters"], levels=d["levels"],
            components=[ComponentRecord(int(c["level"]), int(c["component"]), float(c["area"]),
                                        int(c["points"]["coarse"]), int(c["points"]["dense"]),
                                        tuple(c["centroid"])) for c in d["components"]],
            edges=[Edge(node(e["from"]), node(e["to"]), float(e["distance"])) for e in d["edges"]],
            paths=[[node(n) for n in p] for p in d["paths"]],
            segments=[SegmentRecord(int(s["path"]), tuple(node(n) for n in s["nodes"]),
                                    tuple(float(x) for x in s["deviations"])) for s in d["segments"]],
            representatives=[node(n) for n in d["representatives"]],
            notes=list(d.get("notes", [])),
            baselines={k: [node(n) for n in v] for k, v in d.get("baselines", {}).items()},
        )

    # ------------------------------------------------------------------ files
    def save(self, directory, *, overwrite: bool = False) -> Path:
        """Write the results folder atomically (see the module docstring).

        The folder is written as a hidden sibling and then swapped into place
        with one ``renameat2(RENAME_EXCHANGE)`` on Linux (two renames
        elsewhere), so a crash or ``SIGKILL`` at any point leaves either the
        old folder or the complete new one. Hidden leftovers of killed runs
        are removed by the next save. When ``directory`` is a symbolic link,
        the results go where it points (the link stays a link).

        Raises
        ------
        InputError
            When ``directory`` exists and ``overwrite`` is False, is (or is
            inside, or contains) the input folder, or cannot be written (disk
            full, read-only); the old folder is then untouched.
        """
        given = out = Path(directory)
        if out.is_symlink():  # a linked results folder is written where the link points; the link stays
            out = Path(os.path.realpath(out))
        check_output(given, self.parameters.get("source"), overwrite)
        write_folder(out, self._write, "results", shown=given)
        return given

    def _write(self, folder: Path) -> None:
        from .io import write_ply

        rep_dir = folder / "representatives"
        rep_dir.mkdir()
        for lvl, comp in self.representatives:
            surf = self.surfaces.get((lvl, comp))
            if surf is not None:
                write_ply(rep_dir / f"level{lvl:03d}_component{comp:03d}.ply", surf.vertices, surf.triangles)
        nodes = [c.node for c in self.components]
        checksums = {"clouds.zarr": _write_ragged(folder / "clouds.zarr", nodes, {
            "coarse": [self.coarse[n] for n in nodes if n in self.coarse],
            "dense": [self.dense[n] for n in nodes if n in self.dense],
        })}
        if self.surfaces:
            checksums["surfaces.zarr"] = _write_ragged(folder / "surfaces.zarr", nodes, {
                "vertices": [self.surfaces[n].vertices for n in nodes],
                "triangles": [self.surfaces[n].triangles for n in nodes],
            })
        # written last, with the checksum of every array it describes (see load)
        with open(folder / "selection.json", "w", encoding="utf-8") as fh:
            json.dump({**self.to_dict(), "checksums": checksums}, fh, indent=1, allow_nan=False)

    @classmethod
    def load(cls, directory) -> "Selection":
        """Read a results folder written by :meth:`save`, checking every byte it reads.

        ``selection.json`` is validated against schema 1 (:func:`validate_document`), and every
        array of ``clouds.zarr`` and ``surfaces.zarr`` against the BLAKE2 checksum
        ``selection.json`` records for it (``checksums``), before anything uses them.

        Raises
        ------
        InputError
            One line naming the file: not a results folder, ``selection.json`` unreadable or
            breaking the schema, an array missing, unlisted, truncated or failing its checksum.
        """
        folder = Path(directory)
        js = folder / "selection.json"
        if not js.is_file():
            raise InputError(_one_line(f"{folder}: not a pcsel results folder (no selection.json)."))
        try:
            with open(js, "rb") as fh:
                raw = fh.read()
        except OSError as exc:
            raise InputError(_one_line(f"{js}: unreadable ({exc.strerror or exc}).")) from None
        try:
            doc = json.loads(raw.decode("utf-8"))
        except UnicodeDecodeError as exc:
            raise InputError(_one_line(f"{js}: not UTF-8 text (byte {exc.start}).")) from None
        except RecursionError:
            raise InputError(_one_line(f"{js}: the document must be nested as schema 1 is; got a nesting too "
                                       "deep to read.")) from None
        except ValueError as exc:
            raise InputError(_one_line(f"{js}: unreadable selection.json ({type(exc).__name__}: {exc}).")) from None
        doc = validate_document(doc, js)
        sel = cls.from_dict(doc)
        nodes = [c.node for c in sel.components]
        sums = doc.get("checksums", {})
        clouds = _read_ragged(folder / "clouds.zarr", nodes, sums.get("clouds.zarr"), js)
        sel.coarse = clouds.get("coarse", {})
        sel.dense = clouds.get("dense", {})
        for i, c in enumerate(sel.components):  # the counts selection.json gives are the clouds' sizes
            for stage, count, stored in (("coarse", c.coarse_points, sel.coarse), ("dense", c.dense_points, sel.dense)):
                if c.node in stored and stored[c.node].shape[0] != count:
                    raise InputError(_Invalid(f"the size of its {stage} cloud in clouds.zarr "
                                              f"({stored[c.node].shape[0]})", count, "components", i, "points",
                                              stage).message(js))
        surf = _read_ragged(folder / "surfaces.zarr", nodes, sums.get("surfaces.zarr"), js)
        if surf:
            if set(surf) != {"vertices", "triangles"}:
                raise InputError(_one_line(f"{folder / 'surfaces.zarr'}: holds {sorted(surf)}, not vertices "
                                           "and triangles."))
            sel.surfaces = {}
            for n, c in zip(nodes, sel.components):
                verts, tris = surf["vertices"][n], surf["triangles"][n]
                if tris.size and (tris.min() < 0 or tris.max() >= verts.shape[0]):
                    raise InputError(_one_line(f"{folder / 'surfaces.zarr'}: triangles of component L{n[0]}:{n[1]} "
                                               f"index vertices it does not have."))
                sel.surfaces[n] = Component(verts, tris.astype(np.int32), c.area)
        return sel

    def report(self, path, **kwargs):
        """Write the interactive HTML graph view (see :mod:`pcsel.viz`)."""
        from .viz import write_report

        return write_report(self, path, **kwargs)

    def _repr_html_(self) -> str:
        """Jupyter's view: the summary and the graph view of ``pcsel report`` (the same page, in an
        ``<iframe srcdoc>``, no network needed), without renders so it is ready at once; see
        :mod:`pcsel.viz.notebook` (``show(sel, thumbnails=...)`` adds them)."""
        from .viz.notebook import notebook_html

        return notebook_html(self)


#: Rows per chunk of a stored ragged array (also the rows held in memory at
#: once while writing it).
RAGGED_CHUNK = 1 << 18


def _write_ragged(path: Path, nodes, arrays: dict) -> dict:
    """Store lists of (N_k, 3) arrays as one concatenated array + offsets.

    The concatenation is written chunk by chunk, never built whole (the
    surfaces of a 512^3 sweep are ~0.7 GB), and hashed as it is written.

    Returns
    -------
    dict
        array name (``nodes``, ``<group>/data``, ``<group>/offsets``) -> its
        checksum (:func:`pcsel.cache.fingerprint_array` of the stored array).
    """
    import hashlib

    import zarr

    from .cache import fingerprint_array
    from .stages import offsets_of

    from .cache import local_zarr

    g = zarr.open_group(local_zarr(path), mode="w")  # never str(path): "a::b" would be read as a URL
    node_array = np.asarray(nodes, dtype=np.int64).reshape(-1, 2)
    g.create_array("nodes", data=node_array)
    sums = {"nodes": fingerprint_array(node_array)}
    for name, items in arrays.items():
        if len(items) != len(nodes):
            continue
        offsets = offsets_of(items)
        dtype = np.dtype(np.result_type(*items) if items else np.float64)
        width = items[0].shape[1] if items else 3
        shape = (int(offsets[-1]), width)
        sub = g.create_group(name)
        data = sub.create_array("data", shape=shape, dtype=dtype, chunks=(RAGGED_CHUNK, width))
        h = hashlib.blake2b(digest_size=20)  # = fingerprint_array(data), built chunk by chunk
        h.update(f"{dtype.str}{shape}".encode())

        def put(start: int, block) -> None:
            block = np.ascontiguousarray(block, dtype=dtype)
            data[start:start + block.shape[0]] = block
            h.update(block.reshape(-1).view(np.uint8).data)

        buf, held, start = [], 0, 0
        for a in items:
            pos = 0
            while pos < a.shape[0]:
                take = min(RAGGED_CHUNK - held, a.shape[0] - pos)
                buf.append(a[pos:pos + take])
                held, pos = held + take, pos + take
                if held == RAGGED_CHUNK:  # one whole chunk: written once, aligned
                    put(start, np.concatenate(buf))
                    buf, start, held = [], start + held, 0
        if held:
            put(start, np.concatenate(buf))
        sub.create_array("offsets", data=offsets)
        sums[f"{name}/data"] = h.hexdigest()
        sums[f"{name}/offsets"] = fingerprint_array(offsets)
    return sums


def _read_ragged(path: Path, nodes, sums: dict | None = None, js: Path | None = None) -> dict:
    """The groups of a ragged store, every array checked against ``sums`` (from ``selection.json``
    ``js``; :meth:`Selection.load` always gives both -- without ``js`` and ``sums`` nothing is
    verified, for reading a store :func:`_write_ragged` just wrote).

    The arrays are read smallest first -- ``nodes``, then each group's ``offsets`` -- and each
    one's shape is checked before it is read, so a damaged header cannot make pcsel allocate or
    read more than the verified offsets say.
    """
    import zarr

    from .cache import fingerprint_array, local_zarr
    from .stages import unragged

    if not path.exists():
        if sums is not None:
            raise InputError(_one_line(f"{path}: missing (selection.json lists the checksums of its arrays)."))
        return {}
    verify = js is not None or sums is not None
    if sums is None and js is None:
        g = zarr.open_group(local_zarr(path, read_only=True), mode="r")
        sums = {name: None for name in set(g.array_keys())
                | {f"{grp}/{a}" for grp in g.group_keys() for a in g[grp].array_keys()}}
    elif sums is None:
        raise InputError(_one_line(f"{path}: selection.json has no checksums for it (written by an older pcsel, "
                                   "or edited); write the results folder again with pcsel select."))
    k = len(nodes)

    where = [path]  # what is being read: named by the error of a damaged store

    def read(g, name: str, shape: tuple) -> np.ndarray:
        where[0] = path / name
        arr = g[name]
        if tuple(arr.shape) != shape:
            raise InputError(_one_line(f"{path}/{name}: shape {tuple(arr.shape)}, expected {shape}."))
        a = np.asarray(arr[...])
        if verify and fingerprint_array(a) != sums[name]:
            raise InputError(_one_line(f"{path}/{name}: fails its checksum (damaged, or changed since it "
                                       "was written)."))
        return a

    try:
        g = zarr.open_group(local_zarr(path, read_only=True), mode="r")
        found = set(g.array_keys()) | {f"{grp}/{a}" for grp in g.group_keys() for a in g[grp].array_keys()}
        if found != set(sums):
            missing, extra = sorted(set(sums) - found), sorted(found - set(sums))
            raise InputError(_one_line(f"{path}: " + "; ".join(
                ([f"missing {', '.join(missing)}"] if missing else [])
                + ([f"{', '.join(extra)} not listed in {getattr(js, 'name', 'selection.json')}"] if extra
                   else [])) + "."))
        stored = [tuple(int(v) for v in n) for n in read(g, "nodes", (k, 2))]
        if sorted(stored) != sorted(nodes):
            raise InputError(_one_line(f"{path}: its components do not match "
                                       f"{getattr(js, 'name', 'selection.json')}."))
        out = {}
        for name in sorted({a.split("/")[0] for a in sums if "/" in a}):
            if not {f"{name}/data", f"{name}/offsets"} <= set(sums):
                raise InputError(_one_line(f"{path}/{name}: needs both data and offsets."))
            off = read(g, f"{name}/offsets", (k + 1,))
            if off.dtype.kind not in "iu" or off[0] != 0 or (np.diff(off) < 0).any():
                raise InputError(_one_line(f"{path}/{name}/offsets: not the offsets of {k} components."))
            where[0] = path / name / "data"
            width = g[f"{name}/data"].shape[1] if len(g[f"{name}/data"].shape) == 2 else 3
            data = read(g, f"{name}/data", (int(off[-1]), width))
            if width != 3:
                raise InputError(_one_line(f"{path}/{name}/data: rows of {width} values, expected 3."))
            out[name] = dict(zip(stored, unragged(data, off)))
    except InputError:
        raise
    except Exception as exc:  # noqa: BLE001 -- zarr / codec errors of a damaged store: one line, never a traceback
        raise InputError(_one_line(f"{where[0]}: unreadable ({type(exc).__name__}: {exc}).")) from None
    return out


# ----------------------------------------------------------------------------- selection.json: the schema


_MISSING = object()
_KINDS = ("isovalues", "time-series", "surfaces")
#: Why a level is there (``levels[].why``, written by ``levels="auto"``: :data:`pcsel.adaptive.WHY`).
_WHY = ("grid", "change", "event")
_HEX40 = re.compile(r"^[0-9a-f]{40}$")


class _Invalid(Exception):
    """One thing wrong with a document: where (a path of keys and indices, innermost first, as
    the containers it passes through add their part), the rule it breaks, what it holds."""

    def __init__(self, rule: str, value=_MISSING, *path):
        super().__init__(rule)
        self.rule, self.value, self.path = rule, value, list(reversed(path))

    def at(self, part) -> "_Invalid":
        self.path.append(part)
        return self

    @property
    def where(self) -> str:
        text = ""
        for part in reversed(self.path):
            text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else str(part))
        return text

    def message(self, file) -> str:
        """The one message template: ``<file>: <where> must be <rule>; got <value>.``"""
        return _one_line(f"{file}: {self.where or 'the document'} must be {self.rule}; got {_show(self.value)}.")


def _show(value) -> str:
    if value is _MISSING:
        return "nothing (missing)"
    try:
        text = json.dumps(value, allow_nan=True)
    except (TypeError, ValueError, RecursionError):  # nested too deep to write: say what it starts with
        text = "[[[..." if isinstance(value, list) else "{..."
    return text if len(text) <= 60 else text[:57] + "..."


class _Rule:
    """A rule of the schema. ``text`` says what a value must be; ``validate(value, ctx)`` raises
    :class:`_Invalid`; ``then(value, ctx)``, if given, runs once the value is valid (the cross
    references: that nodes exist, that segments lie on their paths) and raises :class:`_Invalid`
    with the path below the value it was given."""

    text = "valid"

    def __init__(self, then=None):
        self.then = then
        if then is None:
            self.validate = self.check  # the common case, one call less

    def validate(self, value, ctx: dict) -> None:
        self.check(value, ctx)
        self.then(value, ctx)

    def check(self, value, ctx: dict) -> None:  # pragma: no cover - abstract
        raise NotImplementedError


class _Int(_Rule):
    def __init__(self, lo: int | None = None, hi=None, then=None):
        super().__init__(then)
        self.lo, self.hi = lo, hi

    def check(self, value, ctx):
        hi = self.hi(ctx) if callable(self.hi) else self.hi
        if type(value) is not int or (self.lo is not None and value < self.lo) or (hi is not None and value > hi):
            raise _Invalid("an integer" + (f" in {self.lo}..{hi}" if self.lo is not None and hi is not None else
                                           f" >= {self.lo}" if self.lo is not None else ""), value)


class _Num(_Rule):
    def __init__(self, *, gt: float | None = None, ge: float | None = None, then=None):
        super().__init__(then)
        self.gt, self.ge = gt, ge
        self.text = "a finite number" + (f" > {gt:g}" if gt is not None else f" >= {ge:g}" if ge is not None else "")

    def check(self, value, ctx):
        if (type(value) not in (int, float) or not math.isfinite(value)
                or (self.gt is not None and not value > self.gt) or (self.ge is not None and not value >= self.ge)):
            raise _Invalid(self.text, value)


class _Str(_Rule):
    def __init__(self, pattern=None, text: str = "a string", then=None):
        super().__init__(then)
        self.pattern, self.text = pattern, text

    def check(self, value, ctx):
        if not isinstance(value, str) or (self.pattern is not None and not self.pattern.match(value)):
            raise _Invalid(self.text, value)


class _Choice(_Rule):
    def __init__(self, *choices, text: str | None = None, then=None):
        super().__init__(then)
        self.choices = choices
        self.text = text or "one of " + ", ".join(json.dumps(c) for c in choices)

    def check(self, value, ctx):
        if not any(type(value) is type(c) and value == c for c in self.choices):
            raise _Invalid(self.text, value)


class _Nullable(_Rule):
    def __init__(self, rule: _Rule):
        super().__init__()
        self.rule = rule
        self.text = f"{rule.text} or null"

    def check(self, value, ctx):
        if value is not None:
            try:
                self.rule.validate(value, ctx)
            except _Invalid as bad:
                if not bad.path:
                    bad.rule += " or null"
                raise


class _AnyOf(_Rule):
    """A value any one of ``rules`` takes."""

    def __init__(self, *rules: _Rule, text: str):
        super().__init__()
        self.rules, self.text = rules, text

    def check(self, value, ctx):
        for rule in self.rules:
            try:
                rule.validate(value, ctx)
                return
            except _Invalid:
                continue
        raise _Invalid(self.text, value)


class _Flat(_Rule):
    """Any JSON scalar (numbers finite), or a list of them: an extra field of ``parameters``/``levels``."""

    text = "null, a boolean, a string, a finite number or a list of them"

    def check(self, value, ctx):
        for v in (value if isinstance(value, list) else [value]):
            if not (v is None or isinstance(v, (bool, str)) or (type(v) in (int, float) and math.isfinite(v))):
                raise _Invalid(self.text, value)


class _List(_Rule):
    def __init__(self, item: _Rule, *, min: int = 0, max: int | None = None, unique: bool = False, then=None):
        super().__init__(then)
        self.item, self.min, self.max, self.unique = item, min, max, unique
        size = (f"exactly {min}" if min == max else f"{min} to {max}" if max is not None else
                f"at least {min}" if min else "")
        self.text = "a list" + (f" of {size} items" if size else "")

    def check(self, value, ctx):
        if not isinstance(value, list) or len(value) < self.min or (self.max is not None and len(value) > self.max):
            raise _Invalid(self.text, value)
        item = self.item.validate
        for i, v in enumerate(value):
            try:
                item(v, ctx)
            except _Invalid as bad:
                raise bad.at(i)
        if self.unique:
            seen = set()
            for i, v in enumerate(value):
                key = json.dumps(v)
                if key in seen:
                    raise _Invalid("listed once (it is a repeat)", v, i)
                seen.add(key)


class _Map(_Rule):
    """An object with any keys (``key`` rule) and values of one rule."""

    text = "an object"

    def __init__(self, key: _Rule, value: _Rule, then=None):
        super().__init__(then)
        self.key, self.value = key, value

    def check(self, value, ctx):
        if not isinstance(value, dict):
            raise _Invalid(self.text, value)
        for k, v in value.items():
            try:
                self.key.validate(k, ctx)
            except _Invalid as bad:
                raise bad.at(f"key {json.dumps(k)}")
            try:
                self.value.validate(v, ctx)
            except _Invalid as bad:
                raise bad.at(k)


class _Obj(_Rule):
    """An object with named fields, checked in their order; ``optional`` ones may be absent;
    other keys must follow ``extra`` (refused when None)."""

    text = "an object"

    def __init__(self, fields: dict, *, optional=(), extra: _Rule | None = None, then=None):
        super().__init__(then)
        self.fields, self.optional, self.extra = list(fields.items()), set(optional), extra
        self.names = set(fields)

    def check(self, value, ctx):
        if not isinstance(value, dict):
            raise _Invalid(self.text, value)
        for name, rule in self.fields:
            if name in value:
                try:
                    rule.validate(value[name], ctx)
                except _Invalid as bad:
                    raise bad.at(name)
            elif name not in self.optional:
                raise _Invalid(rule.text, _MISSING, name)
        if len(value) > len(self.fields) or not self.names.issuperset(value):
            for name, v in value.items():
                if name not in self.names:
                    if self.extra is None:
                        raise _Invalid("absent (not a field of selection.json schema 1)", v, name)
                    try:
                        self.extra.validate(v, ctx)
                    except _Invalid as bad:
                        raise bad.at(name)


class _NodeRule(_Rule):
    """``[level, component]`` of a component listed in ``components``."""

    text = "a node [level, component] listed in components"

    def check(self, value, ctx):
        if (type(value) is not list or len(value) != 2 or type(value[0]) is not int or type(value[1]) is not int
                or (value[0], value[1]) not in ctx["nodes"]):
            raise _Invalid(self.text, value)


# ------------------------------------------------------------------ cross references (the ``then`` hooks)

def _levels_then(levels, ctx):
    for i, lv in enumerate(levels):
        if lv["index"] != i:
            raise _Invalid(f"its position in levels ({i})", lv["index"], i, "index")
    ctx["levels"] = levels


def _components_then(components, ctx):
    nodes, count = set(), {}
    levels = ctx["levels"]
    for i, c in enumerate(components):
        node = (c["level"], c["component"])
        if node in nodes:
            raise _Invalid("a component listed once (it is a repeat)", list(node), i)
        have = levels[c["level"]]["components"]
        if c["component"] >= have:
            raise _Invalid(f"an integer in 0..{have - 1} (levels[{c['level']}].components is {have})",
                           c["component"], i, "component")
        nodes.add(node)
        count[c["level"]] = count.get(c["level"], 0) + 1
    ctx["nodes"], ctx["counts"] = nodes, count


def _document_then(doc, ctx):
    for i, lv in enumerate(doc["levels"]):
        if lv["components"] != ctx["counts"].get(i, 0):
            raise _Invalid(f"the number of its components listed ({ctx['counts'].get(i, 0)})", lv["components"],
                           "levels", i, "components")


def _parameters_then(p, ctx):
    if not math.isclose(p["epsilon_world"], p["epsilon"] * p["epsilon_unit"], rel_tol=1e-9):
        raise _Invalid(f"epsilon x epsilon_unit ({p['epsilon'] * p['epsilon_unit']:.6g})", p["epsilon_world"],
                       "epsilon_world")


def _edge_then(e, ctx):
    if e["to"][0] != e["from"][0] + 1:
        raise _Invalid(f"a node of the level after its 'from' (level {e['from'][0] + 1})", e["to"], "to")


def _path_then(path, ctx):
    for j in range(1, len(path)):
        if path[j][0] != path[j - 1][0] + 1:
            raise _Invalid(f"a node of the level after the previous node's (level {path[j - 1][0] + 1})",
                           path[j], j)


def _paths_then(paths, ctx):
    on = {}
    for k, path in enumerate(paths):
        for j, n in enumerate(path):
            if tuple(n) in on:
                raise _Invalid(f"a node on one path only (it is on paths[{on[tuple(n)]}] too)", n, k, j)
            on[tuple(n)] = k
    ctx["paths"] = [[tuple(n) for n in p] for p in paths]


def _segment_then(s, ctx):
    path = ctx["paths"][s["path"]]
    nodes = [tuple(n) for n in s["nodes"]]
    starts = [i for i, n in enumerate(path) if n == nodes[0]]
    if not starts or path[starts[0]:starts[0] + len(nodes)] != nodes:
        raise _Invalid(f"consecutive nodes of its path (paths[{s['path']}])", s["nodes"], "nodes")
    if tuple(s["start"]) != nodes[0]:
        raise _Invalid("its first node", s["start"], "start")
    if tuple(s["end"]) != nodes[-1]:
        raise _Invalid("its last node", s["end"], "end")
    inner = max(len(nodes) - 2, 0)
    if len(s["deviations"]) != inner:
        raise _Invalid(f"a list of {inner} numbers (one per interior node)", s["deviations"], "deviations")
    top = max(s["deviations"], default=0.0)
    if not math.isclose(s["max_deviation"], top, rel_tol=1e-9, abs_tol=1e-12):
        raise _Invalid(f"the largest of its deviations ({top:.6g})", s["max_deviation"], "max_deviation")


def _schema():
    from . import options
    from .options import BYTEORDERS, MEASURES, METHODS, REFINEMENTS, SAMPLINGS

    deviations = getattr(options, "DEVIATIONS", None)
    node = _NodeRule()
    return _Obj({
        "schema": _Choice(SCHEMA_VERSION, text=f"{SCHEMA_VERSION} (the schema this pcsel reads)"),
        "pcsel_version": _Str(),
        "parameters": _Obj({
            "source": _Str(), "kind": _Choice(*_KINDS),
            "epsilon": _Num(gt=0), "epsilon_unit": _Num(gt=0), "epsilon_world": _Num(gt=0),
            "levels": _Nullable(_AnyOf(_Int(1), _Choice("auto"), text='an integer >= 1 or "auto"')), "isovalues": _Nullable(_List(_Num())),
            "value_range": _Nullable(_List(_Num(), min=2, max=2)), "isovalue": _Nullable(_Num()),
            "spacing": _Nullable(_List(_Num(gt=0), min=1, max=3)),
            "shape": _Nullable(_List(_Int(1), min=3, max=3)), "dtype": _Nullable(_Str()),
            "byteorder": _Nullable(_Choice(*BYTEORDERS)),
            "coarse_points": _Int(1), "dense_points": _Int(1), "sampling": _Choice(*SAMPLINGS),
            "min_area": _Num(ge=0), "measure": _Choice(*MEASURES), "refinement": _Choice(*REFINEMENTS),
            "seed": _Int(0), "resolution": _Nullable(_Num(ge=0)), "method": _Choice(*METHODS),
            "carried_from": _Nullable(_Num(gt=0)),
            **({"deviation": _Choice(*deviations)} if deviations else {}),
            "grid_levels": _Int(2), "max_levels": _Int(2), "event_tolerance": _Num(gt=0),
        }, optional=("source", "kind", "levels", "isovalues", "value_range", "isovalue", "spacing", "shape", "dtype",
                     "byteorder",
                     "coarse_points", "dense_points", "sampling", "measure", "refinement", "seed",
                     "resolution", "method", "carried_from", "deviation", "grid_levels", "max_levels",
                     "event_tolerance"), extra=_Flat(), then=_parameters_then),
        "levels": _List(_Obj({"index": _Int(0), "value": _Num(), "source": _Str(), "components": _Int(0),
                              "dropped": _List(_Num(ge=0)), "why": _Choice(*_WHY)}, optional=("why",),
                             extra=_Flat()), then=_levels_then),
        "components": _List(_Obj({
            "level": _Int(0, hi=lambda ctx: len(ctx["levels"]) - 1), "component": _Int(0), "area": _Num(ge=0),
            "points": _Obj({"coarse": _Int(0), "dense": _Int(0)}), "centroid": _List(_Num(), min=3, max=3),
        }), then=_components_then),
        "edges": _List(_Obj({"from": node, "to": node, "distance": _Num(ge=0)}, then=_edge_then)),
        "paths": _List(_List(node, min=1, then=_path_then), then=_paths_then),
        "segments": _List(_Obj({
            "path": _Int(0, hi=lambda ctx: len(ctx["paths"]) - 1), "start": node, "end": node,
            "max_deviation": _Num(ge=0), "nodes": _List(node, min=1), "deviations": _List(_Num(ge=0)),
        }, then=_segment_then)),
        "representatives": _List(node, unique=True),
        "notes": _List(_Str()),
        "baselines": _Map(_Str(re.compile(r"^\S(.*\S)?$"), "a method name"), _List(node, unique=True)),
        "checksums": _Obj({store: _Map(_Str(re.compile(r"^[a-z]+(/[a-z]+)?$"), "an array name"),
                                       _Str(_HEX40, "a BLAKE2b-160 hex digest"))
                           for store in ("clouds.zarr", "surfaces.zarr")}, optional=("clouds.zarr", "surfaces.zarr")),
    }, optional=("notes", "baselines", "checksums"), then=_document_then)


_SCHEMA = None


def validate_document(doc, file="selection.json") -> dict:
    """Check a parsed ``selection.json`` against schema 1; return it with every string made
    printable (see :func:`_safe_text`).

    The rules only descend into the structure schema 1 declares, so nesting anywhere else is
    refused where it starts (``notes[2] must be a string; got [[[[...``); nesting too deep for
    the JSON parser is refused by :meth:`Selection.load`.

    Raises
    ------
    InputError
        ``"<file>: <where> must be <rule>; got <value>."`` -- the first thing wrong: a type, a
        non-finite number, a value out of range, a node that ``components`` does not list, a
        segment off its path, ``schema`` other than 1, nesting deeper than schema 1's.
    """
    global _SCHEMA
    if _SCHEMA is None:
        _SCHEMA = _schema()
    try:
        _SCHEMA.validate(doc, {"levels": [], "nodes": set(), "counts": {}, "paths": []})
    except _Invalid as bad:
        raise InputError(bad.message(file)) from None
    # the fields that hold text (file names): made writable by every writer (valid, bounded depth now)
    doc = dict(doc)
    for key in ("pcsel_version", "parameters", "levels", "notes", "baselines"):
        if key in doc:
            doc[key] = _safe_strings(doc[key])
    return doc


# ----------------------------------------------------------------------------- text that can be written

def _safe_text(s: str) -> str:
    """``s`` as text any UTF-8 writer takes: a non-UTF-8 file name's bytes (surrogate escapes,
    as ``os.fsdecode`` gives them) become ``\\xNN``, other lone surrogates ``\\udNNN``."""
    try:
        s.encode("utf-8")
        return s
    except UnicodeEncodeError:
        pass
    try:
        return s.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")
    except UnicodeEncodeError:
        return s.encode("utf-8", "backslashreplace").decode("utf-8")


def _safe_strings(obj):
    """``obj`` (JSON data) with :func:`_safe_text` applied to every string, keys included."""
    if isinstance(obj, str):
        return _safe_text(obj)
    if isinstance(obj, dict):
        return {(_safe_text(k) if isinstance(k, str) else k): _safe_strings(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_safe_strings(v) for v in obj]
    return obj


def _one_line(text: str) -> str:
    return _safe_text(str(text).replace("\r", " ").replace("\n", " "))


# ----------------------------------------------------------------------------- atomic folders

def check_output(out, source, overwrite: bool = False, keep=()) -> None:
    """Refuse an output folder whose replacement would lose anything that is not a results folder.

    ``source`` is what the results come from (a path, a data set name, or
    ``"<array>"``). Refused whatever ``overwrite`` says: a folder inside the
    input folder or containing the input; an existing non-empty folder that
    is not a pcsel results folder (no ``selection.json``: pcsel replaces only
    its own); a folder that contains the working directory; a folder that is
    or contains one of the paths in ``keep`` (the stage cache). An existing
    results folder is replaced only with ``overwrite``.
    """
    out = Path(out)
    source = str(source) if isinstance(source, Path) else source
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder.")
    if out.exists() and not overwrite:
        raise InputError(f"{out}: output folder exists; pass overwrite=True to replace it.")
    dst = out.resolve()
    src = Path(source) if isinstance(source, str) and not source.startswith("<") else None
    if src is not None and src.exists():  # not a built-in data set name
        src = src.resolve()
        if src.is_dir() and (dst == src or src in dst.parents):
            raise InputError(f"{out}: output folder is inside the input folder {source}; it would be read as "
                             f"input next time. Write it somewhere else.")
        if dst == src or dst in src.parents:
            raise InputError(f"{out}: output folder contains the input {source}; replacing it would delete "
                             f"the input. Write it somewhere else.")
    for k in keep:
        if k is None or "://" in str(k):
            continue
        kp = Path(k).resolve()
        if kp == dst or dst in kp.parents:
            raise InputError(f"{out}: output folder is or contains the cache {k}; replacing it would delete the "
                             f"cache. Write the results somewhere else.")
    if out.exists():
        try:
            foreign = any(out.iterdir()) and not (out / "selection.json").is_file()
        except OSError as exc:
            raise InputError(f"{out}: cannot read the folder ({exc.strerror or exc}).") from None
        if foreign:
            raise InputError(f"{out}: exists and is not a pcsel results folder (no selection.json); pcsel only "
                             f"replaces its own results folders. Write the results somewhere else.")
        cwd = Path.cwd().resolve()
        if dst == cwd or dst in cwd.parents:
            raise InputError(f"{out}: output folder contains the working directory; replacing it would delete "
                             f"that. Write the results somewhere else.")


_AT_FDCWD = -100
_RENAME_EXCHANGE = 2


def _exchange(a: Path, b: Path) -> bool:
    """Atomically swap two paths (Linux ``renameat2``); False when unsupported here."""
    import ctypes
    import errno
    import sys

    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    if fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EPERM):
        return False  # old kernel or a file system without RENAME_EXCHANGE
    raise OSError(err, os.strerror(err), str(b))


def write_folder(out: Path, write, what: str, shown: Path | None = None):
    """Write folder ``out`` atomically: ``write(tmp)`` fills a hidden sibling, which is then swapped in.

    A crash at any point leaves the old folder or the complete new one
    (:func:`_replace_folder`); leftovers of killed writes are removed first.
    Returns what ``write`` returns. An ``OSError`` is one :class:`InputError`
    naming ``shown`` (default ``out``) and ``what`` was being written.
    """
    shown = out if shown is None else shown
    parent = out.parent if str(out.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{shown}: cannot create its parent folder ({exc.strerror or exc}).") from None
    _clean_stale(parent, out.name)
    tmp = parent / f".{out.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    try:
        tmp.mkdir()
        got = write(tmp)
        if out.exists():
            _replace_folder(tmp, out)
        else:
            os.rename(tmp, out)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise InputError(f"{shown}: cannot write {what} ({exc.strerror or exc}); "
                         f"{'the old folder is unchanged' if out.exists() else 'nothing was written'}.") from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return got


def _replace_folder(new: Path, out: Path) -> None:
    """Put the complete folder ``new`` in place of ``out`` and delete the old one."""
    if _exchange(new, out):
        shutil.rmtree(new, ignore_errors=True)  # ``new`` now holds the old folder
        return
    # fallback: out -> old, new -> out. A crash between the two leaves only the
    # old folder under its hidden name; _clean_stale puts it back.
    old = out.parent / f".{out.name}.old-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    os.rename(out, old)
    try:
        os.rename(new, out)
    except OSError:
        os.rename(old, out)
        raise
    shutil.rmtree(old, ignore_errors=True)


def _clean_stale(parent: Path, name: str) -> None:
    """Remove hidden folders of saves killed mid-way (their process is gone)."""
    from .executor import dead_leftovers

    out = parent / name
    for kind in ("tmp", "old"):
        for p in dead_leftovers(parent, f".{name}.{kind}-"):
            if kind == "old" and not out.exists():
                try:
                    os.rename(p, out)  # killed between the fallback's two renames
                    continue
                except OSError:
                    pass
            shutil.rmtree(p, ignore_errors=True)
