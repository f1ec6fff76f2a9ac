"""Connected components of a surface (Sec. 5: every component is a node).

A marching-cubes mesh shares vertices between adjacent triangles, so its
connected components are the connected components of the vertex graph
spanned by the triangle edges (scipy csgraph -- ~150x faster than Open3D's
``cluster_connected_triangles`` on such meshes).

Meshes are kept compact: vertices stay in the precision they come in
(float32 for isosurfaces of a volume at the origin, whose coordinates VTK
computes in float32; float64 otherwise) and triangles are int32. Every
derived quantity (areas, centroids) is computed in float64, so a float32
mesh gives exactly what its float64 copy would.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph

__all__ = ["Component", "split_components", "triangle_areas", "mesh_area", "compact_vertices"]

#: Triangles per block when computing per-triangle quantities (bounds the float64 temporaries).
_BLOCK = 1 << 18


@dataclass(frozen=True, eq=False)
class Component:
    """One connected surface (a mesh) or one point cloud.

    Attributes
    ----------
    vertices : (V, 3) float32 or float64 ndarray
        Vertex (or point) coordinates in world units (float32 only when that
        is their exact value, see the module docstring).
    triangles : (T, 3) int32 ndarray
        Triangles indexing ``vertices``; empty ``(0, 3)`` for a point cloud.
    area : float
        Surface area (sum of triangle areas; for a cloud, the area given by
        its source, or 0).
    """

    vertices: np.ndarray
    triangles: np.ndarray
    area: float

    @property
    def is_cloud(self) -> bool:
        """True when the component has no triangles (a point cloud)."""
        return self.triangles.shape[0] == 0

    @property
    def nbytes(self) -> int:
        """Bytes held by the vertex and triangle arrays."""
        return int(self.vertices.nbytes + self.triangles.nbytes)

    @cached_property
    def centroid(self) -> np.ndarray:
        """Area-weighted centroid of a mesh (mean point of a cloud), (3,) float64."""
        verts = np.asarray(self.vertices, dtype=np.float64)
        if self.is_cloud:
            return verts.mean(axis=0)
        tri = verts[self.triangles]
        w = triangle_areas(verts, self.triangles)
        if w.sum() <= 0:
            return verts.mean(axis=0)
        return (tri.mean(axis=1) * w[:, None]).sum(axis=0) / w.sum()


def compact_vertices(vertices: np.ndarray) -> np.ndarray:
    """``vertices`` as float32 when that holds their exact values, else as float64 (C order)."""
    v = np.asarray(vertices)
    if v.dtype == np.float32:
        return np.ascontiguousarray(v)
    v = np.ascontiguousarray(v, dtype=np.float64)
    v32 = v.astype(np.float32)  # float32 keeps the sign of zero: equal values are the same bits
    return v32 if np.array_equal(v32, v) else v


def _corner_areas(p0: np.ndarray, p1: np.ndarray, p2: np.ndarray) -> np.ndarray:
    """Area of the triangles with corners ``p0, p1, p2`` ((T, 3) each, ``p0`` float64)."""
    a = p1 - p0
    b = p2 - p0
    cx = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]  # np.cross is ~3x slower
    cy = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    cz = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return 0.5 * np.sqrt(cx * cx + cy * cy + cz * cz)


def triangle_areas(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Area of every triangle, (T,) float64 (computed in float64 for float32 vertices too)."""
    p0 = vertices[triangles[:, 0]].astype(np.float64, copy=False)
    return _corner_areas(p0, vertices[triangles[:, 1]], vertices[triangles[:, 2]])


def mesh_area(vertices: np.ndarray, triangles: np.ndarray) -> float:
    """Total surface area of a triangle mesh."""
    return float(triangle_areas(vertices, triangles).sum())


def _labels(triangles: np.ndarray, nv: int) -> tuple[int, np.ndarray, np.ndarray]:
    """Connected components: (count, label of every vertex, label of every triangle).

    The graph joins every triangle to its three vertices (nodes ``0..V-1``
    are the vertices, ``V + f`` triangle ``f``), so its CSR arrays are the
    triangle array as it is. Labels number the components by their lowest
    vertex, as scipy's undirected search does on the vertex graph.
    """
    nt = triangles.shape[0]
    index = np.int64 if nv + 3 * nt >= 2**31 else triangles.dtype
    indptr = np.zeros(nv + nt + 1, index)
    indptr[nv + 1:] = np.arange(3, 3 * nt + 1, 3, dtype=index)
    graph = sparse.csr_matrix((np.ones(3 * nt), triangles.ravel().astype(index, copy=False), indptr),
                              shape=(nv + nt, nv + nt))
    count, labels = csgraph.connected_components(graph, directed=False)
    return count, labels[:nv], labels[nv:]


def _area_moments(vertices: np.ndarray, triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Area of every triangle (as :func:`triangle_areas`) and area x midpoint, (T,) and (3, T) float64.

    A block of triangles at a time: the float64 temporaries stay bounded.
    """
    v = vertices.astype(np.float64, copy=False)
    area = np.empty(triangles.shape[0])
    moment = np.empty((3, triangles.shape[0]))
    for s in range(0, triangles.shape[0], _BLOCK):
        t = triangles[s:s + _BLOCK]
        p0, p1, p2 = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
        w = area[s:s + _BLOCK]
        w[:] = _corner_areas(p0, p1, p2)
        np.multiply(w[:, None], (p0 + p1 + p2) / 3.0, out=moment[:, s:s + _BLOCK].T)
    return area, moment


def _group(labels: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices grouped by label (stable) and each label's bounds in them."""
    order = np.argsort(labels, kind="stable")
    bounds = np.zeros(count + 1, np.int64)
    np.cumsum(np.bincount(labels, minlength=count), out=bounds[1:])
    return order, bounds


def split_components(vertices: np.ndarray, triangles: np.ndarray,
                     min_area: float = 0.0) -> tuple[list[Component], list[float]]:
    """Split a mesh into connected components (shared vertices).

    Parameters
    ----------
    vertices : (V, 3) float ndarray
        The components hold them as float32 when that is their exact value
        (:func:`compact_vertices`), else as float64; areas and centroids are
        computed in float64 either way.
    triangles : (T, 3) integer ndarray
    min_area : float
        Components with a smaller area are dropped (and reported).

    Returns
    -------
    components : list of Component
        Kept components, by decreasing area (ties: by centroid, x then y then z).
    dropped : list of float
        Areas of the dropped components, largest first.
    """
    vertices = compact_vertices(vertices)
    nv = vertices.shape[0]
    index = np.int32 if nv < 2**31 else np.int64
    triangles = np.ascontiguousarray(triangles, dtype=index)
    if triangles.shape[0] == 0:
        return [], []
    ncomp, vlabel, flabel = _labels(triangles, nv)
    tri_area, moment = _area_moments(vertices, triangles)
    comp_area = np.bincount(flabel, weights=tri_area, minlength=ncomp)
    # area-weighted centroids of all components at once
    centroid = np.stack([np.bincount(flabel, weights=moment[k], minlength=ncomp) for k in range(3)], axis=1)
    centroid /= np.maximum(comp_area, 1e-300)[:, None]
    del tri_area, moment
    # group faces and vertices by component, local vertex numbers without np.unique
    face_order, fbounds = _group(flabel, ncomp)
    del flabel
    vert_order, vbounds = _group(vlabel, ncomp)
    local = np.empty(nv, index)
    local[vert_order] = np.arange(nv, dtype=index) - np.repeat(vbounds[:-1], np.diff(vbounds)).astype(index)
    kept: list[Component] = []
    dropped: list[float] = []
    for c in np.flatnonzero(fbounds[1:] > fbounds[:-1]):  # isolated vertices have no faces
        if comp_area[c] < min_area:
            dropped.append(float(comp_area[c]))
            continue
        faces = local[triangles[face_order[fbounds[c]:fbounds[c + 1]]]].astype(np.int32, copy=False)
        comp = Component(vertices[vert_order[vbounds[c]:vbounds[c + 1]]], faces, float(comp_area[c]))
        if comp_area[c] > 0:
            comp.__dict__["centroid"] = centroid[c]  # seed the cached property
        kept.append(comp)
    kept.sort(key=lambda comp: (-comp.area, *comp.centroid.tolist()))
    dropped.sort(reverse=True)
    return kept, dropped
