"""Sampling components into point clouds (Sec. 5 coarse, Sec. 6 dense).

Poisson-disk sampling (Open3D, Yuksel 2015) uniformly by area at one density
per stage: the largest component of the whole set gets the requested number
of points, every other component ``round(n * area / largest_area)`` (at
least :data:`MIN_POINTS`). Seeded per component from the user's seed, the
stage and the component's index in its level, so the same input and
parameters give bit-identical clouds in any order or process.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence

import numpy as np
import open3d as o3d

from .components import Component
from .options import SAMPLINGS

__all__ = ["SAMPLINGS", "MIN_POINTS", "points_for_area", "sample_component", "component_seed", "cloud_counts",
           "level_clouds"]


#: Fewest points a component is sampled with, however small it is.
MIN_POINTS = 16


def points_for_area(area: float, largest_area: float, n_largest: int) -> int:
    """Sample count for a component of ``area`` at the stage's density."""
    if largest_area <= 0:
        return n_largest
    return max(MIN_POINTS, int(round(n_largest * area / largest_area)))


def component_seed(seed: int, stage: str, component: int) -> int:
    """Seed for one component's sampling, independent of level position."""
    tag = sum(ord(c) << (8 * i) for i, c in enumerate(stage[:7]))
    return int(np.random.SeedSequence([int(seed), tag, int(component)]).generate_state(1)[0] & 0x7FFFFFFF)


def sample_component(component: Component, n_points: int, *, seed: int,
                     sampling: str = "poisson") -> np.ndarray:
    """Point cloud of ``n_points`` samples on ``component``.

    Parameters
    ----------
    component : Component
        A mesh (Poisson-disk sampled) or a point cloud (down-sampled by
        farthest-point sampling when it has more points than asked, else used
        as it is).
    n_points : int
        Requested number of points.
    seed : int
        Seed handed to ``o3d.utility.random.seed`` before sampling.
    sampling : {"poisson", "vertices"}
        ``"vertices"`` returns the mesh's vertices (or the cloud's points) as
        they are.

    Returns
    -------
    (N, 3) float64 ndarray
    """
    if sampling == "vertices" or component.is_cloud:
        pts = component.vertices
        if sampling == "vertices" or pts.shape[0] <= n_points:
            return np.array(pts, dtype=np.float64)
        o3d.utility.random.seed(int(seed))
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(_buffer(pts, np.float64)))
        return np.asarray(pcd.farthest_point_down_sample(int(n_points)).points, dtype=np.float64)
    o3d.utility.random.seed(int(seed))
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(_buffer(component.vertices, np.float64)),
                                     o3d.utility.Vector3iVector(_buffer(component.triangles, np.int32)))
    pcd = mesh.sample_points_poisson_disk(int(n_points), init_factor=5)
    pts = np.asarray(pcd.points, dtype=np.float64)
    if pts.shape[0] == 0:  # all triangles degenerate: fall back to the vertices
        pts = np.array(component.vertices, dtype=np.float64)
    return pts


def _buffer(a: np.ndarray, dtype) -> np.ndarray:
    """``a`` as the writeable C-contiguous array Open3D copies in one block.

    Open3D converts any other layout element by element (float32 vertices:
    ~100x slower) and refuses read-only buffers.
    """
    a = np.ascontiguousarray(a, dtype=dtype)
    return a if a.flags.writeable else a.copy()


# Open3D's sampling seed is process-global: threads of one process (a Dask worker with
# several threads) must not interleave seed-and-sample.
_SAMPLING_LOCK = threading.Lock()


def cloud_counts(components: Sequence[Component], n_largest: int, largest: float,
                 largest_points: int) -> list[int]:
    """Points per component at the stage's density.

    Meshes get ``n_largest * area / largest`` points; point clouds keep their
    density relative to the largest cloud (``largest_points``).
    """
    return [points_for_area(c.vertices.shape[0], largest_points, n_largest) if c.is_cloud
            else points_for_area(c.area, largest, n_largest) for c in components]


def level_clouds(components: Sequence[Component], counts: Sequence[int], *, seed: int, stage: str,
                 sampling: str) -> list[np.ndarray]:
    """One cloud per component of a level, ``counts[k]`` points on component ``k``."""
    out = []
    for k, (comp, n) in enumerate(zip(components, counts)):
        with _SAMPLING_LOCK:
            out.append(sample_component(comp, int(n), seed=component_seed(seed, stage, k), sampling=sampling))
    return out
