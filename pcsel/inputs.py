"""Resolving what the user gave into an input set: levels to build, and units.

:func:`resolve_input` accepts a 3-D array or :class:`~pcsel.isosurface.Volume`
(an isovalue sweep), a volume file, a built-in data set name, a folder of
volumes (a time series with one isovalue), a folder of meshes / point clouds,
or an in-memory list of levels (numpy clouds and meshes, Open3D geometry and
analytic surfaces -- the last two made numpy here, :mod:`pcsel.surfaces`). This
module is the one place that decides what an input is. Its :class:`InputSet` gives everything the rest of a run
needs of the input, worked out once:

- a *builder* per level: a callable ``(min_area) -> (components,
  dropped_areas, notes)`` run by the pipeline (in any process);
- the content fingerprint of every level, for the cache keys
  (:meth:`InputSet.fingerprints`, hashed on first use);
- for volume inputs, every level's volume and isovalue, for the baselines
  (:meth:`InputSet.volumes`): the volume already read for a sweep, the
  arrays themselves for an in-memory series, and for a folder series the
  volumes its level builders read (:class:`FrameLevel`: each file once per run);
- the unit of epsilon and the area unit of the default ``min_area``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .cache import fingerprint_array, fingerprint_bytes, fingerprint_path, fingerprint_volume
from .components import Component, split_components
from .errors import InputError, ParameterError, check_int
from .io import CLOUD_SUFFIXES, MESH_SUFFIXES, check_volume_memory, list_folder, memory_limit, read_surface_file, read_volume, volume_suffix
from .isosurface import Volume, isosurface_mesh
from .level import sweep_isovalues
from .options import MAX_COORDINATE, LevelOptions, ReadOptions

__all__ = ["InputSet", "VolumeLevel", "FrameLevel", "resolve_input", "level_components"]

SURFACE_SUFFIXES = set(MESH_SUFFIXES) | set(CLOUD_SUFFIXES)


@dataclass(frozen=True, eq=False)
class InputSet:
    """A resolved input: how to build each level, and the unit of epsilon.

    Attributes
    ----------
    kind : {"isovalues", "time-series", "surfaces"}
    source : str
        What the user gave (path, data set name, ``<array>``).
    values : list of float
        The generating parameter of every level.
    sources : list of str
        Where every level comes from.
    builders : list of callable (min_area) -> (components, dropped, notes)
        Builds one level's components; ``notes``: what the user should know
        about that level (NaN vertices dropped, ...).
    unit : float
        Length of one epsilon unit in world units (cell size, or 1).
    cell_area : float
        Area unit for the default ``min_area`` (0 for surfaces).
    notes : list of str
        What the user should know about the input as a whole (NaN voxels
        masked, points dropped, isovalues outside the data range); the
        pipeline copies it, then the builders' notes, into ``Selection.notes``.
    isovalues : list of float or None
        The isovalue of every level of a volume input (None for surfaces).
    """

    kind: str
    source: str
    values: list
    sources: list
    builders: list
    unit: float
    cell_area: float
    notes: list = field(default_factory=list)
    isovalues: list | None = None
    _fingerprints: object = field(default=None, repr=False)
    _volumes: object = field(default=None, repr=False)

    def fingerprints(self) -> list[str]:
        """Content fingerprint of every level (for cache keys), computed on first use.

        Volumes: hash of the volume (or its file) + the level's isovalue, so
        adding isovalues leaves the other levels' keys alone; folders: hash of
        each level's own files; in-memory lists: hash of each item.
        """
        got = self.__dict__.get("_fps")
        if got is None:
            got = list(self._fingerprints())
            self.__dict__["_fps"] = got
        return got

    def volumes(self) -> list[Volume] | None:
        """The volume of every level of a volume input (None for surface inputs)."""
        return None if self._volumes is None else list(self._volumes())


def _as_volume(obj, spacing, where: str = "<array>") -> Volume:
    """``obj`` as a Volume; a masked array's masked voxels become NaN (see :func:`_mask_note`)."""
    if isinstance(obj, Volume) and isinstance(obj.data, np.ma.MaskedArray):
        obj = replace(obj, data=_unmasked(obj.data))
    elif isinstance(obj, np.ma.MaskedArray):
        obj = _unmasked(obj)
    if isinstance(obj, Volume):
        arr = np.asarray(obj.data)
    else:
        try:
            arr = np.asarray(obj)
        except (TypeError, ValueError) as exc:
            raise InputError(f"{where}: not an array of numbers ({type(exc).__name__}: {exc}).") from None
    if arr.ndim != 3:
        raise InputError(f"{where}: a volume must be 3-D, got shape {arr.shape}.")
    if arr.dtype == object or np.iscomplexobj(arr) or not (np.issubdtype(arr.dtype, np.number)
                                                          or arr.dtype == bool):
        raise InputError(f"{where}: a volume must hold real numbers, got dtype {arr.dtype}.")
    if isinstance(obj, Volume):
        return obj
    return Volume(arr, (1.0, 1.0, 1.0) if spacing is None else spacing)


def _unmasked(arr: np.ma.MaskedArray) -> np.ndarray:
    """A masked array's data with its masked voxels NaN (float64 unless it is already floating)."""
    if not np.ma.getmask(arr).any():
        return np.ma.getdata(arr)
    if arr.dtype.kind != "f":
        arr = arr.astype(np.float64)
    return np.ma.filled(arr, np.nan)


def _mask_note(obj, where: str) -> str | None:
    """A note when ``obj`` (or a Volume's data) is a masked array with masked voxels: they are NaN."""
    data = obj.data if isinstance(obj, Volume) else obj
    if not isinstance(data, np.ma.MaskedArray):
        return None
    masked = int(np.count_nonzero(np.ma.getmaskarray(data)))
    if not masked:
        return None
    return (f"{where}: {masked} of {data.size} voxels are masked (numpy masked array); the mask is kept: "
            f"they are read as NaN, so no surface passes through a cell that touches one.")


def _check_volume(volume: Volume, max_memory, loaded: bool, spacing=None) -> None:
    """Refuse volumes marching cubes cannot use (1 voxel thick), that would not fit in memory, or
    whose grid reaches beyond +-MAX_COORDINATE (``spacing``: the user's, named if it is the cause)."""
    shape = volume.data.shape
    thin = [k for k, s in enumerate(shape) if s < 2]
    if thin:
        raise InputError(f"{volume.source}: the volume {'x'.join(map(str, shape))} is 1 voxel thick along "
                         f"array axis {thin[0]}; isosurfaces need at least 2 voxels along every axis.")
    sp, org = np.asarray(volume.spacing, np.float64), np.asarray(volume.origin, np.float64)
    with np.errstate(over="ignore", invalid="ignore"):
        far = float(np.max(np.maximum(np.abs(org), np.abs(org + sp * (np.asarray(shape) - 1)))))
    if not far <= MAX_COORDINATE:
        dims = "x".join(map(str, shape))
        if spacing is not None:
            raise ParameterError(f"The 'spacing' parameter of select must keep the {dims} grid within "
                                 f"+-{MAX_COORDINATE:g} world units (cell areas and squared distances overflow "
                                 f"beyond). Got {','.join(f'{v:g}' for v in spacing)!r} instead.")
        raise InputError(f"{volume.source}: the voxel spacing {tuple(volume.spacing)} and origin "
                         f"{tuple(volume.origin)} put the {dims} grid at up to {far:.3g} world units; pcsel needs "
                         f"coordinates within +-{MAX_COORDINATE:g} (cell areas and squared distances overflow "
                         f"beyond): give 'spacing'.")
    check_volume_memory(shape, volume.data.dtype, volume.source, max_memory, loaded=loaded)


def _nan_note(volume: Volume) -> str | None:
    """A note when some voxels are NaN/inf (they are masked, see :mod:`pcsel.isosurface`)."""
    if volume.all_finite:
        return None
    bad = int(volume.data.size - np.count_nonzero(np.isfinite(volume.data)))
    if not bad:
        return None
    return (f"{volume.source}: {bad} of {volume.data.size} voxels are NaN/inf; they are masked "
            f"(no surface passes through a cell that touches one).")


def _sweep_values(volume: Volume, levels, isovalues, value_range) -> list[float]:
    lo, hi = volume.finite_range
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise InputError(f"{volume.source}: the volume has no finite values.")
    if isovalues is not None:
        if levels is not None or value_range is not None:
            raise ParameterError("Give either 'isovalues' or 'levels'/'value_range' to select, not both.")
        try:
            vals = [float(v) for v in (isovalues.split(",") if isinstance(isovalues, str) else isovalues)]
        except (TypeError, ValueError):
            vals = []
        if not vals or not all(math.isfinite(v) for v in vals):
            raise ParameterError(f"The 'isovalues' parameter of select must be finite numbers. Got {isovalues!r} instead.")
        if len(set(vals)) != len(vals):
            raise ParameterError(f"The 'isovalues' parameter of select must not repeat values. Got {isovalues!r} instead.")
        return sorted(vals)
    count = check_int("levels", 32 if levels is None else levels, "select")
    if value_range is not None:
        try:
            a, b = (float(v) for v in value_range)
        except (TypeError, ValueError):
            raise ParameterError(f"The 'value_range' parameter of select must be two numbers lo,hi. Got {value_range!r} instead.") from None
        if not (math.isfinite(a) and math.isfinite(b) and a < b):
            raise ParameterError(f"The 'value_range' parameter of select must be lo < hi. Got {value_range!r} instead.")
        lo, hi = a, b
    if lo == hi:
        raise InputError(f"{volume.source}: the volume is constant ({lo:g}); it has no isosurface.")
    return sweep_isovalues(lo, hi, count)


def _range_notes(volume: Volume, values: list[float]) -> list[str]:
    lo, hi = volume.finite_range
    out = [v for v in values if not lo < v < hi]
    if not out:
        return []
    shown = ", ".join(f"{v:g}" for v in out[:5]) + (" ..." if len(out) > 5 else "")
    return [f"{volume.source}: isovalue{'s' if len(out) > 1 else ''} {shown} not strictly inside the data "
            f"range ({lo:g}, {hi:g}): {'those levels are' if len(out) > 1 else 'that level is'} empty."]


@dataclass(frozen=True, eq=False)
class VolumeLevel:
    """Builder of one level of an in-memory volume: its isosurface at ``isovalue``.

    A plain object (not a closure) so the pipeline can hand workers the same
    level on a shared, file-backed copy of the volume (:meth:`on`) instead of
    a copy of the volume per call.
    """

    volume: Volume
    isovalue: float

    def __call__(self, min_area: float):
        comps, dropped = level_components(self.volume, self.isovalue, min_area)
        return comps, dropped, []

    def on(self, volume: Volume) -> "VolumeLevel":
        """The same level on another copy of the volume."""
        return VolumeLevel(volume, self.isovalue)


def _read_frame(path: Path, read_kw: dict, expect: tuple) -> Volume:
    """One volume of a folder time series, checked against the series' first."""
    vol = read_volume(path, **read_kw)
    if (vol.data.shape, vol.spacing) != expect:
        raise InputError(f"{path}: shape {vol.data.shape} / spacing {vol.spacing} differ from the "
                         f"series' first volume ({expect[0]} / {expect[1]}).")
    return vol


@dataclass(eq=False)
class FrameLevel:
    """Builder of one level of a folder time series: the isosurface of one volume file.

    The file is read once per run, where the run is driven: :meth:`volume`
    keeps what it read, so the baselines use the same volume, and the
    pipeline ships workers a :class:`VolumeLevel` on a shared copy of it
    (:meth:`pcsel.executor.Executor.share`) instead of the file's name.
    """

    path: Path
    isovalue: float
    read_kw: dict
    expect: tuple
    _volume: Volume | None = None
    #: the series' first volume's dtype, and this frame's as read (shared copies may be float32)
    first_dtype: str | None = None
    dtype: str | None = None

    def volume(self) -> Volume:
        """The frame's volume (read on first use, checked against the series' first)."""
        if self._volume is None:
            self._volume = _read_frame(self.path, self.read_kw, self.expect)
        if self.dtype is None:
            self.dtype = self._volume.data.dtype.name
        return self._volume

    def on(self, volume: Volume | None) -> "FrameLevel":
        """The same level on another copy of its volume (None: read it again where it runs)."""
        if self.dtype is None:  # the dtype of the file as read, before a shared copy converts it
            self.volume()
        return FrameLevel(self.path, self.isovalue, self.read_kw, self.expect, volume, self.first_dtype, self.dtype)

    def __call__(self, min_area: float):
        vol = self.volume()
        notes = [n for n in (_nan_note(vol), self._dtype_note()) if n]
        comps, dropped = level_components(vol, self.isovalue, min_area)
        return comps, dropped, notes

    def _dtype_note(self) -> str | None:
        if self.first_dtype is None or self.dtype == self.first_dtype:
            return None
        return (f"{self.path}: dtype {self.dtype}, unlike the series' first volume ({self.first_dtype}); "
                f"the one isovalue {self.isovalue:g} is applied to its values as they are.")


def _surface_builder(files: Sequence[Path]):
    def build(min_area: float):
        comps: list[Component] = []
        dropped: list[float] = []
        notes: list[str] = []
        for f in files:
            c, d = read_surface_file(f, min_area, notes)
            comps += c
            dropped += d
        return comps, dropped, notes
    return build


def _level_item_builder(item, where: str):
    """Components of one in-memory level: a cloud, a (vertices, triangles) mesh, or a list of those."""
    from .io import _cloud, _mesh_components

    def one(obj, min_area: float):
        if isinstance(obj, Component):
            if obj.is_cloud or obj.area >= min_area:
                return [obj], []
            return [], [obj.area]
        if isinstance(obj, tuple) and len(obj) == 2:
            try:
                v = np.asarray(obj[0], dtype=np.float64)
                t = np.asarray(obj[1])
            except (TypeError, ValueError):
                raise InputError(f"{where}: a mesh must be (vertices (V,3), triangles (T,3)) of numbers.") from None
            if v.ndim != 2 or v.shape[1] != 3 or t.ndim != 2 or t.shape[1] != 3 or \
                    not (np.issubdtype(t.dtype, np.integer) or t.size == 0):
                raise InputError(f"{where}: a mesh must be (vertices (V,3), triangles (T,3) integers).")
            if t.shape[0] == 0:
                return ([_cloud(where, v, None)] if v.shape[0] else []), []
            return _mesh_components(where, v, t.astype(np.int64), min_area, None)
        try:
            pts = np.asarray(obj, dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError(f"{where}: a point cloud must be a non-empty (N, 3) array of numbers.") from None
        if pts.ndim == 2 and pts.shape == (0, 3):
            return [], []  # an empty level: data, not an error
        return [_cloud(where, pts, None)], []

    def build(min_area: float):  # its notes are found before any builder runs (_in_memory_notes)
        parts = item if isinstance(item, list) and _ndim(item) != 2 else [item]
        comps, dropped = [], []
        for p in parts:
            c, d = one(p, min_area)
            comps += c
            dropped += d
        return comps, dropped, []
    return build


def resolve_input(source, level_options: LevelOptions | None = None, read: ReadOptions | None = None,
                  **options) -> InputSet:
    """Turn what the user gave into an :class:`InputSet` (see :func:`pcsel.select`).

    Parameters
    ----------
    source
        As :func:`pcsel.select`'s ``source``.
    level_options, read : LevelOptions, ReadOptions, optional
        Which levels, and how to read the input; built from ``options``
        (:func:`pcsel.select`'s keyword arguments of those groups) when not given.
    """
    if level_options is None:
        level_options = LevelOptions(**{k: options.pop(k) for k in list(options) if k in _LEVEL_FIELDS})
    if read is None:
        read = ReadOptions(**options)
    elif options:
        raise TypeError(f"resolve_input() got unexpected keyword arguments {sorted(options)}")
    lv = level_options
    return _resolve(source, lv.levels, lv.isovalues, lv.value_range, lv.isovalue, read)


_LEVEL_FIELDS = ("levels", "isovalues", "value_range", "isovalue", "min_area")


def _resolve(source, levels, isovalues, value_range, isovalue, read: ReadOptions) -> InputSet:
    from . import datasets

    memory_limit(read.max_memory)  # validates
    read_kw = read.read_kw()
    max_memory = read.max_memory
    # in-memory sequences: levels of surfaces, or a time series of volumes
    if isinstance(source, (list, tuple)) and not (isinstance(source, tuple) and len(source) == 2
                                                  and np.ndim(source[1]) == 2 and np.ndim(source[0]) == 2):
        if len(source) == 0:
            raise InputError("<levels>: the list of levels is empty.")
        if all(isinstance(s, Volume) or _ndim(s) == 3 for s in source):
            masks = [n for n in (_mask_note(s, f"<volume {i}>") for i, s in enumerate(source)) if n]
            vols = [_as_volume(s, read.spacing, f"<volume {i}>") for i, s in enumerate(source)]
            return _series_input(vols, isovalue, levels, isovalues, max_memory, masks, read.spacing)
        _no_sweep(levels, isovalues, value_range, isovalue, "a list of surfaces")
        # Open3D geometries and analytic surfaces (pcsel.surfaces) become numpy here: only arrays
        # cross processes, and the cache fingerprints their content
        items, notes = _in_memory_levels(list(source))
        notes = _in_memory_notes(items) + notes  # here, not in the builders: those may run in other processes

        def item_fps():
            return [fingerprint_bytes(b"surfaces", str(i).encode(), _hash_item(item).encode())
                    for i, item in enumerate(items)]
        return InputSet("surfaces", "<levels>", [float(i) for i in range(len(items))],
                        [f"<level {i}>" for i in range(len(items))],
                        [_level_item_builder(s, f"<level {i}>") for i, s in enumerate(items)], 1.0, 0.0,
                        notes, None, item_fps)
    if isinstance(source, (str, Path)):
        path = Path(source)
        if not path.exists():
            if str(source) in datasets.DATASETS:
                # a built-in data set, with its default parameters where none are given
                name, got, dflt = str(source), datasets.load(str(source)), datasets.defaults(str(source))
                if isinstance(got, list):  # a time series (5jets)
                    if isovalue is None and levels is None and isovalues is None:
                        isovalue = dflt.get("isovalue")
                    inp = _series_input(got, isovalue, levels, isovalues, max_memory)
                    return replace(inp, source=name, sources=[f"{name}[{i}]" for i in range(len(got))])
                if value_range is None and isovalues is None and isovalue is None:
                    value_range = dflt.get("value_range")
                return _volume_input(got, name, levels, isovalues, value_range, isovalue,
                                     base=lambda: "dataset:" + fingerprint_volume(got))
            raise InputError(f"{source}: no such file or folder, and not a built-in data set "
                             f"({', '.join(datasets.names())}).")
        if path.is_dir() and volume_suffix(path) != ".zarr":
            return _folder_input(path, levels, isovalues, value_range, isovalue, read)
        if volume_suffix(path) is None and path.suffix.lower() in SURFACE_SUFFIXES:
            raise InputError(f"{path}: one surface file is one level; give a folder of meshes / point clouds "
                             f"(one level per file, or per sub-folder).")
        vol = read_volume(path, **read_kw)
        _check_volume(vol, max_memory, loaded=True, spacing=read.spacing)
        return _volume_input(vol, str(path), levels, isovalues, value_range, isovalue,
                             base=lambda: "file:" + fingerprint_path(path) + ":" + repr(read.key()))
    mask = _mask_note(source, "<array>")
    vol = _as_volume(source, read.spacing)
    _check_volume(vol, max_memory, loaded=True, spacing=read.spacing)
    return _volume_input(vol, "<array>", levels, isovalues, value_range, isovalue,
                         base=lambda: "volume:" + fingerprint_volume(vol), notes=[mask] if mask else [])


def _series_input(vols: list[Volume], isovalue, levels, isovalues, max_memory, notes=None,
                  spacing=None) -> InputSet:
    """An in-memory time series of volumes at one isovalue (``notes``: what is known of them already)."""
    iso = _time_series_isovalue(isovalue, levels, isovalues, "<volumes>")
    notes = list(notes or [])
    for i, v in enumerate(vols):
        if (v.data.shape, v.spacing) != (vols[0].data.shape, vols[0].spacing):
            raise InputError(f"<volume {i}>: shape {v.data.shape} / spacing {v.spacing} differ from "
                             f"the series' first volume ({vols[0].data.shape} / {vols[0].spacing}).")
        _check_volume(v, max_memory, loaded=True, spacing=spacing)
        note = _nan_note(v)
        if note:
            notes.append(note)

    def fps():
        return [fingerprint_bytes(b"time-series", str(i).encode(),
                                  (fingerprint_volume(v) + repr(float(iso))).encode()) for i, v in enumerate(vols)]
    return InputSet("time-series", "<volumes>", [float(i) for i in range(len(vols))],
                    [f"<volume {i}>" for i in range(len(vols))],
                    [VolumeLevel(v, iso) for v in vols], vols[0].cell_size, vols[0].cell_size ** 2,
                    notes, [iso] * len(vols), fps, lambda: vols)


def _folder_input(path: Path, levels, isovalues, value_range, isovalue, read: ReadOptions) -> InputSet:
    """A folder: a time series of volume files, or levels of surface files."""
    folder = list_folder(path)
    read_kw = read.read_kw()

    def fps(kind: str, iso, *extra: bytes):
        return [fingerprint_bytes(kind.encode(), repr(float(value)).encode(), repr(read.key()).encode(),
                                  repr(iso).encode(), *extra, *(fingerprint_path(f).encode() for f in files))
                for value, _where, files in folder.levels]
    if folder.kind == "time-series":
        iso = _time_series_isovalue(isovalue, levels, isovalues, str(path))
        first = read_volume(folder.levels[0][2][0], **read_kw)
        _check_volume(first, max_memory=read.max_memory, loaded=True, spacing=read.spacing)
        expect = (first.data.shape, first.spacing)
        dtype = first.data.dtype.name
        builders = [FrameLevel(files[0], iso, read_kw, expect, first_dtype=dtype) for _, _, files in folder.levels]
        builders[0]._volume = first

        def volumes():  # the same reads as the level builders' (each file once per run)
            return [b.volume() for b in builders]
        # the first volume's dtype is in every level's key: a level's notes compare its dtype with it
        return InputSet("time-series", str(path), [v for v, _, _ in folder.levels],
                        [s for _, s, _ in folder.levels], builders, first.cell_size, first.cell_size ** 2,
                        list(folder.notes), [iso] * len(builders),
                        lambda: fps("time-series", iso, dtype.encode()), volumes)
    _no_sweep(levels, isovalues, value_range, isovalue, "a folder of surfaces")
    return InputSet("surfaces", str(path), [v for v, _, _ in folder.levels],
                    [s for _, s, _ in folder.levels],
                    [_surface_builder(files) for _, _, files in folder.levels], 1.0, 0.0, list(folder.notes), None,
                    lambda: fps("surfaces", None))


def _in_memory_levels(source: list) -> tuple[list, list[str]]:
    """The levels with their Open3D geometries and surfaces as numpy (:func:`pcsel.surfaces.level_parts`)."""
    from .surfaces import is_open3d, is_surface

    def foreign(obj):
        return is_open3d(obj) or is_surface(obj)

    if not any(foreign(p) for item in source
               for p in (item if isinstance(item, list) and _ndim(item) != 2 else [item])):
        return source, []
    from .surfaces import level_parts

    return level_parts(source)


def _hash_item(item) -> str:
    """Content hash of an in-memory level: a cloud, a mesh tuple, a Component or a list of those.

    Clouds and mesh vertices are hashed as float64, triangles as int64 -- the
    values the builder uses -- so the same data in other dtypes (Open3D's
    int32 triangles, float32 tensors) has the same key.
    """
    if isinstance(item, Component):
        return "C" + fingerprint_array(item.vertices) + fingerprint_array(item.triangles) + repr(item.area)
    if isinstance(item, tuple):
        if len(item) == 2:
            return ("T(" + _hash_item(item[0]) + ",A"
                    + fingerprint_array(_canonical(item[1], np.int64, np.integer)) + ")")
        return "T(" + ",".join(_hash_item(x) for x in item) + ")"
    if isinstance(item, list):
        return "L[" + ",".join(_hash_item(x) for x in item) + "]"
    return "A" + fingerprint_array(_canonical(item, np.float64, np.number))


def _canonical(obj, dtype, kind) -> np.ndarray:
    """``obj`` as ``dtype`` when it is an array of that kind of number (else as it is, for the builder to refuse)."""
    arr = np.asarray(obj)
    if np.issubdtype(arr.dtype, kind) and not np.iscomplexobj(arr) and arr.dtype != dtype:
        return arr.astype(dtype)
    return arr


def _in_memory_notes(source) -> list[str]:
    """Notes on in-memory levels (NaN points dropped), found before any builder runs."""
    notes: list[str] = []
    for i, item in enumerate(source):
        parts = item if isinstance(item, list) and _ndim(item) != 2 else [item]
        for part in parts:
            try:
                if isinstance(part, Component):
                    continue
                pts = np.asarray(part[0] if isinstance(part, tuple) and len(part) == 2 else part, dtype=np.float64)
            except (TypeError, ValueError, IndexError):
                continue  # the builder raises the proper error
            if pts.ndim != 2 or pts.shape[1:] != (3,) or pts.shape[0] == 0:
                continue
            bad = int((~np.isfinite(pts).all(axis=1)).sum())
            if bad and bad < pts.shape[0]:
                what = "vertices (and the triangles using them)" if isinstance(part, tuple) else "points"
                notes.append(f"<level {i}>: {bad} of {pts.shape[0]} {what} with NaN/inf coordinates dropped.")
    return notes


def _ndim(obj) -> int:
    try:
        return np.ndim(obj)
    except (TypeError, ValueError):  # ragged nested lists
        return -1


def _volume_input(volume: Volume, source: str, levels, isovalues, value_range, isovalue, *, base,
                  notes=()) -> InputSet:
    """An isovalue sweep of one volume; ``base()``: the content hash of the volume (or its file);
    ``notes``: what is known of the input already (a masked array's mask)."""
    if isovalue is not None:
        if isovalues is not None or levels is not None:
            raise ParameterError("Give 'isovalue' (one level) or 'levels'/'isovalues' to select, not both.")
        try:
            isovalues = [float(isovalue)]
        except (TypeError, ValueError):
            raise ParameterError(f"The 'isovalue' parameter of select must be a finite number. "
                                 f"Got {isovalue!r} instead.") from None
    vals = _sweep_values(volume, levels, isovalues, value_range)
    notes = list(notes) + [n for n in [_nan_note(volume)] if n] + \
        (_range_notes(volume, vals) if isovalues is not None else [])

    def fps():
        b = base()
        return [fingerprint_bytes(b.encode(), repr(float(v)).encode()) for v in vals]
    return InputSet("isovalues", source, vals, [f"isovalue {v:.6g}" for v in vals],
                    [VolumeLevel(volume, v) for v in vals], volume.cell_size, volume.cell_size ** 2, notes,
                    list(vals), fps, lambda: [volume] * len(vals))


def _time_series_isovalue(isovalue, levels, isovalues, where: str) -> float:
    if levels is not None or isovalues is not None:
        raise ParameterError(f"{where} is a time series: give one 'isovalue', not 'levels'/'isovalues'.")
    if isovalue is None:
        raise ParameterError(f"{where} is a time series of volumes: the 'isovalue' parameter of select is required.")
    try:
        v = float(isovalue)
    except (TypeError, ValueError):
        v = math.nan
    if not math.isfinite(v):
        raise ParameterError(f"The 'isovalue' parameter of select must be finite. Got {isovalue!r} instead.")
    return v


def _no_sweep(levels, isovalues, value_range, isovalue, what: str) -> None:
    given = [n for n, v in (("levels", levels), ("isovalues", isovalues), ("value_range", value_range),
                            ("isovalue", isovalue)) if v is not None]
    if given:
        raise ParameterError(f"'{given[0]}' applies to volumes; the input is {what}.")


def level_components(volume: Volume, isovalue: float, min_area: float) -> tuple[list[Component], list[float]]:
    """Components of the isosurface at ``isovalue``, and the dropped areas."""
    verts, tris = isosurface_mesh(volume, isovalue)
    return split_components(verts, tris, min_area)
