"""What pcsel is compared with: a contour tree and an isosurface similarity map.

Both baselines run on the same input and the same levels and components as
pcsel, and answer in the same form -- a list of ``(level, component)``
representatives -- so :func:`pcsel.select` can record them in
``Selection.baselines`` beside its own choice, or return them as the
selection (``method="contour-tree"`` / ``"similarity-map"``).

``contour-tree`` (:func:`contour_tree`)
    The representatives a contour tree gives at the sampled levels: the
    components where the topology of the level set changes -- births,
    deaths, merges and splits -- found from how the regions the components
    bound are nested between consecutive levels (see the function's Notes).
    On the Distorted Sphere that is only the first and the last sphere (the
    paper's Fig. 3a). For an isovalue sweep it labels the volume once, not
    every level: the voxels between the same two consecutive isovalues form
    pieces, and every level's regions are unions of pieces grown level by
    level (~1 s for 32 levels of 256x128x128; ~0.8 GB beyond the volume at
    512^3, an int32 label per voxel); a time series labels level by level.

``similarity-map`` (:func:`similarity_map`, :func:`similarity_representatives`)
    Bruckner & Moeller (2010), *Isosurface Similarity Maps*: the distance
    field of every whole isosurface, the normalized mutual information of
    every pair of them, and their representative-isovalue selection. It
    selects whole levels (every component of a selected level). The distance
    fields are on the volume's grid strided down to at most
    :data:`MAX_FIELD_VOXELS` (40^3) voxels, where Bruckner & Moeller use the
    full grid: ~0.2 s for 32 levels at any volume size.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy import ndimage, sparse
from scipy.sparse import csgraph

from .components import Component
from .errors import ParameterError, check_int
from .isosurface import Volume
from .matching import Node
from .options import METHODS

__all__ = ["METHODS", "ContourTree", "contour_tree", "distance_fields", "surface_distance_fields",
           "similarity_map", "similarity_representatives", "with_baselines"]

#: Selection methods of :func:`pcsel.select`: pcsel's own and the two baselines.

#: Voxel connectivity of the regions {f > v} (26) and {f <= v} (6): a
#: complementary pair, so the two kinds of regions never cross each other.
_UPPER = ndimage.generate_binary_structure(3, 3)
_LOWER = ndimage.generate_binary_structure(3, 1)


# ----------------------------------------------------------------------------- contour tree

@dataclass(frozen=True)
class ContourTree:
    """The contour tree of a level set, restricted to the sampled levels.

    Attributes
    ----------
    relations : list of (Node, Node)
        Component of level ``i`` -> component of level ``i + 1`` that bound
        overlapping regions on both sides (the same contour, or contours
        joined by a critical point between the two levels).
    arcs : list of list of Node
        Maximal chains of one-to-one relations: the arcs of the contour tree.
    events : dict Node -> str
        Why each representative is one: ``"birth"``, ``"death"``, ``"merge"``
        (the first component after contours join), ``"split"``, ``"joins"`` /
        ``"splits"`` (the last components before), ``"first"`` / ``"last"``
        level of the sweep.
    representatives : list of Node
        Both ends of every arc, sorted.
    """

    relations: list
    arcs: list
    events: dict
    representatives: list


#: Voxels per block of the sweep's labelling (bounds its temporaries) and per slab of its scans (that
#: stay in the cache).
_BLOCK_VOXELS = 1 << 22
_SCAN_VOXELS = 1 << 18

#: The 13 neighbours of a voxel that come after it in the array's order (26-neighbourhood, one of each
#: opposite pair); the first three are the face neighbours (6-neighbourhood).
_HALF_NEIGHBOURS = ((1, 0, 0), (0, 1, 0), (0, 0, 1)) + tuple(
    o for o in [(1, dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1)] + [(0, 1, -1), (0, 1, 1)]
    if sum(map(abs, o)) > 1)


def _vertex_voxels(volume: Volume, isovalue: float, comps: Sequence[Component]):
    """Flat indices of the voxels on the upper and the lower side of every vertex, and its component.

    A vertex lies on a grid edge: its lower-index voxel is on the upper side if ``f > v`` there,
    else the other one is, and the remaining voxel is on the lower side (for a vertex on a voxel,
    that voxel is both).
    """
    data = np.asarray(volume.data)
    verts = np.concatenate([c.vertices for c in comps]) if comps else np.zeros((0, 3))
    v = verts[:, ::-1] if volume.axes == "zyx" else verts
    origin, spacing = np.asarray(volume.origin, float), np.asarray(volume.spacing, float)
    idx = v - origin if origin.any() else v  # continuous array index
    if (spacing != 1).any():
        idx = idx / spacing
    lo_f = np.ravel_multi_index(np.floor(idx + 1e-9).astype(np.intp).T, data.shape, mode="clip")
    hi_f = np.ravel_multi_index(np.ceil(idx - 1e-9).astype(np.intp).T, data.shape, mode="clip")
    f_lo = data.reshape(-1)[lo_f] if data.flags.c_contiguous else data[np.unravel_index(lo_f, data.shape)]
    up_is_lo = f_lo > isovalue
    rows = np.repeat(np.arange(len(comps), dtype=np.int32), [len(c.vertices) for c in comps])
    return np.where(up_is_lo, lo_f, hi_f), np.where(up_is_lo, hi_f, lo_f), rows


def _majority_rows(rows: np.ndarray, labels: np.ndarray, n_rows: int) -> np.ndarray:
    """Per row, its most frequent label > 0 (the smallest of equally frequent ones), 0 if it has none.

    ``labels`` are >= 0 (0: no region), ``rows`` in ``0 .. n_rows - 1``.
    """
    out = np.zeros(n_rows, np.int64)
    if labels.size == 0:
        return out
    mark = np.zeros(int(labels.max()) + 1, bool)
    mark[labels] = True
    mark[0] = True
    used = np.flatnonzero(mark)  # ascending: the dense index keeps the labels' order (ties: the smallest)
    code = rows.astype(np.int64) * used.size + (np.cumsum(mark) - 1)[labels]
    if n_rows * used.size <= 1 << 24:
        counts = np.bincount(code, minlength=n_rows * used.size).reshape(n_rows, used.size)
        counts[:, 0] = 0
        best = counts.argmax(axis=1)
        return np.where(counts[np.arange(n_rows), best] > 0, used[best], 0)
    code, counts = np.unique(code[code % used.size > 0], return_counts=True)
    row = code // used.size
    order = np.lexsort((code, -counts, row))  # in each row: most frequent first, then the smallest label
    first = order[np.r_[True, row[order][1:] != row[order][:-1]]] if order.size else order
    out[row[first]] = used[code[first] % used.size]
    return out


def _shifted(arr: np.ndarray, offset, sub) -> np.ndarray:
    """``arr`` at ``p + sub`` for every voxel ``p`` whose neighbour ``p + offset`` is in ``arr``."""
    return arr[tuple(slice(None) if d == 0 else slice(1, None) if (d > 0) == (s != 0) else slice(0, n - 1)
                     for d, s, n in zip(offset, sub, arr.shape))]


def _pieces(data: np.ndarray, isovalues: Sequence[float]):
    """The finite voxels of an isovalue sweep split into pieces, and the pieces' adjacency.

    A piece is a 6-connected set of voxels lying between the same two consecutive isovalues
    (labelled block by block, so one that a block boundary cuts is several pieces, joined by an
    edge). Pieces are numbered 1, 2, ... in the order of their first voxel (0: non-finite voxels).

    Returns
    -------
    pieces : int32 ndarray, the volume's shape
    band : (P + 1,) ndarray
        ``1 +`` the number of isovalues below each piece's values (0 for 0): the piece is in
        ``{f > v_i}`` when ``band > i + 1``, in ``{f <= v_i}`` when ``1 <= band <= i + 1``.
    face : (2, E) int32 ndarray
        Pieces that touch across a voxel face (6-neighbours).
    diagonal : (2, D) int32 ndarray
        Pieces that touch across a voxel edge or corner where every voxel of the 2x2(x2) block
        between the two voxels lies in a lower band than both: elsewhere one of those voxels is on
        the upper side whenever both are, and joins them through faces (or such an edge), so only
        these edges add to the 26-connectivity of the upper sides.
    """
    from skimage.measure import label

    isovalues = [float(v) for v in isovalues]  # compared as the reference does: Python floats
    shape = data.shape
    plane = max(1, shape[1] * shape[2])
    dt = np.min_scalar_type(len(isovalues) + 1)
    pieces = np.empty(shape, np.int32)
    bvol = np.empty(shape, dt)
    step, sub = max(1, _BLOCK_VOXELS // plane), max(1, _SCAN_VOXELS // plane)
    bands, n_pieces = [np.zeros(1, dt)], 0
    face, diagonal = [], []
    for z0 in range(0, shape[0], step):
        z1 = min(shape[0], z0 + step)
        for s0 in range(z0, z1, sub):  # slabs that stay in the cache
            d, b = data[s0:min(z1, s0 + sub)], bvol[s0:min(z1, s0 + sub)]
            b.fill(1)
            above = np.empty(d.shape, bool)
            for v in isovalues:
                b += np.greater(d, v, out=above)
            if data.dtype.kind in "fc":
                b *= np.isfinite(d, out=above)
        b = bvol[z0:z1]
        lab, n = label(b, background=0, connectivity=1, return_num=True)
        lab = lab.astype(np.int32)
        local = np.zeros(n + 1, dt)
        local[lab.ravel()] = b.ravel()
        bands.append(local[1:])
        np.add(lab, n_pieces, out=lab, where=lab > 0)
        pieces[z0:z1] = lab
        n_pieces += n
        del lab
        for s0 in range(z0, z1, sub):
            _scan_edges(pieces, bvol, s0, min(z1, s0 + sub), face, diagonal)
        face, diagonal = [_unique_codes(face)], [_unique_codes(diagonal)]
    return pieces, np.concatenate(bands), _decode_pairs(face[0]), _decode_pairs(diagonal[0])


def _scan_edges(pieces: np.ndarray, bvol: np.ndarray, z0: int, z1: int, face: list, diagonal: list) -> None:
    """Append the edges (:func:`_pieces`) from the voxels of slices ``z0:z1`` to their later neighbours.

    Neighbours along axis 0 pair slice ``z0 - 1`` with ``z0`` too, so consecutive calls cover all.
    """
    for o in _HALF_NEIGHBOURS:
        w = slice(max(0, z0 - 1), z1) if o[0] else slice(z0, z1)
        p, q = pieces[w], bvol[w]
        pa, pb = _shifted(p, o, (0, 0, 0)), _shifted(p, o, o)
        if sum(map(abs, o)) == 1:
            m = pa != pb
        else:
            low = np.minimum(_shifted(q, o, (0, 0, 0)), _shifted(q, o, o))
            high = None
            for between in itertools.product(*[(0, c) if c else (0,) for c in o]):
                if any(between) and between != o:  # the voxels of the 2x2(x2) block between p and p + o
                    x = _shifted(q, o, between)
                    high = x.copy() if high is None else np.maximum(high, x, out=high)
            m = low > high
        a, c = pa[m], pb[m]
        keep = (a != c) & (a > 0) & (c > 0)
        (face if sum(map(abs, o)) == 1 else diagonal).append(_pair_codes(a[keep], c[keep]))


def _pair_codes(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Unordered pairs of int32 numbers as one int64 each."""
    return np.minimum(a, b).astype(np.int64) << 32 | np.maximum(a, b)


def _unique_codes(codes: list) -> np.ndarray:
    """The distinct codes of a list of code arrays, sorted (sort and compare: no hash tables)."""
    c = np.concatenate(codes) if codes else np.zeros(0, np.int64)
    c.sort()
    return c[np.r_[True, c[1:] != c[:-1]]] if c.size else c


def _decode_pairs(codes: np.ndarray) -> np.ndarray:
    """(2, E) int32 pairs of :func:`_pair_codes`."""
    return np.stack([(codes >> 32).astype(np.int32), (codes & 0xFFFFFFFF).astype(np.int32)])


def _growing_regions(node_step: np.ndarray, edges: np.ndarray, steps: int):
    """Connected components of a graph whose nodes appear step by step (an edge with its later end).

    ``node_step[p]`` is the step at which node ``p`` appears (``>= steps``: never). Yields, after
    each step, ``(reg, key)``: ``reg[p]`` the region of every node present (-1 for the others),
    regions numbered in the order of ``key``, the smallest node of each region.
    """
    node_step = np.minimum(node_step, steps).astype(np.min_scalar_type(steps))  # small: radix sorts
    order = np.argsort(node_step, kind="stable")
    node_end = np.searchsorted(node_step[order], np.arange(1, steps + 1), side="left")
    edge_step = np.maximum(node_step[edges[0]], node_step[edges[1]])
    eorder = np.argsort(edge_step, kind="stable")
    edge_end = np.searchsorted(edge_step[eorder], np.arange(1, steps + 1), side="left")
    ea, eb = edges[0][eorder], edges[1][eorder]
    del edge_step, eorder
    reg = np.full(node_step.size, -1, np.int64)
    key = np.zeros(0, np.int64)
    n0 = e0 = 0
    for t in range(steps):
        n1, e1 = node_end[t], edge_end[t]
        if n1 > n0 or e1 > e0:
            new = order[n0:n1]
            reg[new] = key.size + np.arange(new.size)
            keys = np.concatenate([key, new])
            if e1 > e0:
                a, b = reg[ea[e0:e1]], reg[eb[e0:e1]]
                graph = sparse.coo_matrix((np.ones(a.size, bool), (a, b)), shape=(keys.size, keys.size))
                n, lab = csgraph.connected_components(graph, directed=False)
                key = np.full(n, keys.max() + 1, np.int64)
                np.minimum.at(key, lab, keys)
            else:
                lab, key = np.arange(keys.size), keys
            srt = np.argsort(key)
            rank = np.empty(key.size, np.int64)
            rank[srt] = np.arange(key.size)
            key = key[srt]
            present = order[:n1]
            reg[present] = rank[lab[reg[present]]]
        n0, e0 = n1, e1
        yield reg, key


def _sweep_sides(volume: Volume, isovalues: Sequence[float], components):
    """Sides and nesting of the components of an isovalue sweep (isovalues ascending).

    Every region of ``{f > v_i}`` / ``{f <= v_i}`` is a union of pieces (:func:`_pieces`), named by
    its smallest piece -- which orders the regions as ``ndimage.label`` numbers them, by their first
    voxel. Going down the levels the upper regions only grow and merge, going up the lower ones:
    each level's regions come from the previous level's and the pieces that join (26-connected
    across faces, edges and corners for the upper side, 6-connected across faces for the lower).

    Returns ``(sides, overlaps)`` as :func:`_level_sides`; region ``a2`` of level ``i + 1``
    overlaps only the upper region of level ``i`` it lies in, and lower region ``b`` of level ``i``
    only the one of level ``i + 1`` it lies in.
    """
    L = len(isovalues)
    pieces, band, face, diagonal = _pieces(np.asarray(volume.data), isovalues)
    flat = pieces.ravel()
    voxels = []
    for i in range(L):
        up, dn, rows = _vertex_voxels(volume, float(isovalues[i]), components[i])
        voxels.append((flat[up], flat[dn], rows))
    del pieces, flat
    keys, moved = [], []  # per side: the region of each component, that region at the next level swept
    for col, side in enumerate(("upper", "lower")):
        keys.append([np.zeros(0, np.int64)] * L)
        moved.append([np.zeros(0, np.int64)] * L)
        prev = None
        for i, reg, key in _sweep_regions(band, face, diagonal, L, side):
            keys[col][i] = _side_keys(reg, key, voxels[i][col], voxels[i][2], len(components[i]))
            if prev is not None:
                moved[col][prev] = _region_of(reg, key, keys[col][prev])
            prev = i
    (upper, lower), (parent, child) = keys, moved
    sides = [[(int(a), int(b)) for a, b in zip(upper[i], lower[i])] for i in range(L)]
    overlaps = [({(int(p), int(a2)) for p, a2 in zip(parent[i + 1], upper[i + 1])},
                 {(int(b), int(c)) for b, c in zip(lower[i], child[i])}) for i in range(L - 1)]
    return sides, overlaps


def _sweep_regions(band: np.ndarray, face: np.ndarray, diagonal: np.ndarray, n: int, side: str):
    """The regions of ``{f > v_i}`` (``side="upper"``, level n - 1 down to 0) or ``{f <= v_i}``
    (``"lower"``, level 0 up) of a sweep over ``n`` isovalues, from its pieces (:func:`_pieces`).

    Yields ``(i, reg, key)`` as :func:`_growing_regions`: ``reg[p]`` the region of piece ``p`` at
    level ``i`` (-1: not on that side), ``key`` the smallest piece of each region, ascending.
    """
    band = band.astype(np.int64)
    if side == "upper":  # piece p is in {f > v_i} for i <= band - 2; 26-connected
        steps = _growing_regions(np.where(band >= 2, n + 1 - band, n), np.concatenate([face, diagonal], axis=1), n)
        return ((n - 1 - t, reg, key) for t, (reg, key) in enumerate(steps))
    steps = _growing_regions(np.where(band >= 1, band - 1, n), face, n)  # in {f <= v_i} for i >= band - 1
    return ((t, reg, key) for t, (reg, key) in enumerate(steps))


def _side_keys(reg: np.ndarray, key: np.ndarray, pieces: np.ndarray, rows: np.ndarray, n_rows: int) -> np.ndarray:
    """The region (its key, 0: none) on one side of every component: the majority over its vertices."""
    best = _majority_rows(rows, reg[pieces] + 1, n_rows)  # reg: -1 off the side
    out = np.zeros(n_rows, np.int64)
    out[best > 0] = key[best[best > 0] - 1]
    return out


def _region_of(reg: np.ndarray, key: np.ndarray, pieces: np.ndarray) -> np.ndarray:
    """The region (its key) each of ``pieces`` lies in (0 for 0)."""
    out = np.zeros(pieces.size, np.int64)
    out[pieces > 0] = key[reg[pieces[pieces > 0]]]
    return out


def _level_sides(volumes: Sequence[Volume], isovalues: Sequence[float], components):
    """Sides of every component and overlaps of consecutive levels' regions, level by level.

    Labels ``{f > v}`` (26-connected) and ``{f <= v}`` (6-connected) of every level with
    ``ndimage.label``. Returns ``(sides, overlaps)``: ``sides[i][k]`` the (upper, lower) region of
    component ``k`` of level ``i`` (0: none), ``overlaps[i]`` the pairs of overlapping upper and of
    overlapping lower regions of levels ``i`` and ``i + 1`` among those that are sides (None when a
    level has no components).
    """
    n = len(components)
    sides, overlaps, prev = [], [], None
    for i in range(n):
        cur = None
        if components[i]:
            if prev is not None and volumes[i].data.shape != volumes[i - 1].data.shape:
                raise ParameterError(f"contour_tree: the volumes of levels {i - 1} and {i} differ in shape "
                                     f"({volumes[i - 1].data.shape} and {volumes[i].data.shape}).")
            cur = _level_regions(volumes[i], float(isovalues[i]), components[i])
        sides.append([(int(a), int(b)) for a, b in zip(cur[0][0], cur[1][0])] if cur else [])
        if i:
            overlaps.append(None if prev is None or cur is None else
                            tuple(_overlapping(p[1], p[2], c[1], c[2]) for p, c in zip(prev, cur)))
        prev = cur
    return sides, overlaps


def _level_regions(vol: Volume, iso: float, comps: Sequence[Component]) -> list:
    """Per side (upper, lower) of one level: the components' regions, those regions, and a volume of them.

    The volume numbers the regions that are some component's side 1, 2, ... (0 elsewhere).
    """
    data = np.asarray(vol.data)
    up, dn, rows = _vertex_voxels(vol, iso, comps)
    above = data > iso
    if data.dtype.kind in "fc":
        finite = np.isfinite(data)
        above &= finite
        below = finite & ~above
        del finite
    else:
        below = ~above
    out = []
    for mask, structure, where in ((above, _UPPER, up), (below, _LOWER, dn)):
        lab = ndimage.label(mask, structure=structure)[0]
        side = _majority_rows(rows, lab.ravel()[where], len(comps))
        used = np.unique(side[side > 0])
        lut = np.zeros(int(lab.max()) + 1, np.min_scalar_type(used.size))
        lut[used] = np.arange(1, used.size + 1)
        out.append((side, used, lut[lab]))
        del lab
    return out


def _overlapping(used_a: np.ndarray, vol_a: np.ndarray, used_b: np.ndarray, vol_b: np.ndarray) -> set:
    """Pairs of regions that share a voxel (regions given as 1.. numbered volumes, 0 elsewhere)."""
    if used_a.size == 0 or used_b.size == 0:
        return set()
    both = (vol_a > 0) & (vol_b > 0)
    code = vol_a[both].astype(np.int64) * (used_b.size + 1) + vol_b[both]
    hits = np.flatnonzero(np.bincount(code, minlength=(used_a.size + 1) * (used_b.size + 1)))
    return {(int(used_a[h // (used_b.size + 1) - 1]), int(used_b[h % (used_b.size + 1) - 1])) for h in hits}


def _is_sweep(volumes: Sequence[Volume], isovalues: Sequence[float]) -> bool:
    """True for one volume at ascending isovalues (its upper sets nest), of int32-numberable voxels."""
    first = volumes[0]
    return (np.asarray(first.data).size < 2 ** 31 - 1 and all(v is first for v in volumes)
            and all(float(a) <= float(b) for a, b in itertools.pairwise(isovalues)))


def contour_tree(volumes: Sequence[Volume], isovalues: Sequence[float],
                 components: Sequence[Sequence[Component]]) -> ContourTree:
    """Contour-tree representatives at the sampled levels (the paper's Fig. 3a, 4a).

    Parameters
    ----------
    volumes : sequence of Volume
        The volume of every level: the same one for an isovalue sweep, one per
        time step for a time series.
    isovalues : sequence of float
        The isovalue of every level.
    components : sequence of sequence of Component
        The components of every level, as pcsel numbers them (meshes in the
        volumes' world coordinates).

    Returns
    -------
    ContourTree

    Notes
    -----
    Each component of level ``i`` is the interface between one connected
    region of ``{f > v_i}`` (26-connected voxels) and one of ``{f <= v_i}``
    (6-connected): the regions on the two sides of its vertices' grid edges,
    by majority. A component of level ``i`` and one of level ``i + 1`` are
    related when their regions overlap on *both* sides. For an isovalue
    sweep that is nesting -- the upper region of ``i + 1`` lies in the upper
    region of ``i``, the lower region of ``i`` in the lower region of
    ``i + 1`` -- exactly how contours continue, join and split through the
    critical points between two levels; for a time series it is overlap in
    space. Components with one relation on each side, to partners with one
    relation on their side, continue an arc; every other component ends an
    arc: it is born or dies, or contours join or split next to it. Changes of
    genus alone are not events of a contour tree. Sec. 2 and 7 of the paper
    (the contour tree it compares with).

    How it is computed -- the same regions, numbered as ``ndimage.label``
    numbers them, so the same sides, relations, arcs and events as labelling
    both sides of every level: for an isovalue sweep (one volume, ascending
    isovalues) the finite voxels are split once into pieces, 6-connected sets
    of voxels between the same two consecutive isovalues (scikit-image's
    ``label`` in blocks of 4M voxels), and the pieces' face adjacency, and
    their edge and corner adjacency where only 26-connectivity can join them,
    are scanned once. Every region of every level is a union of pieces: the
    upper regions grow as connected components of the piece graph from the
    top level down, the lower ones from the bottom up, and each is named by
    its smallest piece. The nesting of consecutive levels is then read off
    the pieces (the region of level ``i`` that a region of level ``i + 1``
    lies in), with no label volume per level and no overlap of whole volumes.
    A time series (or unsorted isovalues) labels both sides of every level
    with ``ndimage.label`` and overlaps, with ``bincount`` on the voxels in
    both, only the regions that are some component's side.
    """
    n = len(components)
    if not (len(volumes) == len(isovalues) == n):
        raise ParameterError("contour_tree: volumes, isovalues and components must have one entry per level.")
    if not all(isinstance(v, Volume) and np.ndim(v.data) == 3 for v in volumes):
        raise ParameterError("contour_tree: every volume must be a pcsel.isosurface.Volume of 3-D data.")
    if n and _is_sweep(volumes, isovalues):
        sides, overlaps = _sweep_sides(volumes[0], isovalues, components)
    else:
        sides, overlaps = _level_sides(volumes, isovalues, components)
    relations: list[tuple[Node, Node]] = []
    for i in range(n - 1):
        if overlaps[i] is None:
            continue
        over_u, over_l = overlaps[i]
        for k, (a, b) in enumerate(sides[i]):
            for k2, (a2, b2) in enumerate(sides[i + 1]):
                if a and b and a2 and b2 and (a, a2) in over_u and (b, b2) in over_l:
                    relations.append(((i, k), (i + 1, k2)))
    succ: dict[Node, list[Node]] = {}
    pred: dict[Node, list[Node]] = {}
    for s, t in relations:
        succ.setdefault(s, []).append(t)
        pred.setdefault(t, []).append(s)

    def regular(s: Node, t: Node) -> bool:
        return len(succ.get(s, ())) == 1 and len(pred.get(t, ())) == 1

    nodes = [(i, k) for i in range(n) for k in range(len(components[i]))]
    arcs = []
    for node in nodes:
        p = pred.get(node, [])
        if len(p) == 1 and regular(p[0], node):
            continue  # not the start of an arc
        arc = [node]
        while len(succ.get(arc[-1], ())) == 1 and regular(arc[-1], succ[arc[-1]][0]):
            arc.append(succ[arc[-1]][0])
        arcs.append(arc)
    events: dict[Node, str] = {}
    first = min((i for i in range(n) if components[i]), default=0)
    last = max((i for i in range(n) if components[i]), default=0)
    for arc in arcs:
        head, tail = arc[0], arc[-1]
        p = pred.get(head, [])
        events[head] = ("first" if head[0] == first else "birth") if not p else (
            "merge" if len(p) > 1 else "split")
        s = succ.get(tail, [])
        why = ("last" if tail[0] == last else "death") if not s else ("splits" if len(s) > 1 else "joins")
        events[tail] = events[head] + "+" + why if tail == head else why
    reps = sorted({a[0] for a in arcs} | {a[-1] for a in arcs})
    return ContourTree(relations, arcs, events, reps)


# ----------------------------------------------------------------------------- similarity map

#: Voxels of a distance field at most (the volume is strided down to this).
MAX_FIELD_VOXELS = 40 ** 3
#: Bins of each distance axis of the joint histograms.
SIMILARITY_BINS = 128


def distance_fields(volumes: Sequence[Volume], isovalues: Sequence[float], *,
                    max_voxels: int = MAX_FIELD_VOXELS) -> np.ndarray:
    """Distance field of every whole isosurface, on the volume's grid, (L, M) float32.

    The distance of a voxel to the isosurface ``f = v`` is its Euclidean
    distance (world units) to the nearest voxel on the other side of it
    (``scipy.ndimage.distance_transform_edt`` of both sides), on the grid
    strided down to at most ``max_voxels`` voxels. A level without a surface
    gets a constant field (it shares no information with any other).
    """
    out = []
    for vol, v in zip(volumes, isovalues):
        data = np.asarray(vol.data)
        stride = max(1, int(math.ceil((data.size / max_voxels) ** (1.0 / 3.0))))
        sub = data[::stride, ::stride, ::stride]
        sp = tuple(float(s) * stride for s in vol.spacing)
        upper = np.isfinite(sub) & (sub > v)
        if upper.all() or not upper.any():
            out.append(np.zeros(sub.size, np.float32))
            continue
        d = ndimage.distance_transform_edt(upper, sampling=sp) + ndimage.distance_transform_edt(~upper, sampling=sp)
        out.append(d.astype(np.float32).ravel())
    return np.stack(out)


def surface_distance_fields(level_points: Sequence[np.ndarray], *, max_voxels: int = 40 ** 3) -> np.ndarray:
    """Distance fields of levels given as points (meshes' vertices, clouds), (L, M) float32.

    The grid covers the bounding box of all levels (10 % margin) with at
    most ``max_voxels`` voxels; the distance is to the nearest point of the
    level (scipy cKDTree). An empty level gets a constant field.
    """
    from scipy.spatial import cKDTree

    pts = [np.asarray(p, dtype=np.float64).reshape(-1, 3) for p in level_points]
    allp = np.concatenate([p for p in pts if len(p)] or [np.zeros((1, 3))])
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    pad = 0.1 * (hi - lo).max() + 1e-9
    lo, hi = lo - pad, hi + pad
    step = float(np.prod(hi - lo) / max_voxels) ** (1.0 / 3.0)
    axes = [np.arange(a, b + 1e-9, step) for a, b in zip(lo, hi)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    out = []
    for p in pts:
        if len(p) == 0:
            out.append(np.zeros(grid.shape[0], np.float32))
            continue
        d, _ = cKDTree(p).query(grid)
        out.append(d.astype(np.float32))
    return np.stack(out)


def similarity_map(fields: np.ndarray, *, bins: int = SIMILARITY_BINS) -> np.ndarray:
    """Normalized mutual information of every pair of distance fields, (L, L) float64.

    ``2 I(X; Y) / (H(X) + H(Y))`` from the joint histogram of the two fields
    over all voxels (``bins`` bins per axis over the common range of all
    fields); 1 on the diagonal of surfaces that exist, 0 for a constant field.

    Notes
    -----
    Bruckner & Moeller (2010), Sec. 3-4: isosurface similarity as the mutual
    information of the isosurfaces' distance fields, normalized to [0, 1].
    """
    bins = check_int("bins", bins, "similarity_map", minimum=2)
    fields = np.asarray(fields, dtype=np.float64)
    top = float(fields.max()) if fields.size else 0.0
    if top <= 0:
        return np.zeros((fields.shape[0], fields.shape[0]))
    q = np.minimum((fields / top * bins).astype(np.int64), bins - 1)
    L = q.shape[0]
    m = q.shape[1]
    marg = []
    for i in range(L):
        p = np.bincount(q[i], minlength=bins) / m
        marg.append(-np.sum(p[p > 0] * np.log(p[p > 0])))
    sim = np.zeros((L, L))
    for i in range(L):
        for j in range(i, L):
            if marg[i] <= 0 or marg[j] <= 0:
                continue
            joint = np.bincount(q[i] * bins + q[j], minlength=bins * bins) / m
            hxy = -np.sum(joint[joint > 0] * np.log(joint[joint > 0]))
            val = 2.0 * (marg[i] + marg[j] - hxy) / (marg[i] + marg[j])
            sim[i, j] = sim[j, i] = min(1.0, max(0.0, val))
    return sim


def similarity_representatives(sim: np.ndarray, count: int) -> list[int]:
    """Representative levels from a similarity map, in the order they are chosen.

    Parameters
    ----------
    sim : (L, L) float64 ndarray
        A similarity map (:func:`similarity_map`).
    count : int
        How many levels to select (at most L).

    Returns
    -------
    list of int
        Level indices, most representative first.

    Notes
    -----
    Bruckner & Moeller (2010), Sec. 5, as implemented by Imre et al. (2017,
    ``isosurface-analysis``): within a range of isovalues the one with the
    highest mean similarity to the others of the range gets a priority equal
    to its summed similarity, and the ranges below and above it are treated
    the same way, recursively. Then the highest priority is taken, every
    remaining priority is divided by ``1 + similarity`` to the taken one (so
    isovalues like it drop back), and so on until ``count`` are taken.
    """
    sim = np.asarray(sim, dtype=np.float64)
    L = sim.shape[0]
    count = min(check_int("count", count, "similarity_representatives"), L)
    priority = np.zeros(L)
    stack = [list(range(L))]
    while stack:
        elems = stack.pop()
        if not elems:
            continue
        sub = sim[np.ix_(elems, elems)]
        mean = sub.sum(axis=1) / len(elems)
        best = int(np.argmax(mean))
        pick = elems[best]
        priority[pick] = mean[best] * len(elems)
        stack.append([e for e in elems if e > pick])
        stack.append([e for e in elems if e < pick])
    chosen: list[int] = []
    left = set(range(L))
    for _ in range(count):
        top = max(left, key=lambda e: (priority[e], -e))
        chosen.append(top)
        left.discard(top)
        for e in left:
            priority[e] /= 1.0 + sim[top, e]
    return chosen


# ----------------------------------------------------------------------------- inputs

def with_baselines(sel, method: str, volumes=None, isovalues=None, *, count: int | None = None):
    """Record the baselines in ``sel.baselines``; for a baseline ``method`` make it the selection.

    Parameters
    ----------
    sel : Selection
        pcsel's selection (its levels, components and surfaces are reused).
    method : {"pcsel", "contour-tree", "similarity-map"}
        Which method's representatives the returned selection carries.
    volumes : list of Volume, or a callable returning it, optional
        The volume of every level (:meth:`pcsel.inputs.InputSet.volumes`);
        None for surface inputs.
    isovalues : list of float, optional
        The isovalue of every level of a volume input.
    count : int, optional
        Levels the similarity map selects; default: as many levels as pcsel's
        representatives lie on (the same budget).

    Returns
    -------
    Selection
        ``baselines`` holds ``"contour-tree"`` (volume inputs only) and
        ``"similarity-map"``; with a baseline ``method`` the representatives
        are that baseline's, ``baselines["pcsel"]`` holds pcsel's and
        ``parameters["method"]`` names it. Segments stay pcsel's refinement.
    """
    if method not in METHODS:
        raise ParameterError(f"The 'method' parameter of select must be one of "
                             f"{', '.join(repr(m) for m in METHODS)}. Got {method!r} instead.")
    params = dict(sel.parameters, method=method)
    try:
        base = _baselines(sel, method, volumes() if callable(volumes) else volumes, isovalues, count)
    except Exception as exc:  # recording the comparison must never break pcsel's own run
        if method != "pcsel":
            raise
        note = f"baselines not recorded ({type(exc).__name__}: {exc})"
        return replace(sel, parameters=params, notes=list(sel.notes) + [note])
    if method == "pcsel":
        return replace(sel, baselines=base, parameters=params)
    base["pcsel"] = list(sel.representatives)
    return replace(sel, baselines=base, representatives=list(base[method]), parameters=params)


def _baselines(sel, method: str, volumes, isovalues, count) -> dict:
    n = len(sel.levels)
    comps = [[sel.surfaces[(i, k)] for k in range(sel.levels[i]["components"])] for i in range(n)]
    base: dict[str, list] = dict(sel.baselines)
    if volumes is not None and len(volumes) == n:
        base["contour-tree"] = contour_tree(volumes, isovalues, comps).representatives
        fields = distance_fields(volumes, isovalues)
    else:
        if method == "contour-tree":
            raise ParameterError("The 'contour-tree' method of select needs a volume input "
                                 "(isovalue sweep or time series); the input is a set of surfaces.")
        fields = surface_distance_fields([np.concatenate([c.vertices for c in cs]) if cs else np.zeros((0, 3))
                                          for cs in comps])
    budget = count if count is not None else max(1, len({lv for lv, _ in sel.representatives}))
    chosen = similarity_representatives(similarity_map(fields), budget)
    base["similarity-map"] = sorted((i, k) for i in chosen for k in range(len(comps[i])))
    return base
