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
"""

from __future__ import annotations

import json
import os
import shutil
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .components import Component
from .errors import InputError
from .matching import Edge, Node

__all__ = ["Selection", "ComponentRecord", "SegmentRecord", "SCHEMA_VERSION", "check_output"]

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

    # ------------------------------------------------------------------ json
    def to_dict(self) -> dict:
        """The content of ``selection.json``."""
        return {
            "pcsel_version": self.version,
            "schema": SCHEMA_VERSION,
            "parameters": self.parameters,
            "levels": self.levels,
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
            "notes": list(self.notes),
            "baselines": {k: [list(n) for n in v] for k, v in self.baselines.items()},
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
        are removed by the next save.

        Raises
        ------
        InputError
            When ``directory`` exists and ``overwrite`` is False, is (or is
            inside, or contains) the input folder, or cannot be written (disk
            full, read-only); the old folder is then untouched.
        """
        out = Path(directory)
        check_output(out, self.parameters.get("source"), overwrite)
        parent = out.parent if str(out.parent) else Path(".")
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"{out}: cannot create its parent folder ({exc.strerror or exc}).") from None
        _clean_stale(parent, out.name)
        tmp = parent / f".{out.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}"
        try:
            tmp.mkdir()
            self._write(tmp)
            if out.exists():
                _replace_folder(tmp, out)
            else:
                os.rename(tmp, out)
        except OSError as exc:
            shutil.rmtree(tmp, ignore_errors=True)
            raise InputError(f"{out}: cannot write results ({exc.strerror or exc}); "
                             f"{'the old folder is unchanged' if out.exists() else 'nothing was written'}.") from None
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return out

    def _write(self, folder: Path) -> None:
        from .io import write_ply

        with open(folder / "selection.json", "w", encoding="utf-8") as fh:
            json.dump(self.to_dict(), fh, indent=1, allow_nan=False)
        rep_dir = folder / "representatives"
        rep_dir.mkdir()
        for lvl, comp in self.representatives:
            surf = self.surfaces.get((lvl, comp))
            if surf is not None:
                write_ply(rep_dir / f"level{lvl:03d}_component{comp:03d}.ply", surf.vertices, surf.triangles)
        nodes = [c.node for c in self.components]
        _write_ragged(folder / "clouds.zarr", nodes, {
            "coarse": [self.coarse[n] for n in nodes if n in self.coarse],
            "dense": [self.dense[n] for n in nodes if n in self.dense],
        })
        if self.surfaces:
            _write_ragged(folder / "surfaces.zarr", nodes, {
                "vertices": [self.surfaces[n].vertices for n in nodes],
                "triangles": [self.surfaces[n].triangles for n in nodes],
            })

    @classmethod
    def load(cls, directory) -> "Selection":
        """Read a results folder written by :meth:`save`."""
        folder = Path(directory)
        js = folder / "selection.json"
        if not js.is_file():
            raise InputError(f"{folder}: not a pcsel results folder (no selection.json).")
        try:
            with open(js, encoding="utf-8") as fh:
                sel = cls.from_dict(json.load(fh))
        except (ValueError, KeyError, TypeError, IndexError) as exc:
            raise InputError(f"{js}: unreadable selection.json ({type(exc).__name__}: {exc}).") from None
        nodes = [c.node for c in sel.components]
        clouds = _read_ragged(folder / "clouds.zarr", nodes)
        sel.coarse = clouds.get("coarse", {})
        sel.dense = clouds.get("dense", {})
        surf = _read_ragged(folder / "surfaces.zarr", nodes)
        if surf:
            sel.surfaces = {n: Component(surf["vertices"][n], surf["triangles"][n].astype(np.int32),
                                         c.area) for n, c in zip(nodes, sel.components)}
        return sel

    def report(self, path, **kwargs):
        """Write the interactive HTML graph view (see :mod:`pcsel.viz`)."""
        from .viz import write_report

        return write_report(self, path, **kwargs)


#: Rows per chunk of a stored ragged array (also the rows held in memory at
#: once while writing it).
RAGGED_CHUNK = 1 << 18


def _write_ragged(path: Path, nodes, arrays: dict) -> None:
    """Store lists of (N_k, 3) arrays as one concatenated array + offsets.

    The concatenation is written chunk by chunk, never built whole (the
    surfaces of a 512^3 sweep are ~0.7 GB).
    """
    import zarr

    from .stages import offsets_of

    g = zarr.open_group(str(path), mode="w")
    g.create_array("nodes", data=np.asarray(nodes, dtype=np.int64).reshape(-1, 2))
    for name, items in arrays.items():
        if len(items) != len(nodes):
            continue
        offsets = offsets_of(items)
        dtype = np.result_type(*items) if items else np.float64
        width = items[0].shape[1] if items else 3
        sub = g.create_group(name)
        data = sub.create_array("data", shape=(int(offsets[-1]), width), dtype=dtype,
                                chunks=(RAGGED_CHUNK, width))
        buf, held, start = [], 0, 0
        for a in items:
            pos = 0
            while pos < a.shape[0]:
                take = min(RAGGED_CHUNK - held, a.shape[0] - pos)
                buf.append(a[pos:pos + take])
                held, pos = held + take, pos + take
                if held == RAGGED_CHUNK:  # one whole chunk: written once, aligned
                    data[start:start + held] = np.concatenate(buf)
                    buf, start, held = [], start + held, 0
        if held:
            data[start:start + held] = np.concatenate(buf)
        sub.create_array("offsets", data=offsets)


def _read_ragged(path: Path, nodes) -> dict:
    import zarr

    from .stages import unragged

    if not path.exists():
        return {}
    try:
        g = zarr.open_group(str(path), mode="r")
        stored = [tuple(int(v) for v in n) for n in g["nodes"][...]]
        out = {}
        for name in g.group_keys():
            data = g[name]["data"][...]
            off = g[name]["offsets"][...]
            out[name] = dict(zip(stored, unragged(data, off)))
    except (KeyError, ValueError, OSError) as exc:
        raise InputError(f"{path}: unreadable ({type(exc).__name__}: {exc}).") from None
    if set(stored) != set(nodes):
        raise InputError(f"{path}: its components do not match selection.json.")
    return out


# ----------------------------------------------------------------------------- atomic folders

def check_output(out, source, overwrite: bool = False) -> None:
    """Refuse an output folder that exists (unless ``overwrite``) or overlaps the input.

    ``source`` is what the results come from (a path, a data set name, or
    ``"<array>"``); a folder inside the input folder, or one that contains
    the input, is refused whatever ``overwrite`` says.
    """
    out = Path(out)
    source = str(source) if isinstance(source, Path) else source
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder.")
    if out.exists() and not overwrite:
        raise InputError(f"{out}: output folder exists; pass overwrite=True (--overwrite) to replace it.")
    if not isinstance(source, str) or source.startswith("<"):
        return
    src = Path(source)
    if not src.exists():
        return  # a built-in data set name
    src, dst = src.resolve(), out.resolve()
    if src.is_dir() and (dst == src or src in dst.parents):
        raise InputError(f"{out}: output folder is inside the input folder {source}; it would be read as "
                         f"input next time. Write it somewhere else.")
    if dst == src or dst in src.parents:
        raise InputError(f"{out}: output folder contains the input {source}; replacing it would delete "
                         f"the input. Write it somewhere else.")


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
