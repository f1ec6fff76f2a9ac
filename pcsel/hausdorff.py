"""Hausdorff distance between point clouds (Sec. 4, "Hausdorff Distance").

The supremum over both clouds of the distance to the nearest point of the
other cloud, computed with Open3D's KD-tree (``compute_point_cloud_distance``).
"""

from __future__ import annotations

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from .transport import as_cloud

__all__ = ["hausdorff", "directed_hausdorff", "nearest_distances", "CloudTree", "CloudTrees"]


def _o3d_cloud(points: np.ndarray) -> o3d.geometry.PointCloud:
    """An Open3D cloud of ``points`` (copied when read-only: Open3D refuses read-only buffers,
    and arrays read back from the cache or a memory map are read-only)."""
    if not points.flags.writeable:
        points = np.array(points)
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))


def nearest_distances(A, B) -> np.ndarray:
    """Distance from every point of ``A`` to its nearest point in ``B``.

    Parameters
    ----------
    A : (n, 3) array_like
    B : (m, 3) array_like

    Returns
    -------
    (n,) float64 ndarray
    """
    A = as_cloud(A, "A")
    B = as_cloud(B, "B")
    return np.asarray(_o3d_cloud(A).compute_point_cloud_distance(_o3d_cloud(B)), dtype=np.float64)


def directed_hausdorff(A, B) -> float:
    """One-sided Hausdorff distance ``max_a min_b |a - b|``."""
    return float(nearest_distances(A, B).max())


def hausdorff(A, B) -> float:
    """Symmetric Hausdorff distance between two clouds, in their length unit.

    Translating a cloud by ``v`` gives exactly ``|v|``: the point of ``A``
    furthest back along ``v`` is ``|v|`` from every translated point.
    """
    A = as_cloud(A, "A")
    B = as_cloud(B, "B")
    return max(directed_hausdorff(A, B), directed_hausdorff(B, A))


class CloudTree:
    """A k-d tree on one cloud, built once and queried many times.

    Refinement compares every node ``o`` with one interpolate per window: the
    direction interpolate -> ``o`` searches the same cloud each time, so its
    tree is kept (the other direction searches the interpolate, which
    changes). Distances are recomputed from the nearest point found, with the
    same arithmetic as Open3D's (``sqrt`` of ``dx^2 + dy^2 + dz^2`` summed in
    that order), so :meth:`hausdorff` equals :func:`hausdorff` exactly.

    Parameters
    ----------
    points : (n, 3) array_like
        The cloud the tree is built on.
    """

    def __init__(self, points) -> None:
        self.points = as_cloud(points, "points")
        self._tree: cKDTree | None = None

    @property
    def tree(self) -> cKDTree:
        """The scipy k-d tree (built on first use)."""
        if self._tree is None:
            self._tree = cKDTree(self.points)
        return self._tree

    def distances_from(self, Q) -> np.ndarray:
        """(k,) float64 ndarray: distance from every point of ``Q`` (k, 3) to this cloud."""
        Q = as_cloud(Q, "Q")
        _, idx = self.tree.query(Q, k=1)
        d = Q - self.points[idx]
        d *= d
        return np.sqrt((d[:, 0] + d[:, 1]) + d[:, 2])

    def hausdorff(self, B) -> float:
        """Symmetric Hausdorff distance between this cloud and ``B`` (n', 3)."""
        B = as_cloud(B, "B")
        return max(directed_hausdorff(self.points, B), float(self.distances_from(B).max()))


class CloudTrees:
    """Lazily built :class:`CloudTree` of each cloud of a sequence (e.g. a path's nodes)."""

    def __init__(self, clouds) -> None:
        self.clouds = clouds
        self._trees: dict[int, CloudTree] = {}

    def __getitem__(self, o: int) -> CloudTree:
        if o not in self._trees:
            self._trees[o] = CloudTree(self.clouds[o])
        return self._trees[o]

    def hausdorff(self, o: int, B) -> float:
        """Hausdorff distance between cloud ``o`` and ``B``, reusing cloud ``o``'s tree."""
        return self[o].hausdorff(B)
