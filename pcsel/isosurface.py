"""Isosurface of a volume at one isovalue (marching cubes on the trilinear field).

Geometry is in world units: vertex = origin + index * spacing. For volumes
read from files whose x varies fastest (raw, NRRD, VTI: the numpy array is
``[z, y, x]``) the vertex coordinates are returned as ``(x, y, z)``; for plain
numpy arrays they follow the array axes, as scikit-image does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from skimage.measure import marching_cubes

__all__ = ["Volume", "extract_isosurface", "file_backed", "isosurface_mesh", "vtk_field"]


@dataclass(frozen=True, eq=False)
class Volume:
    """A scalar field on a regular grid.

    Attributes
    ----------
    data : (D0, D1, D2) ndarray
        Scalar values. NaN/inf are masked out (no surface through them).
    spacing : (3,) tuple of float
        Voxel size per *array axis*.
    origin : (3,) tuple of float
        World position of voxel (0, 0, 0), per array axis.
    axes : {"zyx", "xyz", ""}
        What the array axes mean: ``"zyx"`` for x-fastest files (geometry is
        reported as (x, y, z)), ``"xyz"`` for NIfTI, ``""`` for plain arrays
        (geometry follows the array axes).
    source : str
        Where the volume came from (for messages).
    """

    data: np.ndarray
    spacing: tuple[float, float, float] = (1.0, 1.0, 1.0)
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axes: str = ""
    source: str = "<array>"

    @cached_property
    def all_finite(self) -> bool:
        """True when no value is NaN or infinite (scanned once per volume, not per level)."""
        return self.data.dtype.kind not in "fc" or bool(np.isfinite(self.data).all())

    @cached_property
    def finite_range(self) -> tuple[float, float]:
        """(min, max) over the finite values; (nan, nan) when there are none."""
        finite = self.data if self.all_finite else self.data[np.isfinite(self.data)]
        if finite.size == 0:
            return (float("nan"), float("nan"))
        return (float(finite.min()), float(finite.max()))

    @property
    def cell_size(self) -> float:
        """Smallest voxel spacing: the unit of epsilon for volumes."""
        return float(min(self.spacing))


def extract_isosurface(volume: Volume, isovalue: float) -> tuple[np.ndarray, np.ndarray]:
    """Triangle mesh of the isosurface ``volume == isovalue``.

    Parameters
    ----------
    volume : Volume
    isovalue : float

    Returns
    -------
    vertices : (V, 3) float64 ndarray
        World coordinates (see the module docstring for the axis order).
    triangles : (T, 3) int32 ndarray
        Vertices shared between adjacent triangles. Empty when the isovalue is
        outside the open data range: in a sweep an empty level is data.
    """
    verts, faces = isosurface_mesh(volume, isovalue)
    return verts.astype(np.float64, copy=False), faces


def isosurface_mesh(volume: Volume, isovalue: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`extract_isosurface` with compact vertices: float32 when that is their exact value.

    VTK computes the grid coordinates in float32; with the origin at 0 they
    are the world coordinates as they are, so no float64 copy is made.
    """
    data = volume.data
    lo, hi = volume.finite_range
    if not (lo < isovalue < hi) or min(data.shape) < 2:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int32)
    isovalue = float(isovalue)
    scale = _value_scale(lo, hi, float32=not volume.all_finite)
    if scale != 1.0:  # values whose differences overflow: the same crossings on exactly scaled values
        data, isovalue, lo = data * scale, isovalue * scale, lo * scale
    if volume.all_finite:
        verts, faces = _flying_edges(data, isovalue, volume.spacing, volume.axes)
    else:
        verts, faces = _masked_marching_cubes(data, isovalue, volume.spacing, volume.axes, lo)
    origin = np.asarray(volume.origin if volume.axes != "zyx" else volume.origin[::-1], dtype=np.float64)
    if verts.dtype == np.float32 and not origin.any():
        verts += np.float32(0.0)  # what adding the zero origin in float64 does: -0.0 becomes 0.0
        return verts, faces
    return verts.astype(np.float64, copy=False) + origin, faces


def _value_scale(lo: float, hi: float, float32: bool) -> float:
    """A power of two that brings the values ``lo..hi`` where marching cubes can interpolate them.

    Flying edges interpolates in float64 along ``(iso - a) / (b - a)``: ``b - a`` must be finite
    (values near +-1.8e308 halve it). The masked path works in float32: values beyond 2^100 are
    scaled below it. Scaling by a power of two is exact, so the crossings are the same; 1.0
    when nothing needs scaling (every ordinary volume).
    """
    big = max(abs(lo), abs(hi))
    if float32 and big > 2.0 ** 100:
        return math.ldexp(1.0, 100 - math.frexp(big)[1])
    if not math.isfinite(hi - lo):
        return 0.5
    return 1.0


def vtk_field(data: np.ndarray) -> np.ndarray:
    """``data`` as the contiguous float32/float64 array VTK's flying edges reads (no copy when it is one)."""
    return np.ascontiguousarray(data if data.dtype in (np.float32, np.float64) else data.astype(np.float32))


def file_backed(volume: Volume, path) -> Volume:
    """``volume`` on a read-only memory map of ``path`` (written here as ``.npy``), for worker processes.

    The file holds :func:`vtk_field` of the data, written a slab at a time
    (no full-size copy in memory); workers handed the map read the same
    pages instead of a copy of the volume per call. The NaN scan and value
    range already computed are carried over. Raises OSError when the file
    cannot be written (it is then removed).
    """
    import os

    data = volume.data
    dtype = data.dtype if data.dtype in (np.float32, np.float64) else np.dtype(np.float32)
    slab = max(1, (64 << 20) // max(1, data[0].size * dtype.itemsize))
    header = {"descr": np.lib.format.dtype_to_descr(dtype), "fortran_order": False, "shape": data.shape}
    try:
        with open(path, "wb") as fh:
            np.lib.format.write_array_header_1_0(fh, header)
            for i in range(0, data.shape[0], slab):
                fh.write(memoryview(np.ascontiguousarray(data[i:i + slab], dtype=dtype)).cast("B"))
        mapped = np.load(path, mmap_mode="r")
    except BaseException:
        try:
            os.unlink(path)
        except OSError:
            pass
        raise
    shared = Volume(mapped, volume.spacing, volume.origin, volume.axes, volume.source)
    shared.__dict__["all_finite"] = volume.all_finite
    shared.__dict__["finite_range"] = volume.finite_range
    return shared


def _flying_edges(data: np.ndarray, isovalue: float, spacing, axes: str):
    """VTK ``vtkFlyingEdges3D``: ~7x faster than scikit-image, same triangles.

    Returns VTK's float32 vertices (in array-axis order unless ``axes`` is
    ``"zyx"``) and int32 triangles, each copied once out of VTK's arrays.
    """
    from vtkmodules.util.numpy_support import numpy_to_vtk, vtk_to_numpy
    from vtkmodules.vtkCommonDataModel import vtkImageData
    from vtkmodules.vtkFiltersCore import vtkFlyingEdges3D

    field = vtk_field(data)
    img = vtkImageData()
    img.SetDimensions(field.shape[2], field.shape[1], field.shape[0])  # VTK x = last array axis
    img.SetSpacing(float(spacing[2]), float(spacing[1]), float(spacing[0]))
    img.GetPointData().SetScalars(numpy_to_vtk(field.ravel(), deep=False))
    fe = vtkFlyingEdges3D()
    fe.SetInputData(img)
    fe.SetValue(0, isovalue)
    fe.ComputeNormalsOff()
    fe.ComputeGradientsOff()
    fe.ComputeScalarsOff()
    fe.Update()
    out = fe.GetOutput()
    if out.GetNumberOfPoints() == 0:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32)
    verts = vtk_to_numpy(out.GetPoints().GetData())
    faces = vtk_to_numpy(out.GetPolys().GetConnectivityArray()).reshape(-1, 3)
    if axes == "zyx":  # VTK's (x, y, z) is the file's (x, y, z); the axis swap mirrors: keep outward orientation
        verts, faces = np.array(verts), np.ascontiguousarray(faces[:, ::-1], dtype=np.int32)
    else:  # back to array-axis order
        verts, faces = np.ascontiguousarray(verts[:, ::-1]), faces.astype(np.int32)
    return verts, faces


def _masked_marching_cubes(data: np.ndarray, isovalue: float, spacing, axes: str, lo: float):
    """scikit-image marching cubes with NaN/inf cells masked out (no surface through them)."""
    finite = np.isfinite(data)
    field = np.where(finite, data, lo).astype(np.float32)  # value only read where the mask is True
    mask = _cells_all_finite(finite)
    del finite
    try:
        verts, faces, _, _ = marching_cubes(field, level=isovalue, spacing=tuple(float(s) for s in spacing),
                                            mask=mask, allow_degenerate=False)
    except RuntimeError as exc:  # every crossing is in a masked (NaN) cell: an empty level, not an error
        if "No surface found" not in str(exc):
            raise
        return np.zeros((0, 3)), np.zeros((0, 3), np.int32)
    verts = verts.astype(np.float64)
    faces = faces.astype(np.int32)
    if axes == "zyx":
        verts = verts[:, ::-1].copy()
        faces = faces[:, ::-1].copy()  # the axis swap mirrors: keep outward orientation
    return verts, faces


def _cells_all_finite(finite: np.ndarray) -> np.ndarray:
    """Voxel mask that is True where every corner of the voxel's cells is finite."""
    m = finite.copy()
    for axis in range(3):
        shifted = np.roll(finite, -1, axis=axis)
        idx = [slice(None)] * 3
        idx[axis] = -1
        shifted[tuple(idx)] = True
        m &= shifted
    return m
