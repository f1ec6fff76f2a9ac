"""Reading inputs: volumes, time series of volumes, folders of meshes and clouds.

Conventions (also in the README):

- ``.raw``: needs ``shape=(X, Y, Z)``, ``dtype`` and byte order; x varies
  fastest in the file (volvis/VTK), so the numpy array is ``[z, y, x]``;
  ``spacing=(sx, sy, sz)`` is given x first, like ``shape``.
- ``.nrrd`` / ``.vti``: spacing and origin from the header; array ``[z, y, x]``.
- ``.nii`` / ``.nii.gz``: voxel size from the header zooms; array ``[x, y, z]``
  (the affine's rotation is not applied).
- ``.npy`` / ``.npz`` (one array) / ``.zarr`` arrays: spacing is per array
  axis, as in scikit-image; geometry follows the array axes.

Every failure is an :class:`~pcsel.errors.InputError` naming the file.
"""

from __future__ import annotations

import contextvars
import io
import math
import re
import struct
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .components import Component, split_components
from .errors import InputError, available_memory, check_memory, format_bytes
from .isosurface import Volume
from .level import natural_key, number_in_name, numbers_in_names
from .options import MAX_COORDINATE, parse_spacing, resolve_byteorder

__all__ = [
    "VOLUME_SUFFIXES", "MESH_SUFFIXES", "CLOUD_SUFFIXES",
    "read_volume", "read_surface_file", "volume_suffix", "list_folder", "FolderInput",
    "write_ply", "volume_memory", "memory_limit", "check_volume_memory", "check_surface_header",
]

VOLUME_SUFFIXES = (".npy", ".npz", ".raw", ".nrrd", ".nhdr", ".vti", ".nii", ".nii.gz", ".zarr")
MESH_SUFFIXES = (".ply", ".obj", ".stl", ".off", ".vtp", ".vtk", ".vtu")  # VTK ones: see _read_vtk
CLOUD_SUFFIXES = (".ply", ".pcd", ".xyz", ".npy", ".vtp", ".vtk", ".vtu")

#: Largest uncompressed array read from an .npz member, whatever the memory limit
#: (a zip bomb is refused from its declared sizes, before anything is inflated).
MAX_NPZ_BYTES = 8 * 2**30

#: Bytes per voxel that extracting isosurfaces needs on top of ``2 x`` the data
#: (the data, a NaN-filled copy): the float32 field scikit-image works on, the
#: finite masks and the meshes. Measured peak RSS on a 256^3 distorted sphere:
#: 7.9 B/voxel (float32, uint8), 16 B/voxel (float64 with NaN).
MC_BYTES_PER_VOXEL = 12

#: Fraction of the available memory a volume may use by default.
MEMORY_FRACTION = 0.8


# ----------------------------------------------------------------------------- memory

def volume_memory(shape, itemsize: int, loaded: bool = False) -> int:
    """Estimated peak bytes to hold a volume of ``shape`` and extract its isosurfaces.

    ``loaded``: the data is already in memory, count only what is still to come.
    """
    voxels = math.prod(int(s) for s in shape)
    return voxels * ((1 if loaded else 2) * int(itemsize) + MC_BYTES_PER_VOXEL)


def memory_limit(max_memory=None) -> float:
    """Bytes a volume may take: ``max_memory`` (validated), else 80 % of the available memory."""
    v = check_memory("max_memory", max_memory, "select")
    return MEMORY_FRACTION * available_memory() if v is None else v


def check_volume_memory(shape, dtype, source, max_memory=None, loaded: bool = False) -> None:
    """Refuse a volume whose estimated peak memory is over the limit, before allocating it."""
    itemsize = np.dtype(dtype).itemsize
    need = volume_memory(shape, itemsize, loaded)
    limit = memory_limit(max_memory)
    if need > limit:
        dims = "x".join(str(int(s)) for s in shape)
        how = "the max_memory limit" if max_memory is not None else \
            f"{MEMORY_FRACTION:.0%} of the available memory"
        raise InputError(f"{source}: a {dims} {np.dtype(dtype).name} volume needs about {format_bytes(need)} "
                         f"{'more ' if loaded else ''}to {'' if loaded else 'read and '}extract isosurfaces, over {how} ({format_bytes(limit)}); "
                         f"raise 'max_memory' (e.g. 64G, or 'unlimited') to try anyway.")


# ----------------------------------------------------------------------------- volumes

def volume_suffix(path: Path) -> str | None:
    """The volume suffix of ``path`` (``.nii.gz`` counts as one), or None."""
    name = path.name.lower()
    for suf in sorted(VOLUME_SUFFIXES, key=len, reverse=True):
        if name.endswith(suf):
            return suf
    return None


def _parse3(value, name: str, path: Path, cast=float) -> tuple:
    if value is None:
        return None
    if isinstance(value, str):
        value = [v for v in value.replace("x", ",").split(",") if v.strip()]
    try:
        out = tuple(cast(v) for v in value)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"{path}: '{name}' must be three comma-separated numbers, got {value!r}.") from None
    if len(out) != 3:
        raise InputError(f"{path}: '{name}' must have three values (x,y,z), got {len(out)}.")
    return out


def _require(module: str, extra: str, path: Path):
    try:
        return __import__(module)
    except ImportError:
        raise InputError(f"{path}: reading this format needs the '{module}' package "
                         f"(pip install 'pcsel[{extra}]').") from None


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text[:200]}" if text else type(exc).__name__


def read_volume(path, *, shape=None, dtype=None, byteorder: str = "little",
                spacing=None, max_memory=None) -> Volume:
    """Read a volume file into a :class:`~pcsel.isosurface.Volume`.

    Parameters
    ----------
    path : str or Path
    shape : (X, Y, Z) ints or "X,Y,Z", optional
        Required for ``.raw``.
    dtype : str, optional
        Required for ``.raw`` (``uint8``, ``uint16``, ``float32``, ...).
    byteorder : {"little", "big"}
        Byte order of ``.raw`` data.
    spacing : (sx, sy, sz) or "sx,sy,sz", optional
        Overrides the header's spacing (x first for x-fastest formats, per
        array axis for numpy arrays).
    max_memory : int, float or str, optional
        Refuse volumes whose estimated peak memory (:func:`volume_memory`) is
        over this many bytes (``"8G"``; ``"unlimited"``). Default: 80 % of
        the available memory. Checked from the header, before reading.

    Raises
    ------
    InputError
        Naming the file: missing, empty, truncated, unknown format, pickled
        objects, not 3-D, too large.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file.")
    suffix = volume_suffix(path)
    if suffix is None:
        raise InputError(f"{path}: unknown volume format (expected one of {', '.join(VOLUME_SUFFIXES)}).")
    if suffix != ".zarr":
        if not path.is_file():
            raise InputError(f"{path}: is a folder, not a {suffix} file.")
        if path.stat().st_size == 0:
            raise InputError(f"{path}: file is empty.")
    spacing_given = parse_spacing(spacing, "read_volume")
    memory_limit(max_memory)  # validate before any reading
    origin = (0.0, 0.0, 0.0)
    axes = ""
    header_spacing = (1.0, 1.0, 1.0)
    try:
        if suffix == ".npy":
            data = _read_npy(path, max_memory)
        elif suffix == ".npz":
            data = _read_npz(path, max_memory)
        elif suffix == ".raw":
            data = _read_raw(path, shape, dtype, byteorder, max_memory)
            axes = "zyx"
        elif suffix in (".nrrd", ".nhdr"):
            data, header_spacing, origin = _read_nrrd(path, max_memory)
            axes = "zyx"
        elif suffix == ".vti":
            data, header_spacing, origin = _read_vti(path, max_memory)
            axes = "zyx"
        elif suffix in (".nii", ".nii.gz"):
            data, header_spacing = _read_nifti(path, max_memory)
            axes = "xyz"
        else:  # .zarr
            data = _read_zarr(path, max_memory)
    except InputError:
        raise
    except MemoryError:
        raise InputError(f"{path}: out of memory reading this {suffix} volume.") from None
    except Exception as exc:  # noqa: BLE001 - third-party readers raise anything on a bad file
        raise InputError(f"{path}: cannot read {suffix} volume ({_one_line(exc)}).") from None
    data = np.asarray(data)
    if data.dtype == object or not (np.issubdtype(data.dtype, np.number) or data.dtype == bool):
        raise InputError(f"{path}: volume must hold numbers, got dtype {data.dtype}.")
    if np.iscomplexobj(data):
        raise InputError(f"{path}: volume must hold real numbers, got dtype {data.dtype}.")
    if data.ndim != 3:
        raise InputError(f"{path}: a volume must be 3-D, got an array of shape {data.shape}.")
    if spacing_given is not None:
        header_spacing = spacing_given
    header_spacing = tuple(float(s) for s in header_spacing)
    if len(header_spacing) != 3 or not all(math.isfinite(s) and s > 0 for s in header_spacing):
        raise InputError(f"{path}: the header's voxel spacing {header_spacing} is not three numbers > 0; "
                         f"give 'spacing'.")
    origin = tuple(float(o) for o in origin)
    if len(origin) != 3 or not all(math.isfinite(o) for o in origin):
        origin = (0.0, 0.0, 0.0)
    if axes == "zyx":
        # headers and --spacing give x first; the array is [z, y, x]
        header_spacing = tuple(header_spacing[::-1])
        origin = tuple(origin[::-1])
    return Volume(data, header_spacing, origin, axes, str(path))


def _npy_header(fh, path: Path, size: int | None):
    """Shape and dtype of an .npy stream, checked against its size; never unpickles."""
    fmt = np.lib.format
    try:
        version = fmt.read_magic(fh)
        if version == (1, 0):
            shape, fortran, dt = fmt.read_array_header_1_0(fh)
        elif version in ((2, 0), (3, 0)):
            shape, fortran, dt = fmt.read_array_header_2_0(fh)
        else:
            raise ValueError(f"unsupported .npy version {version}")
    except Exception as exc:  # noqa: BLE001 - numpy's header parser raises ValueError, SyntaxError, TokenError...
        raise InputError(f"{path}: not a valid .npy array ({_one_line(exc)}).") from None
    if dt.hasobject:
        raise InputError(f"{path}: the array holds pickled Python objects (dtype {dt}); pcsel never "
                         f"unpickles data (allow_pickle=False). Save it as a numeric array.")
    nbytes = math.prod(shape) * dt.itemsize
    if size is not None:
        have = size - fh.tell()
        if nbytes > have:
            raise InputError(f"{path}: truncated .npy: its header says shape {shape} {dt} "
                             f"({nbytes} bytes) but only {have} bytes of data follow.")
        if nbytes < have:  # arrays appended to one file, or a damaged header: never read half of it
            raise InputError(f"{path}: the .npy file is longer than its header says: shape {shape} {dt} "
                             f"is {nbytes} bytes, but {have} bytes of data follow (more than one array, "
                             f"or a damaged header).")
    return shape, fortran, dt


def _read_npy(path: Path, max_memory) -> np.ndarray:
    with open(path, "rb") as fh:
        shape, _, dt = _npy_header(fh, path, path.stat().st_size)
    if len(shape) == 3:
        check_volume_memory(shape, dt, path, max_memory)
    return np.load(path, allow_pickle=False, mmap_mode="r")


def _read_npz(path: Path, max_memory) -> np.ndarray:
    """The one array of an .npz, its declared sizes checked before inflating (zip bombs)."""
    with zipfile.ZipFile(path) as zf:
        members = [i for i in zf.infolist() if not i.is_dir()]
        names = [i.filename[:-4] if i.filename.endswith(".npy") else i.filename for i in members]
        if len(members) != 1:
            raise InputError(f"{path}: an .npz volume must hold exactly one array, found {len(members)}"
                             + (f" ({', '.join(names[:5])})" if names else "") + ".")
        info = members[0]
        if info.file_size > MAX_NPZ_BYTES:
            raise InputError(f"{path}: member {names[0]} expands to {format_bytes(info.file_size)}, "
                             f"over the {format_bytes(MAX_NPZ_BYTES)} limit for .npz members.")
        with zf.open(info) as fh:
            shape, _, dt = _npy_header(fh, path, info.file_size)
        if len(shape) == 3:
            check_volume_memory(shape, dt, path, max_memory)
        with zf.open(info) as fh:  # read_array reads the header again
            return np.lib.format.read_array(fh, allow_pickle=False)


def _read_raw(path: Path, shape, dtype, byteorder: str, max_memory) -> np.ndarray:
    if shape is None or dtype is None:
        raise InputError(f"{path}: a .raw volume needs 'shape' (X,Y,Z) and 'dtype'.")
    shp = _parse3(shape, "shape", path, cast=int)
    if min(shp) < 1:
        raise InputError(f"{path}: 'shape' values must be >= 1, got {shp}.")
    try:
        dt = np.dtype(dtype)
    except TypeError:
        raise InputError(f"{path}: 'dtype' {dtype!r} is not a numpy dtype (e.g. uint8, uint16, float32).") from None
    if dt.hasobject or not (np.issubdtype(dt, np.number) or dt == bool) or np.issubdtype(dt, np.complexfloating):
        raise InputError(f"{path}: 'dtype' must be a real numeric type (e.g. uint8, float32), got {dt}.")
    byteorder = resolve_byteorder(dtype, byteorder, "read_volume")  # '>f4' states its own
    dt = dt.newbyteorder("<" if byteorder == "little" else ">")
    expected = math.prod(shp) * dt.itemsize
    size = path.stat().st_size
    if size != expected:
        raise InputError(f"{path}: file has {size} bytes but 'shape' {','.join(map(str, shp))} x "
                         f"{dt.name} needs {expected}.")
    check_volume_memory(shp, dt, path, max_memory)
    data = np.fromfile(path, dtype=dt).reshape(shp[::-1])  # x fastest -> [z, y, x]
    return data.astype(dt.newbyteorder("="), copy=False)


def _read_nrrd(path: Path, max_memory):
    nrrd = _require("nrrd", "formats", path)
    header = nrrd.read_header(str(path))
    sizes = [int(s) for s in np.atleast_1d(header.get("sizes", []))]
    if len(sizes) != 3:
        raise InputError(f"{path}: a volume must be 3-D, the NRRD header gives sizes {sizes}.")
    try:
        dt = nrrd.reader._determine_datatype(header)
    except Exception:  # noqa: BLE001 - private helper; fall back to the widest type
        dt = np.dtype(np.float64)
    check_volume_memory(sizes, dt, path, max_memory)
    data, header = nrrd.read(str(path), index_order="C")
    spacing = (1.0, 1.0, 1.0)
    if "spacings" in header:
        spacing = tuple(float(s) for s in header["spacings"])[:3]
    elif "space directions" in header:
        dirs = np.asarray(header["space directions"], dtype=float)
        spacing = tuple(float(np.linalg.norm(d)) for d in dirs)[:3]
    origin = tuple(float(o) for o in header.get("space origin", (0.0, 0.0, 0.0)))[:3]
    return data, spacing, origin


def _read_vti(path: Path, max_memory):
    _require("vtk", "formats", path)
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkCommonCore import vtkObject
    from vtkmodules.vtkIOXML import vtkXMLImageDataReader

    vtkObject.GlobalWarningDisplayOff()  # bad files: our one line, not VTK's stderr dump
    reader = vtkXMLImageDataReader()
    if not reader.CanReadFile(str(path)):
        raise InputError(f"{path}: not a readable VTK XML image (.vti) file.")
    reader.SetFileName(str(path))
    reader.UpdateInformation()
    ext = reader.GetOutputInformation(0).Get(_whole_extent_key())
    if ext is not None and len(ext) == 6:
        dims = [max(0, ext[2 * k + 1] - ext[2 * k] + 1) for k in range(3)]
        check_volume_memory(dims[::-1], np.float64, path, max_memory)
    reader.Update()
    if reader.GetErrorCode() != 0:
        raise InputError(f"{path}: cannot read .vti volume (VTK error code {reader.GetErrorCode()}).")
    img = reader.GetOutput()
    dims = img.GetDimensions()
    arr = img.GetPointData().GetScalars()
    if arr is None:
        raise InputError(f"{path}: the .vti file has no point scalars.")
    data = vtk_to_numpy(arr)
    if data.ndim != 1:
        raise InputError(f"{path}: the .vti scalars have {data.shape[1]} components, need 1.")
    if data.shape[0] != dims[0] * dims[1] * dims[2]:
        raise InputError(f"{path}: the .vti holds {data.shape[0]} values for {dims[0]}x{dims[1]}x{dims[2]} points.")
    return data.reshape(dims[2], dims[1], dims[0]), tuple(img.GetSpacing()), tuple(img.GetOrigin())


def _whole_extent_key():
    from vtkmodules.vtkCommonExecutionModel import vtkStreamingDemandDrivenPipeline

    return vtkStreamingDemandDrivenPipeline.WHOLE_EXTENT()


def _read_nifti(path: Path, max_memory):
    import logging

    nib = _require("nibabel", "formats", path)
    log = logging.getLogger("nibabel")
    level = log.level
    log.setLevel(logging.ERROR)  # its "setting 0 dims to 1" fix-ups: refused below in one line instead
    try:
        img = nib.load(str(path))
        with nib.openers.ImageOpener(str(path)) as fh:  # the header as written, before nibabel's fix-ups
            pixdim = type(img.header).from_fileobj(fh, check=False)["pixdim"]
    finally:
        log.setLevel(level)
    shape = tuple(int(s) for s in img.shape)
    if len(shape) == 4 and shape[3] == 1:
        shape = shape[:3]
    if len(shape) != 3:
        raise InputError(f"{path}: a volume must be 3-D, the NIfTI header gives shape {shape}.")
    scaled = getattr(img.dataobj, "slope", 1) != 1 or getattr(img.dataobj, "inter", 0) != 0
    check_volume_memory(shape, np.float64 if scaled else img.get_data_dtype(), path, max_memory)
    data = np.asarray(img.dataobj)
    if data.ndim == 4 and data.shape[3] == 1:
        data = data[..., 0]
    zooms = tuple(float(z) for z in np.asarray(pixdim, dtype=np.float64)[1:4])
    return data, zooms


def _read_zarr(path: Path, max_memory):
    zarr = _require("zarr", "formats", path)
    from .cache import local_zarr

    arr = zarr.open_array(local_zarr(path, read_only=True), mode="r")
    if len(arr.shape) != 3:
        raise InputError(f"{path}: a volume must be 3-D, the zarr array has shape {tuple(arr.shape)}.")
    if np.dtype(arr.dtype).hasobject:
        raise InputError(f"{path}: the zarr array holds Python objects; pcsel needs numbers.")
    check_volume_memory(arr.shape, arr.dtype, path, max_memory)
    return arr[...]


# ----------------------------------------------------------------------------- surfaces

def read_surface_file(path: Path, min_area: float = 0.0,
                      notes: list | None = None) -> tuple[list[Component], list[float]]:
    """Components of one mesh or point-cloud file.

    Meshes (``.ply .obj .stl .off``) are split into connected components;
    point clouds (``.ply`` without faces, ``.pcd .xyz .npy``) are one component.

    Meshes are read with trimesh (imported on first use) and point clouds with
    pcsel's PCD reader or Open3D (``.xyz``, compressed PCD); see
    :func:`_read_mesh` for what is kept from the file. Headers that state
    element counts (PLY, PCD, OFF, binary STL) are checked against the file
    size before anything is read, so a header claiming 10^12 vertices is
    refused instead of allocated. Points (vertices) with NaN or infinite
    coordinates are dropped, with the triangles using them, and a line saying
    so is appended to ``notes``. Every failure is one :class:`InputError` line
    naming the file.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if not path.exists():
        raise InputError(f"{path}: no such file.")
    if not path.is_file():
        raise InputError(f"{path}: is a folder, not a surface file.")
    if path.stat().st_size == 0:
        raise InputError(f"{path}: file is empty.")
    if suffix not in MESH_SUFFIXES and suffix not in CLOUD_SUFFIXES:
        raise InputError(f"{path}: unknown surface format (meshes: {' '.join(MESH_SUFFIXES)}; "
                         f"clouds: {' '.join(CLOUD_SUFFIXES)}).")
    try:
        with open(path, "rb") as fh:
            fh.read(1)
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or exc}).") from None
    if suffix == ".npy":
        with open(path, "rb") as fh:
            shape, _, _ = _npy_header(fh, path, path.stat().st_size)
        if len(shape) != 2 or shape[1] != 3:
            raise InputError(f"{path}: a point cloud must be a non-empty (N, 3) array, got shape {shape}.")
        try:
            pts = np.load(path, allow_pickle=False)
        except (OSError, ValueError, EOFError) as exc:
            raise InputError(f"{path}: cannot read .npy point cloud ({_one_line(exc)}).") from None
        return [_cloud(path, pts, notes)], []
    check_surface_header(path)
    try:
        if suffix in MESH_SUFFIXES:
            verts, tris = _read_mesh(path, suffix, notes)
            if tris.shape[0]:
                return _mesh_components(path, verts, tris, min_area, notes)
            if suffix == ".off":
                raise InputError(f"{path}: the OFF file has no faces with 3 or more vertices.")
            if suffix not in CLOUD_SUFFIXES:
                raise InputError(f"{path}: no triangles could be read from this {suffix} file "
                                 f"(empty, truncated or not a {suffix} file).")
            if verts.shape[0] == 0:
                raise InputError(f"{path}: the {suffix[1:].upper()} file has no vertices.")
            return [_cloud(path, verts, notes)], []
        if suffix == ".pcd":
            pts = _read_pcd(path)
            if pts is not None:
                if pts.shape[0] == 0:
                    raise InputError(f"{path}: the PCD file has no points.")
                return [_cloud(path, pts, notes)], []
        if suffix == ".xyz":
            pts = _read_xyz(path)
            if pts.shape[0] == 0:
                raise InputError(f"{path}: the .xyz file has no points (only blank or comment lines).")
            return [_cloud(path, pts, notes)], []
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or exc}).") from None
    import open3d as o3d

    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        try:
            pcd = o3d.io.read_point_cloud(str(path))
        except MemoryError:
            raise InputError(f"{path}: out of memory reading this {suffix} file.") from None
        except RuntimeError as exc:
            raise InputError(f"{path}: cannot read {suffix} file ({_one_line(exc)}).") from None
    pts = np.asarray(pcd.points)
    if pts.shape[0] == 0:
        raise InputError(f"{path}: no points could be read (empty, truncated or not a {suffix} file).")
    return [_cloud(path, pts, notes)], []


def _read_xyz(path: Path) -> np.ndarray:
    """Points of an ``.xyz`` file: the first three numbers of every line (more -- normals,
    colours -- are ignored); blank lines and ``#`` comments are skipped. A line with fewer than
    three values, or values that are not numbers, is an InputError naming the line (Open3D's
    reader skipped such lines without a word)."""
    import warnings

    text = path.read_bytes().decode("latin-1")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "input contained no data": refused by the caller
            pts = np.loadtxt(io.StringIO(text), usecols=(0, 1, 2), comments="#", ndmin=2, dtype=np.float64)
    except ValueError as exc:
        for i, line in enumerate(text.splitlines(), 1):
            tok = line.split("#", 1)[0].split()
            if not tok:
                continue
            if len(tok) < 3:
                raise InputError(f"{path}: line {i} has {len(tok)} value{'s' if len(tok) != 1 else ''} "
                                 f"({line.strip()[:40]!r}); every .xyz line needs x y z.") from None
            try:
                [float(t) for t in tok[:3]]
            except ValueError:
                raise InputError(f"{path}: line {i} is not x y z numbers ({line.strip()[:40]!r}).") from None
        raise InputError(f"{path}: cannot read .xyz points ({_one_line(exc)}).") from None
    return pts.reshape(-1, 3)


def _check_coordinates(path, pts: np.ndarray) -> None:
    """Refuse finite coordinates beyond +-MAX_COORDINATE: their areas and squared distances overflow."""
    if not pts.size:
        return
    big = float(np.max(np.abs(pts)))
    if big > MAX_COORDINATE:
        raise InputError(f"{path}: coordinates reach {big:.3g}; pcsel needs them within +-{MAX_COORDINATE:g} "
                         f"(squared distances and areas overflow beyond): "
                         f"rescale the data.")


def _mesh_components(path: Path, verts: np.ndarray, tris: np.ndarray, min_area: float,
                     notes: list | None) -> tuple[list[Component], list[float]]:
    """Split a read mesh after checking its indices and masking NaN vertices."""
    if tris.min() < 0 or tris.max() >= verts.shape[0]:
        raise InputError(f"{path}: a triangle refers to vertex {int(tris.max() if tris.max() >= verts.shape[0] else tris.min())}, "
                         f"but the mesh has {verts.shape[0]} vertices.")
    finite = np.isfinite(verts).all(axis=1)
    if not finite.all():
        keep = finite[tris].all(axis=1)
        if not keep.any():
            raise InputError(f"{path}: every triangle has a vertex with NaN or infinite coordinates.")
        if notes is not None:
            notes.append(f"{path}: {int((~finite).sum())} vertices with NaN/inf coordinates; "
                         f"{int((~keep).sum())} triangles using them dropped.")
        tris = tris[keep]
        verts = np.where(finite[:, None], verts, 0.0)  # unreferenced now
    _check_coordinates(path, verts)
    return split_components(verts, tris, min_area)


def _cloud(path, pts, notes: list | None = None) -> Component:
    pts = np.asarray(pts)
    if pts.dtype == object or pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] == 0:
        raise InputError(f"{path}: a point cloud must be a non-empty (N, 3) array, got shape {pts.shape}.")
    if not (np.issubdtype(pts.dtype, np.integer) or np.issubdtype(pts.dtype, np.floating)):
        raise InputError(f"{path}: a point cloud must hold real numbers, got dtype {pts.dtype}.")
    pts = pts.astype(np.float64)
    finite = np.isfinite(pts).all(axis=1)
    if not finite.all():
        if not finite.any():
            raise InputError(f"{path}: every point has NaN or infinite coordinates.")
        if notes is not None:
            notes.append(f"{path}: {int((~finite).sum())} of {pts.shape[0]} points with NaN/inf "
                         f"coordinates dropped.")
        pts = pts[finite]
    _check_coordinates(path, pts)
    return Component(pts, np.zeros((0, 3), np.int32), 0.0)


# ----------------------------------------------------------------------------- headers

#: Bytes of a PLY scalar type.
_PLY_TYPES = {"char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2, "int16": 2,
              "uint16": 2, "int": 4, "uint": 4, "int32": 4, "uint32": 4, "float": 4, "float32": 4,
              "double": 8, "float64": 8}
_PLY_FLOATS = {"float", "float32", "double", "float64"}
_PLY_NUMPY = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}
_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_\-]*")
#: Longest header pcsel reads looking for its end.
_MAX_HEADER = 1 << 16
#: Largest element count pcsel reads (int32 indices, as Open3D's readers).
_MAX_COUNT = 2**31 - 1


def check_surface_header(path: Path) -> None:
    """Refuse a mesh/cloud file whose header counts cannot fit in the file.

    PLY, PCD and OFF headers state how many vertices (points, faces) follow
    and a reader allocates that many before reading; a binary STL states its
    triangle count. Each count is checked against the bytes that follow
    (at least 2 bytes per ASCII value), so a truncated file or a header
    claiming 10^12 vertices is one :class:`InputError`, never an allocation.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    size = path.stat().st_size
    with open(path, "rb") as fh:
        head = fh.read(_MAX_HEADER)
    if suffix == ".ply":
        _check_ply(path, head, size)
    elif suffix == ".pcd":
        _check_pcd(path, head, size)
    elif suffix == ".off":
        _check_off(path, head, size)
    elif suffix == ".stl":
        _check_stl(path, head, size)


def _header_fail(path: Path, what: str) -> InputError:
    return InputError(f"{path}: {what}")


def _check_counts(path: Path, kind: str, counts: dict, need: int, have: int) -> None:
    for name, n in counts.items():
        if n > _MAX_COUNT:
            raise _header_fail(path, f"{kind} header claims {n} {name!r} elements, more than "
                                     f"{_MAX_COUNT} (pcsel's limit): corrupt or hostile file.")
    if need > have:
        claim = ", ".join(f"{n} {k!r} elements" for k, n in counts.items())
        raise _header_fail(path, f"{kind} header claims {claim}, which needs at least {need} bytes, "
                                 f"but only {have} follow the header: truncated or corrupt file.")


def _check_ply(path: Path, head: bytes, size: int):
    """Parse and check a PLY header; returns ``(format, elements, body offset)``.

    ``elements`` is a list of ``(name, count, props)`` with ``props`` a list of
    ``(name, type)`` where ``type`` is a scalar type or ``("list", count type, item type)``.
    """
    if not head.startswith(b"ply"):
        raise _header_fail(path, "not a PLY file (it does not start with 'ply').")
    end = head.find(b"end_header")
    if end < 0:
        raise _header_fail(path, "PLY header has no end_header line in its first 64 KiB "
                                 "(truncated or not a PLY file).")
    nl = head.find(b"\n", end)
    body = size if nl < 0 else nl + 1
    fmt = None
    elements: list = []
    for raw in head[:end].decode("latin-1").splitlines()[1:]:
        tok = raw.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format":
            fmt = tok[1] if len(tok) > 1 else ""
        elif tok[0] == "element":
            if len(tok) != 3 or not tok[2].isdigit() or not _NAME.fullmatch(tok[1]):
                raise _header_fail(path, f"bad PLY element line {raw.strip()!r}.")
            elements.append((tok[1], int(tok[2]), []))
        elif tok[0] == "property":
            if not elements:
                raise _header_fail(path, "PLY property before any element.")
            if len(tok) == 5 and tok[1] == "list" and tok[2] in _PLY_TYPES and tok[3] in _PLY_TYPES \
                    and _NAME.fullmatch(tok[4]) and tok[2] not in _PLY_FLOATS:
                elements[-1][2].append((tok[4], ("list", tok[2], tok[3])))
            elif len(tok) == 3 and tok[1] in _PLY_TYPES and _NAME.fullmatch(tok[2]):
                elements[-1][2].append((tok[2], tok[1]))
            else:
                raise _header_fail(path, f"bad PLY property line {raw.strip()!r}.")
        else:
            raise _header_fail(path, f"unknown PLY header line {raw.strip()!r}.")
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise _header_fail(path, f"PLY format must be ascii or binary_little/big_endian, got {fmt!r}.")
    vertex = [e for e in elements if e[0] == "vertex"]
    if not vertex:
        raise _header_fail(path, "PLY header declares no vertex element.")
    names = [n for n, t in vertex[0][2] if not isinstance(t, tuple)]
    if not {"x", "y", "z"} <= set(names):
        raise _header_fail(path, f"the PLY vertex element needs properties x, y, z; it has {names}.")
    need = 0
    for _, n, props in elements:
        if fmt == "ascii":
            need += n * 2 * len(props)
        else:
            need += n * sum(_PLY_TYPES[t[1]] if isinstance(t, tuple) else _PLY_TYPES[t] for _, t in props)
    _check_counts(path, "PLY", {e[0]: e[1] for e in elements}, need, size - body)
    return fmt, elements, body


# ----------------------------------------------------------------------------- mesh readers
# PLY, OFF, OBJ and STL are parsed by trimesh (imported on first use): pure numpy, so a
# malformed file is an exception -- never the segfaults Open3D's readers had on the files in
# tests/fuzz/crashers -- and a binary PLY is read in one pass (137k faces: 3 ms, where the
# per-face loop it replaces took 2.0 s on the same machine; importing trimesh takes ~0.5 s once).
# pcsel keeps what the file says: vertices in file order as float64 (duplicates kept; STL,
# which has no shared vertices, is joined on equal positions), polygons fan-triangulated in
# file order -- (p0 p1 p2), (p0 p2 p3), ... -- and every face index checked in _mesh_components.
# trimesh is given a canonical PLY header (so none of its texture, colour or edge handling
# applies), an OFF file's body as an ASCII PLY body (its OFF reader mis-reads files with
# comments) and an OBJ file's v and f lines only.

def _read_mesh(path: Path, suffix: str, notes: list | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(vertices (N, 3) float64, triangles (M, 3) int64)`` of a mesh file, or one InputError.

    Faces with fewer than 3 vertices are dropped; ``notes`` gets a line saying how many.
    """
    short: list = []
    token = _SHORT_FACES.set(short)
    try:
        got = _read_mesh_file(path, suffix)
    finally:
        _SHORT_FACES.reset(token)
    if sum(short) and notes is not None:
        n = sum(short)
        notes.append(f"{path}: {n} face{'s' if n > 1 else ''} with fewer than 3 vertices dropped "
                     f"(a face needs 3 or more).")
    return got


#: Faces with fewer than 3 vertices that the mesh being read dropped (counted by :func:`_fan`).
_SHORT_FACES: contextvars.ContextVar = contextvars.ContextVar("pcsel_short_faces", default=None)


def _count_short(n: int) -> None:
    got = _SHORT_FACES.get()
    if got is not None and n:
        got.append(int(n))


def _read_mesh_file(path: Path, suffix: str) -> tuple[np.ndarray, np.ndarray]:
    reader = {".ply": _read_ply, ".off": _read_off, ".obj": _read_obj, ".stl": _read_stl,
              ".vtp": _read_vtk, ".vtk": _read_vtk, ".vtu": _read_vtk}[suffix]
    _quiet_trimesh()
    try:
        with np.errstate(all="ignore"):  # casts of a malformed file's values: errors below, not warnings
            verts, tris = reader(path, path.read_bytes())
    except (InputError, OSError):
        raise
    except MemoryError:
        raise InputError(f"{path}: out of memory reading this {suffix} file.") from None
    except Exception as exc:  # trimesh's (and numpy's) errors on a malformed file
        raise InputError(f"{path}: cannot read this {suffix} file ({_one_line(exc)}).") from None
    verts = np.asarray(verts, dtype=np.float64)
    if verts.ndim != 2 or verts.shape[1] != 3:
        raise InputError(f"{path}: {suffix} vertices are not x, y, z triples (shape {verts.shape}).")
    tris = np.asarray(tris).reshape(-1, 3)
    if tris.dtype.kind not in "iu":
        raise InputError(f"{path}: {suffix} face indices are not integers.")
    return verts, tris.astype(np.int64)


def _quiet_trimesh() -> None:
    """trimesh logs what it skips in a malformed file (with a traceback) and has no handler, so
    Python would print that on stderr: give its logger a NullHandler, as libraries do."""
    import logging

    log = logging.getLogger("trimesh")
    if not any(isinstance(h, logging.NullHandler) for h in log.handlers):
        log.addHandler(logging.NullHandler())


def _truncated(path: Path, what: str) -> InputError:
    return InputError(f"{path}: {what}: truncated or corrupt file.")


def _fan(flat: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Fan-triangulate polygons given as their concatenated vertex indices and sizes.

    Polygon ``p`` gives ``(p0, p1, p2), (p0, p2, p3), ...`` in file order; polygons with
    fewer than 3 vertices are skipped.
    """
    counts = np.asarray(counts, dtype=np.int64)
    starts = np.cumsum(counts) - counts
    keep = counts >= 3
    _count_short(counts.shape[0] - int(keep.sum()))
    starts, ntri = starts[keep], counts[keep] - 2
    total = int(ntri.sum())
    if total == 0:
        return np.zeros((0, 3), np.int64)
    first = np.repeat(starts, ntri)
    j = np.arange(total) - np.repeat(np.cumsum(ntri) - ntri, ntri)
    return np.stack([flat[first], flat[first + j + 1], flat[first + j + 2]], axis=1).astype(np.int64)


def _polygons(path: Path, lists, count: int) -> np.ndarray:
    """Triangles of ``count`` polygons as trimesh's PLY reader gives them: a ``(count, k)``
    array (every list of one length) or an object array of index arrays (ragged)."""
    arr = np.asarray(lists)
    if arr.dtype != object:
        if arr.ndim == 2 and arr.shape[0] != count:
            raise _truncated(path, f"{count} faces declared, {arr.shape[0]} read")
        if arr.size == 0:
            _count_short(count)  # every face is an empty list
            return np.zeros((0, 3), np.int64)
        arr = arr.reshape(count, -1)  # one face, or lists of one index, come squeezed
        if arr.shape[1] == 3:
            return arr.astype(np.int64)
        return _fan(arr.reshape(-1), np.full(count, arr.shape[1]))
    arr = arr.reshape(-1)
    if arr.shape[0] != count:
        raise _truncated(path, f"{count} faces declared, {arr.shape[0]} read")
    items = [np.asarray(p).reshape(-1) for p in arr]
    counts = np.fromiter(map(len, items), np.int64, count)
    flat = np.concatenate(items) if count else np.zeros(0, np.int64)
    if flat.dtype.kind not in "iu":
        raise InputError(f"{path}: face indices are not integers.")
    return _fan(flat, counts)


def _column(path: Path, values, count: int, what: str) -> np.ndarray:
    arr = np.asarray(values)
    if arr.dtype == object or arr.size != count:
        raise _truncated(path, f"{count} {what} values declared, {arr.size} read")
    return arr.reshape(count).astype(np.float64)


# ----------------------------------------------------------------------------- PLY

def _read_ply(path: Path, data: bytes) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (first ``vertex`` element) and fan-triangulated faces (first list of the last
    ``face`` element); no faces (or none with 3+ vertices) makes a point cloud. ASCII bodies
    have one element per line (as every writer makes them)."""
    from trimesh.exchange.ply import load_ply

    fmt, elements, body = _check_ply(path, data[:_MAX_HEADER], len(data))
    vi = next(i for i, e in enumerate(elements) if e[0] == "vertex")
    fi = max((i for i, (name, _, props) in enumerate(elements)
              if name == "face" and any(isinstance(t, tuple) for _, t in props)), default=None)
    # Canonical header: the vertex x, y, z and the face list keep trimesh's names, every other
    # element and property is renamed (trimesh reads them but makes no colours, normals,
    # textures or edges of them); ASCII values are read as float64 / int64 (as written).
    lines = ["ply", f"format {fmt} 1.0"]
    lists = []  # canonical names of list properties, to check trimesh's equal-length reading
    for i, (name, count, props) in enumerate(elements):
        lines.append(f"element {'vertex' if i == vi else 'face' if i == fi else f'e{i}'} {count}")
        named: set = set()
        for j, (pn, t) in enumerate(props):
            if isinstance(t, tuple):
                keep = i == fi and "vertex_indices" not in named
                pn = "vertex_indices" if keep else f"p{j}"
                item = ("double" if t[2] in _PLY_FLOATS else "int64") if fmt == "ascii" else t[2]
                lines.append(f"property list {t[1]} {item} {pn}")
                lists.append(("vertex" if i == vi else "face" if i == fi else f"e{i}", pn))
            else:
                pn = pn if i == vi and pn in ("x", "y", "z") and pn not in named else f"p{j}"
                lines.append(f"property {'double' if fmt == 'ascii' else t} {pn}")
            named.add(pn)
    lines.append("end_header")
    head = ("\n".join(lines) + "\n").encode("ascii")
    try:
        kwargs = load_ply(io.BytesIO(head + memoryview(data)[body:]), fix_texture=False, skip_materials=True)
        raw = kwargs["metadata"]["_ply_raw"]
        if fmt != "ascii" and not all(_equal_lists(raw, e, pn) for e, pn in lists):
            raise ValueError("lists of different lengths")
    except Exception:
        if fmt == "ascii":
            raise
        # trimesh reads binary lists as if all had the length of the first one, and wants
        # the file to end where the data does
        return _read_ply_binary(path, data, fmt, elements, body, vi, fi)
    vcount = elements[vi][1]
    verts = np.zeros((0, 3))
    if vcount:
        vdata = raw.get("vertex", {}).get("data")
        if vdata is None:
            raise _truncated(path, "PLY vertex data could not be read")
        verts = np.stack([_column(path, vdata[c], vcount, f"vertex {c}") for c in "xyz"], axis=1)
    if fi is None or not elements[fi][1]:
        return verts, np.zeros((0, 3), np.int64)
    face = raw["face"]["data"]["vertex_indices"]
    if fmt != "ascii":
        face = face["f1"]
    return verts, _polygons(path, face, elements[fi][1])


def _equal_lists(raw: dict, element: str, prop: str) -> bool:
    """Every list of a binary element has the length trimesh assumed (the first row's)."""
    data = raw.get(element, {}).get("data")
    if data is None or not len(data):
        return True
    lst = data[prop]
    return bool((lst["f0"] == lst["f1"].shape[1]).all())


#: struct codes of the integer types a PLY list length may have
_STRUCT = {"i1": "b", "u1": "B", "i2": "h", "u2": "H", "i4": "i", "u4": "I"}


def _read_ply_binary(path: Path, data: bytes, fmt: str, elements: list, pos: int,
                     vi: int, fi: int | None) -> tuple[np.ndarray, np.ndarray]:
    """Binary PLY that trimesh cannot read: lists of different lengths (mixed triangles and
    quads) or bytes after the data. One pass over the rows of each element with lists finds
    where every value is (each length bounds-checked), then numpy gathers the values."""
    endian = "<" if fmt == "binary_little_endian" else ">"
    size = len(data)
    buf = np.frombuffer(data, np.uint8)
    verts, tris = np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    for i, (name, count, props) in enumerate(elements):
        if not any(isinstance(t, tuple) for _, t in props):
            dt = np.dtype([(f"p{j}", endian + _PLY_NUMPY[t]) for j, (_, t) in enumerate(props)])
            if pos + count * dt.itemsize > size:
                raise _truncated(path, f"PLY {name} data ends early")
            if i == vi:
                rec = np.frombuffer(data, dt, count, pos)
                cols = {pn: rec[f"p{j}"] for j, (pn, _) in enumerate(props)}
                verts = np.stack([cols[c].astype(np.float64) for c in "xyz"], axis=1)
            pos += count * dt.itemsize
            continue
        # per row and property: its offset (and for lists, the length)
        steps = []
        for pn, t in props:
            if isinstance(t, tuple):
                ct = struct.Struct(endian + _STRUCT[_PLY_NUMPY[t[1]]])
                steps.append((ct, _PLY_TYPES[t[1]], _PLY_TYPES[t[2]]))
            else:
                steps.append((None, _PLY_TYPES[t], 0))
        offsets = [[] for _ in props]
        lengths = [[] for _ in props]
        for _ in range(count):
            for j, (st, a, b) in enumerate(steps):
                if st is None:
                    offsets[j].append(pos)
                    pos += a
                    continue
                if pos + a > size:
                    raise _truncated(path, f"PLY {name} data ends early")
                k = st.unpack_from(data, pos)[0]
                pos += a
                if k < 0 or pos + k * b > size:
                    raise _truncated(path, f"PLY {name} list ends early")
                offsets[j].append(pos)
                lengths[j].append(k)
                pos += k * b
        if pos > size:
            raise _truncated(path, f"PLY {name} data ends early")

        def gather(j: int, n: np.ndarray | None = None) -> np.ndarray:
            t = props[j][1]
            dt = np.dtype(endian + _PLY_NUMPY[t[2] if isinstance(t, tuple) else t])
            start = np.asarray(offsets[j], np.int64)
            if n is not None:  # list items: each row's start + item number * item size
                start = np.repeat(start, n) + (np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)) * dt.itemsize
            return buf[start[:, None] + np.arange(dt.itemsize)].view(dt).reshape(-1)

        if i == vi:
            names = [pn for pn, _ in props]
            verts = np.stack([gather(names.index(c)).astype(np.float64) for c in "xyz"], axis=1)
        if i == fi:
            j = next(j for j, (_, t) in enumerate(props) if isinstance(t, tuple))
            n = np.asarray(lengths[j], np.int64)
            tris = _fan(gather(j, n).astype(np.int64), n)
    return verts, tris


# ----------------------------------------------------------------------------- OFF, OBJ, STL

_COMMENT = re.compile(rb"#[^\r\n]*")


def _read_off(path: Path, data: bytes) -> tuple[np.ndarray, np.ndarray]:
    """OFF (and COFF, NOFF, STOFF, ...): line-based like the format -- a vertex line's first
    three values, a face line's count and indices (colours after them ignored); comments and
    blank lines skipped.

    The body (vertex lines, then face lines) is read by trimesh's ASCII PLY parser, which
    gives the polygons as written; trimesh's OFF reader mis-reads files with comments and
    reorders the triangles of quads.
    """
    from trimesh.exchange.ply import load_ply

    lines = [ln for ln in _COMMENT.sub(b"", data).splitlines() if ln.strip()]
    head = lines[0].split() if lines else [b""]
    kw = head[0].decode("latin-1")
    if not kw.endswith("OFF") or kw.startswith("4"):
        raise InputError(f"{path}: not a 3-D OFF file (it does not start with OFF, COFF, NOFF, ...).")
    counts, first = (head[1:], 1) if len(head) > 1 else ((lines[1].split() if len(lines) > 1 else []), 2)
    try:
        nv, nf = int(counts[0]), int(counts[1])
    except (IndexError, ValueError):
        raise InputError(f"{path}: OFF header needs vertex and face counts after '{kw}'.") from None
    if nv < 0 or nf < 0 or first + nv + nf > len(lines):
        raise _truncated(path, f"OFF header claims {nv} vertices and {nf} faces, the file has "
                               f"{max(len(lines) - first, 0)} data lines")
    head = (f"ply\nformat ascii 1.0\nelement vertex {nv}\nproperty double x\nproperty double y\n"
            f"property double z\nelement face {nf}\nproperty list int int64 vertex_indices\n"
            f"end_header\n").encode("ascii")
    raw = load_ply(io.BytesIO(head + b"\n".join(lines[first:first + nv + nf])),
                   fix_texture=False, skip_materials=True)["metadata"]["_ply_raw"]
    if not nv:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    verts = np.stack([_column(path, raw["vertex"]["data"][c], nv, "OFF vertex") for c in "xyz"], axis=1)
    if not nf:
        return verts, np.zeros((0, 3), np.int64)
    return verts, _polygons(path, raw["face"]["data"]["vertex_indices"], nf)


_OBJ_KEEP = re.compile(rb"^[ \t]*([vf][ \t][^\r\n]*)", re.MULTILINE)
_OBJ_TAB = re.compile(rb"^([vf])[ \t]+", re.MULTILINE)
_OBJ_REFS = re.compile(rb"/\S*")


def _read_obj(path: Path, data: bytes) -> tuple[np.ndarray, np.ndarray]:
    """Every ``v`` line in file order (x, y, z; colours ignored) and the ``f`` faces on them.

    trimesh is given only the ``v`` and ``f`` lines, without comments and without the
    ``/vt/vn`` part of face corners: it then neither splits vertices by texture or normal,
    nor drops unreferenced ones, nor regroups faces by material. Faces of one size are
    fan-triangulated here; a file mixing sizes is triangulated by trimesh (quads as
    (p0 p1 p2), (p2 p3 p0)). Negative (relative) indices count from the last vertex of the file.
    """
    from trimesh.exchange.obj import load_obj

    data = _COMMENT.sub(b"", data.replace(b"\\\r\n", b"").replace(b"\\\n", b""))
    text = _OBJ_REFS.sub(b"", b"\n" + b"\n".join(_OBJ_KEEP.findall(data)) + b"\n")
    if b"\t" in text:
        text = _OBJ_TAB.sub(rb"\1 ", text)  # trimesh finds lines by "v " and "f "
    _count_short(sum(1 for ln in text.split(b"\n") if ln[:2] == b"f " and len(ln.split()) < 4))  # trimesh drops them
    try:
        got = load_obj(io.StringIO(text.decode("latin-1")), skip_materials=True, maintain_order=True,
                       group_material=False)
    except IndexError as exc:  # trimesh indexes the vertices with the faces (0-based)
        raise InputError(f"{path}: an OBJ face refers to a vertex the file does not have "
                         f"({_one_line(exc)}).") from None
    # one mesh: its keyword arguments (trimesh < 4.5) or a scene of it; no faces: a cloud
    meshes = list(got["geometry"].values()) if "geometry" in got else [got] if "faces" in got else []
    if not meshes:
        v = got.get("vertices")
        return np.zeros((0, 3)) if v is None else np.asarray(v), np.zeros((0, 3), np.int64)
    if len(meshes) != 1:
        raise InputError(f"{path}: OBJ faces were read as {len(meshes)} meshes, expected one.")
    verts, faces = np.asarray(meshes[0]["vertices"]), np.asarray(meshes[0]["faces"])
    if faces.ndim == 2 and faces.shape[1] < 3:  # counted above
        faces = np.zeros((0, 3), np.int64)
    elif faces.ndim == 2 and faces.shape[1] != 3:
        faces = _fan(faces.reshape(-1), np.full(faces.shape[0], faces.shape[1]))
    return verts, faces


def _read_stl(path: Path, data: bytes) -> tuple[np.ndarray, np.ndarray]:
    """Binary or ASCII STL, every solid; the corners of the facets are joined where their
    positions are equal (-0.0 = 0.0), numbered in order of first appearance."""
    from trimesh.exchange.stl import load_stl_ascii, load_stl_binary

    n = int.from_bytes(data[80:84], "little") if len(data) >= 84 else -1
    if len(data) == 84 + 50 * n:
        got = load_stl_binary(io.BytesIO(data))
    else:
        got = load_stl_ascii(io.StringIO(data.decode("latin-1")))
    solids = list(got["geometry"].values()) if "geometry" in got else [got]
    corners = [np.asarray(s["vertices"], np.float64).reshape(-1, 3) for s in solids if "vertices" in s]
    if not corners:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    corners = np.concatenate(corners)
    # equal positions: equal bits once -0.0 and the NaNs are made one value each
    key = np.ascontiguousarray(np.where(np.isnan(corners), np.nan, corners + 0.0)).view(np.uint64)
    order = np.lexsort(key.T[::-1])  # stable: equal positions by corner number
    new = np.ones(order.shape[0], bool)
    new[1:] = (key[order[1:]] != key[order[:-1]]).any(axis=1)
    first = order[new]  # each position's first corner
    rank = np.empty(first.shape[0], np.int64)
    rank[np.argsort(first)] = np.arange(first.shape[0])  # positions numbered by first corner
    index = np.empty(order.shape[0], np.int64)
    index[order] = rank[np.cumsum(new) - 1]
    return corners[np.sort(first)], index.reshape(-1, 3)


_PCD_TYPES = {("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4", ("I", 8): "i8", ("U", 1): "u1", ("U", 2): "u2",
              ("U", 4): "u4", ("U", 8): "u8", ("F", 4): "f4", ("F", 8): "f8"}


def _read_pcd(path: Path):
    """Points of a PCD file (ascii or binary; None for binary_compressed, left to Open3D)."""
    data = path.read_bytes()
    mode, fields, n, dt, pos = _check_pcd(path, data[:_MAX_HEADER], len(data))
    names = list(dt.names)
    if n == 0:
        raise InputError(f"{path}: the PCD file has no points (POINTS 0).")
    if mode == "binary_compressed":
        return None
    if mode == "binary":
        rec = np.frombuffer(data, dt, n, pos)
    else:
        tokens = data[pos:].split()
        per = sum(dt[f].shape[0] if dt[f].shape else 1 for f in names)
        if len(tokens) < n * per:
            raise _truncated(path, f"PCD header claims {n} points of {per} values, the data has {len(tokens)} values")
        try:
            flat = np.array(tokens[:n * per], dtype=np.float64).reshape(n, per)
        except ValueError:
            raise InputError(f"{path}: PCD ascii data holds a value that is not a number.") from None
        col, rec = 0, {}
        for f in names:
            k = dt[f].shape[0] if dt[f].shape else 1
            rec[f] = flat[:, col]
            col += k
    return np.stack([np.asarray(rec[c], dtype=np.float64).reshape(n, -1)[:, 0] for c in "xyz"], axis=1)


def _check_pcd(path: Path, head: bytes, size: int):
    """Parse and check a PCD header; returns ``(mode, fields, points, record dtype, body offset)``."""
    fields: dict = {}
    pos = 0
    for line in head.split(b"\n"):
        pos += len(line) + 1
        tok = line.decode("latin-1").split()
        if not tok or tok[0].startswith("#"):
            continue
        key = tok[0].upper()
        if key not in ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA"):
            raise _header_fail(path, f"unknown PCD header line {line[:60]!r} (not a PCD file?).")
        fields[key] = tok[1:]
        if key == "DATA":
            break
    else:
        raise _header_fail(path, "PCD header has no DATA line (truncated or not a PCD file).")
    names = fields.get("FIELDS", [])
    try:
        sizes = [int(v) for v in fields.get("SIZE", [])]
        counts = [int(v) for v in fields.get("COUNT", ["1"] * len(names))]
        width, height = int(fields["WIDTH"][0]), int(fields.get("HEIGHT", ["1"])[0])
        n = int(fields.get("POINTS", [str(width * height)])[0])
    except (ValueError, IndexError, KeyError):
        raise _header_fail(path, "PCD header needs integer SIZE, COUNT, WIDTH, HEIGHT and POINTS.") from None
    types = fields.get("TYPE", [])
    if not (len(names) == len(sizes) == len(types) == len(counts)) or not names:
        raise _header_fail(path, "PCD header: FIELDS, SIZE, TYPE and COUNT must list the same fields.")
    if not {"x", "y", "z"} <= set(names) or len(set(names)) != len(names) or \
            not all(_NAME.fullmatch(f) for f in names):
        raise _header_fail(path, f"PCD FIELDS must be distinct names including x y z, got {names}.")
    if any((t, sz) not in _PCD_TYPES for t, sz in zip(types, sizes)) or min(counts) < 1 or max(counts) > 4096:
        raise _header_fail(path, "PCD TYPE/SIZE must be I/U with 1, 2, 4, 8 or F with 4, 8, and COUNT 1..4096.")
    if n < 0 or width < 0 or height < 0 or n != width * height:
        raise _header_fail(path, f"PCD POINTS {n} must equal WIDTH x HEIGHT ({width} x {height}).")
    dt = np.dtype([(f, "<" + _PCD_TYPES[(t, sz)], (c,)) if c > 1 else (f, "<" + _PCD_TYPES[(t, sz)])
                   for f, t, sz, c in zip(names, types, sizes, counts)])
    mode = (fields["DATA"] or [""])[0].lower()
    if mode == "ascii":
        need = n * 2 * sum(counts)
    elif mode == "binary":
        need = n * dt.itemsize
    elif mode == "binary_compressed":
        need = 8  # two uint32 sizes; Open3D checks the rest against them
    else:
        raise _header_fail(path, f"PCD DATA must be ascii, binary or binary_compressed, got {mode!r}.")
    _check_counts(path, "PCD", {"point": n}, need, size - min(pos, size))
    return mode, names, n, dt, min(pos, size)


def _check_off(path: Path, head: bytes, size: int) -> None:
    text = head.decode("latin-1")
    tokens: list[str] = []
    for line in text.splitlines():
        tokens += line.split("#", 1)[0].split()
        if len(tokens) >= 4:
            break
    if not tokens or not tokens[0].endswith("OFF"):
        raise _header_fail(path, "not an OFF file (it does not start with 'OFF').")
    try:
        nv, nf = int(tokens[1]), int(tokens[2])
    except (ValueError, IndexError):
        raise _header_fail(path, "OFF header needs vertex and face counts after 'OFF'.") from None
    if nv < 0 or nf < 0:
        raise _header_fail(path, f"OFF header has negative counts ({nv} vertices, {nf} faces).")
    _check_counts(path, "OFF", {"vertex": nv, "face": nf}, nv * 6 + nf * 8, size)


def _check_stl(path: Path, head: bytes, size: int) -> None:
    if size >= 84:
        n = int.from_bytes(head[80:84], "little")
        if size == 84 + 50 * n:
            return  # a consistent binary STL
    if head.lstrip().lower().startswith(b"solid"):
        return  # ASCII STL (read line by line)
    if size < 84:
        raise _header_fail(path, f"not an STL file ({size} bytes: neither ASCII 'solid' nor a binary header).")
    n = int.from_bytes(head[80:84], "little")
    raise _header_fail(path, f"binary STL header claims {n} triangles ({84 + 50 * n} bytes) but the file "
                             f"has {size}: truncated or corrupt file.")


# ----------------------------------------------------------------------------- VTK meshes
# .vtp (XML PolyData), .vtu (XML UnstructuredGrid) and legacy .vtk (POLYDATA or
# UNSTRUCTURED_GRID), read by VTK's own readers. pcsel checks the header's counts first (a
# NumberOfPoints or POINTS of 10^12 is refused before anything is allocated; VTK's XML readers
# abort the process with std::bad_alloc on such files), then -- on Linux -- runs the reader in
# a forked child process: counts that only the data states (a cell offsets array ending at
# 10^11) make VTK abort too, and a child that dies is one InputError line here, never a crash of
# the run. Polygons and strips are triangulated by vtkTriangleFilter, an unstructured grid's
# surface is extracted by vtkGeometryFilter (points kept in file order, cells in cell order, so
# a triangle grid reads exactly like the same mesh as .vtp or .ply). Points of a file without
# polygons make a point cloud.

VTK_MESH_SUFFIXES = (".vtp", ".vtk", ".vtu")

_VTK_XML_TYPE = {".vtp": "PolyData", ".vtu": "UnstructuredGrid"}
_VTK_PIECE = re.compile(rb"<Piece\b([^>]*)>")
_VTK_ATTR = re.compile(rb"""([A-Za-z_][\w.-]*)\s*=\s*(?:"([^"]*)"|'([^']*)')""")
_VTK_LEGACY_COUNT = re.compile(rb"^[ \t]*(POINTS|VERTICES|LINES|POLYGONS|TRIANGLE_STRIPS|CELLS|CELL_TYPES)"
                               rb"[ \t]+(\d+)(?:[ \t]+(\w+))?", re.MULTILINE)
#: the keywords that start the next section of a legacy file (OFFSETS / CONNECTIVITY are inside one)
_VTK_LEGACY_NEXT = re.compile(rb"^[ \t]*(?:POINTS|VERTICES|LINES|POLYGONS|TRIANGLE_STRIPS|CELLS|CELL_TYPES|"
                              rb"POINT_DATA|CELL_DATA|FIELD|METADATA|DATASET)\b", re.MULTILINE)
_VTK_NUMBER = re.compile(rb"(?<!\S)[-+]?(?:\d|\.\d|nan|inf)\S*", re.IGNORECASE)
_VTK_CELL_KEYS = {"VERTICES": "verts", "LINES": "lines", "POLYGONS": "polys", "TRIANGLE_STRIPS": "strips",
                  "CELLS": "cells"}
_VTK_VALUE_BYTES = {"bit": 1, "char": 1, "unsigned_char": 1, "short": 2, "unsigned_short": 2, "int": 4,
                    "unsigned_int": 4, "long": 4, "unsigned_long": 4, "vtktypeint64": 8, "vtktypeuint64": 8,
                    "float": 4, "double": 8}


def _vtk_attrs(text: bytes) -> dict:
    return {m.group(1).decode("latin-1"): (m.group(2) if m.group(2) is not None else m.group(3)).decode("latin-1")
            for m in _VTK_ATTR.finditer(text)}


def _vtk_count(path: Path, text: str, what: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise _header_fail(path, f"VTK header: {what} must be an integer, got {text[:40]!r}.") from None
    if n < 0 or n > _MAX_COUNT:
        raise _header_fail(path, f"VTK header claims {n} {what}, outside 0..{_MAX_COUNT} (pcsel's limit): "
                                 f"corrupt or hostile file.")
    return n


def _check_vtk_header(path: Path, data: bytes) -> tuple[str, dict]:
    """The dataset kind (``"polydata"`` or ``"grid"``) and the counts the header declares
    (``points``, and ``verts lines polys strips`` or ``cells``), each checked against the file
    size (uncompressed data) or the memory limit (compressed XML data) before VTK reads it."""
    suffix = path.suffix.lower()
    size = len(data)
    if suffix in _VTK_XML_TYPE:
        head = data[:_MAX_HEADER]
        start = head.find(b"<VTKFile")
        if start < 0:
            raise _header_fail(path, "not a VTK XML file (no <VTKFile> element in its first 64 KiB).")
        end = head.find(b">", start)
        attrs = _vtk_attrs(head[start:end if end > 0 else len(head)])
        want = _VTK_XML_TYPE[suffix]
        if attrs.get("type") != want:
            raise _header_fail(path, f"a {suffix} file must hold VTK {want} data; its VTKFile type is "
                                     f"{attrs.get('type')!r}.")
        xml = data[:data.find(b"<AppendedData")] if b"<AppendedData" in data else data
        counts = {"points": 0, **({k: 0 for k in ("verts", "lines", "polys", "strips")} if suffix == ".vtp"
                                  else {"cells": 0})}
        names = {"points": "NumberOfPoints", "verts": "NumberOfVerts", "lines": "NumberOfLines",
                 "polys": "NumberOfPolys", "strips": "NumberOfStrips", "cells": "NumberOfCells"}
        pieces = _VTK_PIECE.findall(xml)
        if not pieces:
            raise _header_fail(path, f"VTK {want} file without a <Piece> (truncated or not a {suffix} file).")
        for piece in pieces:
            pa = _vtk_attrs(piece)
            for key, name in names.items():
                if key in counts:
                    counts[key] += _vtk_count(path, pa.get(name, "0"), name)
        for key in counts:
            if counts[key] > _MAX_COUNT:
                raise _header_fail(path, f"VTK header claims {counts[key]} {names[key]} in all, more than "
                                         f"{_MAX_COUNT} (pcsel's limit): corrupt or hostile file.")
        for m in re.finditer(rb"NumberOfComponents\s*=\s*[\"']([^\"']*)[\"']", xml):
            if _vtk_count(path, m.group(1).decode("latin-1"), "NumberOfComponents") > 4096:
                raise _header_fail(path, f"VTK header: a DataArray with {m.group(1).decode('latin-1')} components "
                                         f"(pcsel reads at most 4096): corrupt or hostile file.")
        cells = sum(v for k, v in counts.items() if k != "points")
        if "compressor" in attrs:  # compressed data may be far smaller than what it holds
            need = counts["points"] * 3 * 8 + cells * 4 * 8
            limit = memory_limit()
            if need > limit:
                raise _header_fail(path, f"VTK header claims {counts['points']} points and {cells} cells, about "
                                         f"{format_bytes(need)} to read, over {MEMORY_FRACTION:.0%} of the available "
                                         f"memory ({format_bytes(limit)}).")
        else:  # at least a byte per coordinate and per cell
            _check_counts(path, "VTK", {"point": counts["points"], "cell": cells}, counts["points"] * 3 + cells,
                          size)
        return ("polydata" if suffix == ".vtp" else "grid"), counts
    # legacy: "# vtk DataFile Version x.y", a title line, ASCII | BINARY, DATASET <type>
    lines = data[:_MAX_HEADER].split(b"\n", 4)
    if not lines[0].lstrip().lower().startswith(b"# vtk datafile version"):
        raise _header_fail(path, "not a legacy VTK file (it does not start with '# vtk DataFile Version').")
    if len(lines) < 4:
        raise _header_fail(path, "legacy VTK header ends early (truncated file).")
    fmt = lines[2].strip().upper()
    if fmt not in (b"ASCII", b"BINARY"):
        raise _header_fail(path, f"legacy VTK header: the third line must be ASCII or BINARY, got "
                                 f"{lines[2].strip()[:40]!r}.")
    dataset = lines[3].split()
    if len(dataset) != 2 or dataset[0].upper() != b"DATASET":
        raise _header_fail(path, f"legacy VTK header: the fourth line must be 'DATASET <type>', got "
                                 f"{lines[3].strip()[:60]!r}.")
    kind = dataset[1].upper().decode("latin-1")
    if kind not in ("POLYDATA", "UNSTRUCTURED_GRID"):
        raise _header_fail(path, f"the file holds a VTK {kind} dataset; pcsel reads POLYDATA and "
                                 f"UNSTRUCTURED_GRID .vtk files (volumes: .vti).")
    ascii_ = fmt == b"ASCII"
    version = re.search(rb"version\s+(\d+)", lines[0], re.IGNORECASE)
    offsets = version is not None and int(version.group(1)) >= 5  # 5.x: cells + 1 offsets, then connectivity
    counts = {"points": 0, **({k: 0 for k in ("verts", "lines", "polys", "strips")} if kind == "POLYDATA"
                              else {"cells": 0})}
    need = 0
    sections = []  # (keyword, values that must follow, where they start)
    for m in _VTK_LEGACY_COUNT.finditer(data):
        key, n = m.group(1).decode("latin-1"), _vtk_count(path, m.group(2).decode("latin-1"), m.group(1).decode())
        second = (m.group(3) or b"").decode("latin-1")
        if key == "POINTS":
            counts["points"] += n
            need += n * 3 * (2 if ascii_ else _VTK_VALUE_BYTES.get(second.lower(), 4))
            sections.append((key, 3 * n, m.end()))
        elif key == "CELL_TYPES":
            need += n * (2 if ascii_ else 4)
            sections.append((key, n, m.end()))
        elif _VTK_CELL_KEYS[key] in counts:
            ids = _vtk_count(path, second, f"{key} size") if second.isdigit() else 0
            # 4.x: "POLYGONS cells size"; 5.x: "POLYGONS offsets connectivity" (offsets = cells + 1)
            counts[_VTK_CELL_KEYS[key]] += max(n - 1, 0) if offsets else n
            need += ids * (2 if ascii_ else 4)
            sections.append((key, n + ids if offsets else ids, m.end()))
    _check_counts(path, "VTK", {"point": counts["points"]}, need, size)
    if ascii_:  # VTK's ASCII reader fills what is missing with zeros: count the values that are there
        for k, (key, want, start) in enumerate(sections):
            stop = _VTK_LEGACY_NEXT.search(data, start)
            body = data[start:stop.start() if stop else len(data)]
            body = body.split(b"\n", 1)[1] if b"\n" in body else b""  # after the keyword's own line
            have = len(_VTK_NUMBER.findall(body))
            if have < want:
                raise _truncated(path, f"legacy VTK {key} section needs {want} values, {have} follow")
    return kind.lower() if kind == "POLYDATA" else "grid", counts


def _read_vtk(path: Path, data: bytes) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and triangles of a .vtp, .vtu or legacy .vtk file (see the section comment);
    no polygons: the points, and no triangles (a point cloud)."""
    kind, counts = _check_vtk_header(path, data)
    _vtk_modules()  # imported once here, not in every child
    return _vtk_isolated(path, _vtk_arrays, path, kind, counts)


def _vtk_modules():
    from vtkmodules.util import numpy_support
    from vtkmodules.vtkCommonCore import vtkObject
    from vtkmodules.vtkFiltersCore import vtkTriangleFilter
    from vtkmodules.vtkFiltersGeometry import vtkGeometryFilter
    from vtkmodules.vtkIOLegacy import vtkPolyDataReader, vtkUnstructuredGridReader
    from vtkmodules.vtkIOXML import vtkXMLPolyDataReader, vtkXMLUnstructuredGridReader

    vtkObject.GlobalWarningDisplayOff()  # bad files: our one line, not VTK's stderr dump
    return dict(numpy=numpy_support, triangles=vtkTriangleFilter, geometry=vtkGeometryFilter,
                readers={(".vtp", "polydata"): vtkXMLPolyDataReader, (".vtu", "grid"): vtkXMLUnstructuredGridReader,
                         (".vtk", "polydata"): vtkPolyDataReader, (".vtk", "grid"): vtkUnstructuredGridReader})


def _vtk_arrays(path: Path, kind: str, counts: dict) -> tuple[np.ndarray, np.ndarray]:
    """Read with VTK (in the child process on Linux); every failure an InputError."""
    m = _vtk_modules()
    suffix = path.suffix.lower()
    reader = m["readers"][(suffix, kind)]()
    reader.SetFileName(str(path))
    reader.Update()
    if reader.GetErrorCode() != 0:
        raise InputError(f"{path}: cannot read this {suffix} file (VTK error code {reader.GetErrorCode()}: "
                         f"truncated or corrupt file).")
    mesh = reader.GetOutput()
    if mesh is None:
        raise InputError(f"{path}: cannot read this {suffix} file (VTK read no dataset).")
    got = {"points": mesh.GetNumberOfPoints()}
    if kind == "polydata":
        got.update(verts=mesh.GetNumberOfVerts(), lines=mesh.GetNumberOfLines(), polys=mesh.GetNumberOfPolys(),
                   strips=mesh.GetNumberOfStrips())
    else:
        got["cells"] = mesh.GetNumberOfCells()
    if got != counts:
        differ = ", ".join(f"{k} {counts[k]} declared, {got[k]} read" for k in counts if got[k] != counts[k])
        raise _truncated(path, f"VTK {kind} data does not hold what its header says ({differ})")
    to_numpy = m["numpy"].vtk_to_numpy
    points = mesh.GetPoints()
    verts = np.zeros((0, 3)) if points is None or not got["points"] else \
        np.array(to_numpy(points.GetData()), dtype=np.float64).reshape(-1, 3)
    ids = None
    if kind == "grid":  # its surface: 2-D cells as they are, the boundary faces of 3-D cells
        geo = m["geometry"]()
        geo.SetInputData(mesh)
        geo.PassThroughPointIdsOn()
        geo.Update()
        mesh = geo.GetOutput()
        arr = mesh.GetPointData().GetArray("vtkOriginalPointIds")
        if mesh.GetNumberOfPoints():
            if arr is None:
                raise InputError(f"{path}: VTK's surface of the unstructured grid lost its point numbers.")
            ids = np.array(to_numpy(arr), dtype=np.int64)
    if mesh.GetNumberOfPolys() + mesh.GetNumberOfStrips() == 0:
        return verts, np.zeros((0, 3), np.int64)
    tri = m["triangles"]()
    tri.SetInputData(mesh)
    tri.PassVertsOff()
    tri.PassLinesOff()
    tri.Update()
    polys = tri.GetOutput().GetPolys()
    offsets = np.array(to_numpy(polys.GetOffsetsArray()), dtype=np.int64)
    conn = np.array(to_numpy(polys.GetConnectivityArray()), dtype=np.int64)
    if offsets.size and not (np.diff(offsets) == 3).all():
        raise InputError(f"{path}: VTK's triangulation of the polygons left cells that are not triangles.")
    tris = conn.reshape(-1, 3)
    if ids is not None:
        if tris.size and (tris.min() < 0 or tris.max() >= ids.shape[0]):
            raise InputError(f"{path}: a cell refers to a point the unstructured grid does not have.")
        tris = ids[tris]  # the grid's own point numbers (file order)
    return verts, tris


def _vtk_isolated(path: Path, fn, *args):
    """``fn(*args)`` in a forked child on Linux (elsewhere here): a reader that aborts or crashes
    in the child is one InputError naming the file; InputErrors it raises come back as they are."""
    import os
    import sys

    if not sys.platform.startswith("linux") or not hasattr(os, "fork"):
        return fn(*args)
    import pickle
    import signal
    import warnings

    r, w = os.pipe()
    with warnings.catch_warnings():  # Python 3.12+ warns about fork in a threaded process: the
        warnings.simplefilter("ignore", DeprecationWarning)  # child only reads and exits
        pid = os.fork()
    if pid == 0:  # the child: read, send the result, leave without running any exit handler
        code = 0
        try:
            os.close(r)
            import faulthandler

            faulthandler.disable()  # an abort here is reported by the parent, not dumped by the child
            null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(null, 1)
            os.dup2(null, 2)  # VTK's and the C++ runtime's messages
            try:
                out = ("ok", fn(*args))
            except InputError as exc:
                out = ("input", str(exc))
            except MemoryError:
                out = ("input", f"{path}: out of memory reading this {path.suffix} file.")
            except BaseException as exc:  # noqa: BLE001 - VTK's wrappers raise anything on a bad file
                out = ("input", f"{path}: cannot read this {path.suffix} file ({_one_line(exc)}).")
            with os.fdopen(w, "wb") as fh:
                fh.write(pickle.dumps(out, protocol=pickle.HIGHEST_PROTOCOL))
        except BaseException:  # noqa: BLE001
            code = 1
        finally:
            os._exit(code)
    os.close(w)
    try:
        with os.fdopen(r, "rb") as fh:
            payload = fh.read()
        _, status = os.waitpid(pid, 0)
    except BaseException:
        try:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
        except OSError:
            pass
        raise
    if not payload or not os.WIFEXITED(status) or os.WEXITSTATUS(status) != 0:
        if os.WIFSIGNALED(status):
            try:
                why = f"killed by {signal.Signals(os.WTERMSIG(status)).name}"
            except ValueError:
                why = f"killed by signal {os.WTERMSIG(status)}"
        else:
            why = f"exit code {os.WEXITSTATUS(status) if os.WIFEXITED(status) else status}"
        raise InputError(f"{path}: cannot read this {path.suffix} file (VTK's reader failed on it: {why}; "
                         f"corrupt or hostile file, or too large to read).")
    status_kind, value = pickle.loads(payload)
    if status_kind != "ok":
        raise InputError(value)
    return value


@dataclass(frozen=True)
class FolderInput:
    """What a folder holds: a time series of volumes or levels of surfaces.

    Attributes
    ----------
    kind : {"time-series", "surfaces"}
    levels : list of (value, source, files)
        One entry per level, in order; ``files`` are the level's files.
    notes : list of str
        What was left out and why (files that are neither volumes nor surfaces, links back
        to the folder itself, sub-folders of a time series).
    """

    kind: str
    levels: list
    notes: list = field(default_factory=list)


def _usable(p: Path) -> bool:
    return not p.name.startswith(".")


def _npy_kind(p: Path) -> tuple[str, tuple]:
    """``("volume" | "cloud" | "other", shape)`` of an ``.npy`` file from its header; an
    unreadable, empty or invalid file is an InputError naming it (never a silent skip)."""
    try:
        size = p.stat().st_size
        if size == 0:
            raise InputError(f"{p}: file is empty.")
        with open(p, "rb") as fh:
            shape = tuple(_npy_header(fh, p, size)[0])
    except OSError as exc:
        raise InputError(f"{p}: cannot read ({exc.strerror or exc}).") from None
    if len(shape) == 3:
        return "volume", shape
    if len(shape) == 2 and shape[1] == 3:
        return "cloud", shape
    return "other", shape


def _is_volume_file(p: Path) -> bool:
    """``p`` has a volume suffix and, for ``.npy``, holds a 3-D array (an unreadable .npy raises)."""
    suf = volume_suffix(p)
    if suf is None:
        return False
    return suf != ".npy" or _npy_kind(p)[0] == "volume"


def _level_value(name: str, index: int) -> float:
    v = number_in_name(name)
    return float(index) if v is None else v


def _ordered(paths: list, names: list) -> list:
    """``(value, path)`` of every level in order: by the numbers in the names when every name has
    one (``t0.25`` before ``t0.5``, ``t-1`` before ``t0``); else natural sort, a name's value its
    number or, without one, its position. Two names giving one value are an InputError naming both."""
    values = numbers_in_names(names)
    seen: dict = {}
    for p, v in zip(paths, values):
        if v is None:
            continue
        if v in seen:
            raise InputError(f"{seen[v]} and {p}: both names give the level value {v:g}; a level's value is "
                             f"the number in its name, and levels must differ: rename one.")
        seen[v] = p
    if all(v is not None for v in values):
        return sorted(zip(values, paths), key=lambda vp: vp[0])
    return [(float(i) if v is None else v, p) for i, (v, p) in enumerate(zip(values, paths))]


def _listing(folder: Path) -> list:
    """A folder's entries (hidden ones left out), natural sort; an unreadable folder is an InputError."""
    try:
        return sorted((p for p in folder.iterdir() if _usable(p)), key=lambda p: natural_key(p.name))
    except OSError as exc:
        raise InputError(f"{folder}: cannot read the folder ({exc.strerror or exc}).") from None


def _is_dir(p: Path) -> bool:
    try:
        return p.is_dir()
    except OSError as exc:
        raise InputError(f"{p}: cannot read ({exc.strerror or exc}).") from None


def _loops_back(p: Path, folder: Path) -> bool:
    """``p`` is a link to ``folder`` itself or to a folder containing it (``loop -> .``)."""
    try:
        if not p.is_symlink():
            return False
        target, here = p.resolve(), folder.resolve()
    except (OSError, RuntimeError):  # a link loop that cannot even be resolved
        return True
    return target == here or target in here.parents


def _names(paths, limit: int = 5) -> str:
    shown = ", ".join(p.name for p in paths[:limit])
    return shown + (f" ... (+{len(paths) - limit})" if len(paths) > limit else "")


def list_folder(folder) -> FolderInput:
    """Classify a folder and list its levels (see :func:`_ordered` for their order and values).

    A folder of volumes (any file with a volume suffix; ``.npy`` holding a 3-D array) is a time
    series: every other ``.npy`` or surface file in it is an InputError naming it. Otherwise its
    sub-folders are the levels (surface files beside them are an InputError), or else its
    surface files. Files that are neither, sub-folders of a time series and links back to the
    folder itself are left out with a note; hidden files (``.name``) are skipped.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: not a folder.")
    surface_suffixes = set(MESH_SUFFIXES) | set(CLOUD_SUFFIXES)
    notes: list[str] = []
    entries = _listing(folder)
    loops = [p for p in entries if _loops_back(p, folder) and (_is_dir(p) or not p.exists())]
    if loops:
        notes.append(f"{folder}: left out {_names(loops)}: link{'s' if len(loops) > 1 else ''} back to the folder "
                     f"itself (or to a folder containing it).")
    entries = [p for p in entries if p not in loops]
    subdirs = [p for p in entries if _is_dir(p) and volume_suffix(p) != ".zarr"]
    files = [p for p in entries if p not in subdirs]
    kinds = {p: (_npy_kind(p) if volume_suffix(p) == ".npy" else
                 ("volume", None) if volume_suffix(p) is not None else
                 ("surface", None) if p.suffix.lower() in surface_suffixes else ("other", None)) for p in files}
    volumes = [p for p in files if kinds[p][0] == "volume"]
    other = [p for p in files if kinds[p][0] == "other" and volume_suffix(p) is None]
    if other:
        notes.append(f"{folder}: left out {len(other)} file{'s' if len(other) > 1 else ''} that "
                     f"{'are' if len(other) > 1 else 'is'} neither a volume nor a surface: {_names(other)}.")
    if volumes:
        for p in files:
            kind, shape = kinds[p]
            if kind in ("cloud", "other") and volume_suffix(p) == ".npy":
                raise InputError(f"{p}: a volume of the time series {folder} must be a 3-D array; this one "
                                 f"has shape {shape}.")
            if kind == "surface":
                raise InputError(f"{p}: a surface file in a folder of volumes (a time series, like "
                                 f"{volumes[0].name}); a folder holds volumes or surfaces, not both.")
        if subdirs:
            notes.append(f"{folder}: sub-folder{'s' if len(subdirs) > 1 else ''} {_names(subdirs)} left out "
                         f"(a time series is the volume files of the folder itself).")
        return FolderInput("time-series", [(v, str(p), [p]) for v, p in _ordered(volumes, [_stem(p) for p in volumes])],
                           notes)
    for p in files:
        if kinds[p][0] == "other" and volume_suffix(p) == ".npy":
            raise InputError(f"{p}: a point cloud must be a non-empty (N, 3) array, got shape {kinds[p][1]}.")
    surf = [p for p in files if kinds[p][0] in ("surface", "cloud")]
    if subdirs:
        if surf:
            raise InputError(f"{folder}: holds both surface files ({_names(surf)}) and sub-folders "
                             f"({_names(subdirs)}); give one level per file or one per sub-folder, not both.")
        levels = []
        for v, d in _ordered(subdirs, [d.name for d in subdirs]):
            inside = _listing(d)
            members = [p for p in inside if p.suffix.lower() in surface_suffixes and not _is_dir(p)]
            left = [p for p in inside if p not in members]
            if left:
                notes.append(f"{d}: left out {_names(left)} (a level's sub-folder is read for its surface "
                             f"files only).")
            levels.append((v, str(d), members))
        if not any(m for _, _, m in levels):
            raise InputError(f"{folder}: its sub-folders hold no mesh or point-cloud files.")
        return FolderInput("surfaces", levels, notes)
    if not surf:
        raise InputError(f"{folder}: no usable files (volumes: {' '.join(VOLUME_SUFFIXES)}; "
                         f"surfaces: {' '.join(sorted(surface_suffixes))}).")
    return FolderInput("surfaces", [(v, str(p), [p]) for v, p in _ordered(surf, [p.stem for p in surf])], notes)


def _stem(p: Path) -> str:
    suf = volume_suffix(p) or p.suffix
    return p.name[: len(p.name) - len(suf)] if suf else p.name


def write_ply(path, vertices: np.ndarray, triangles: np.ndarray | None = None) -> None:
    """Write a binary little-endian PLY mesh (or cloud when ``triangles`` is empty)."""
    vertices = np.ascontiguousarray(vertices, dtype="<f4")
    tris = np.zeros((0, 3), np.int32) if triangles is None else np.asarray(triangles)
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {vertices.shape[0]}",
              "property float x", "property float y", "property float z"]
    if tris.shape[0]:
        header += [f"element face {tris.shape[0]}", "property list uchar int vertex_indices"]
    header.append("end_header")
    with open(path, "wb") as fh:
        fh.write(("\n".join(header) + "\n").encode("ascii"))
        fh.write(vertices.tobytes())
        if tris.shape[0]:
            rec = np.empty(tris.shape[0], dtype=[("n", "u1"), ("v", "<i4", (3,))])
            rec["n"] = 3
            rec["v"] = tris
            fh.write(rec.tobytes())
