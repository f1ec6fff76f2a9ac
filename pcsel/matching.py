"""Matching components of consecutive levels into paths (Sec. 5).

"Find Best Association": all pairs ``(s, t)`` of components of levels ``i``
and ``i + 1`` are sorted by their coarse MCF distance ``d`` (ties broken by
``s`` then ``t``) and added greedily, skipping any pair whose source already
has an edge to level ``i + 1`` or whose target already has one from level
``i``. The chains of the resulting graph are the *paths*; a component with no
edge is a path of one.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .errors import ParameterError

__all__ = ["Edge", "distance_table", "match_levels", "build_paths", "Node"]

#: A component is addressed by ``(level index, component index)``.
Node = tuple[int, int]


@dataclass(frozen=True)
class Edge:
    """A matching edge from a component of level ``i`` to one of level ``i + 1``."""

    source: Node
    target: Node
    distance: float


def distance_table(coarse_a: Sequence[np.ndarray], coarse_b: Sequence[np.ndarray], *,
                   measure: str = "uniform", seed: int = 0) -> np.ndarray:
    """Coarse MCF distance between every component pair of two levels, (n, m) ("Determine Component Similarity")."""
    from .transport import mcf_distance

    table = np.empty((len(coarse_a), len(coarse_b)))
    for s, A in enumerate(coarse_a):
        for t, B in enumerate(coarse_b):
            table[s, t] = mcf_distance(A, B, measure=measure, seed=seed)
    return table


def match_levels(level: int, table: np.ndarray) -> list[Edge]:
    """Greedy association between level ``level`` and ``level + 1``.

    Parameters
    ----------
    level : int
        Index of the first of the two levels.
    table : (n, m) float64 ndarray
        Coarse MCF distance from each component of ``level`` (rows) to each
        component of ``level + 1`` (columns).

    Returns
    -------
    list of Edge
        At most ``min(n, m)`` edges, in the order they were added.
    """
    table = np.asarray(table, dtype=np.float64)
    if table.ndim != 2:
        raise ParameterError(f"The 'table' parameter of match_levels must be 2-D. Got shape {table.shape} instead.")
    n, m = table.shape
    if n == 0 or m == 0:
        return []
    s_idx, t_idx = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")
    order = np.lexsort((t_idx.ravel(), s_idx.ravel(), table.ravel()))
    used_s = np.zeros(n, bool)
    used_t = np.zeros(m, bool)
    edges: list[Edge] = []
    for k in order:
        s, t = divmod(int(k), m)
        if used_s[s] or used_t[t]:
            continue
        used_s[s] = used_t[t] = True
        edges.append(Edge((level, s), (level + 1, t), float(table[s, t])))
        if len(edges) == min(n, m):
            break
    return edges


def build_paths(counts: Sequence[int], edges: Sequence[Edge]) -> list[list[Node]]:
    """Chains of components connected by edges, ordered by level.

    Parameters
    ----------
    counts : sequence of int
        Number of components of every level.
    edges : sequence of Edge
        Edges between consecutive levels (at most one per side of a node).

    Returns
    -------
    list of list of Node
        Every component is on exactly one path. Paths are listed by their
        first node (level, then component).
    """
    nxt: dict[Node, Node] = {}
    has_prev: set[Node] = set()
    for e in edges:
        nxt[e.source] = e.target
        has_prev.add(e.target)
    paths = []
    for lvl, count in enumerate(counts):
        for c in range(count):
            node = (lvl, c)
            if node in has_prev:
                continue
            path = [node]
            while path[-1] in nxt:
                path.append(nxt[path[-1]])
            paths.append(path)
    return paths
