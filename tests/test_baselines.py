"""Baselines: the contour tree on hand-built merge/split volumes, the similarity map."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import ndimage

import pcsel
from pcsel import baselines, datasets
from pcsel.errors import ParameterError
from pcsel.inputs import level_components
from pcsel.isosurface import Volume


def _grid(n):
    ax = np.arange(n, dtype=np.float64) - (n - 1) / 2.0
    return np.meshgrid(ax, ax, ax, indexing="ij")


def _tree(volumes, isovalues):
    comps = [level_components(v, iso, 0.0)[0] for v, iso in zip(volumes, isovalues)]
    return [len(c) for c in comps], baselines.contour_tree(volumes, isovalues, comps)


def two_blobs(n=28, sep=7.0, amp2=0.8):
    x, y, z = _grid(n)
    f = (np.exp(-((x + sep) ** 2 + y * y + z * z) / 18.0)
         + amp2 * np.exp(-((x - sep) ** 2 + y * y + z * z) / 18.0))
    return Volume(f.astype(np.float32))


def test_split_of_two_blobs_gives_the_last_joined_and_first_split_components():
    vol = two_blobs()
    iso = list(np.linspace(0.02, 0.7, 9))
    counts, ct = _tree([vol] * 9, iso)
    k = counts.index(2)                       # first level with two blobs
    assert counts[:k] == [1] * k and 1 < k < 8
    assert ct.events[(k - 1, 0)] == "splits"
    assert ct.events[(k, 0)] == "split" and ct.events[(k, 1)] == "split"
    assert (0, 0) in ct.representatives and ct.events[(0, 0)] == "first"
    # both blobs continue on arcs to their ends; nothing else in between is selected
    assert set(ct.representatives) == {(0, 0), (k - 1, 0), (k, 0), (k, 1)} | {
        (i, c) for i, c in ct.representatives if i > k}
    assert all(len(a) >= 1 for a in ct.arcs)
    assert len(ct.arcs) == 3


def test_shell_inner_surface_dies_and_is_a_representative():
    n = 30
    x, y, z = _grid(n)
    vol = Volume(np.abs(np.sqrt(x * x + y * y + z * z) - 7.0).astype(np.float32))
    iso = [1.0, 2.5, 4.0, 5.5, 8.0, 9.5, 11.0]
    counts, ct = _tree([vol] * len(iso), iso)
    assert counts == [2, 2, 2, 2, 1, 1, 1]
    inner = [node for node in ct.representatives if node[0] == 3]
    assert len(inner) == 1 and ct.events[inner[0]] == "death"
    assert sorted(node[0] for node in ct.representatives) == [0, 0, 3, 6]


def test_time_series_birth_and_merge_from_overlap():
    n = 24
    x, y, z = _grid(n)
    vols, iso = [], 0.5
    for t in range(6):
        f = np.exp(-((x + 5) ** 2 + y * y + z * z) / 10.0)
        if t >= 2:  # a second blob is born at t = 2 and moves into the first
            c = 6.0 - 2.2 * (t - 2)
            f = np.maximum(f, np.exp(-((x - c) ** 2 + y * y + z * z) / 10.0))
        vols.append(Volume(f.astype(np.float32)))
    counts, ct = _tree(vols, [iso] * 6)
    assert counts[:2] == [1, 1] and counts[2] == 2 and counts[-1] == 1
    born = [node for node, why in ct.events.items() if why == "birth"]
    assert born and born[0][0] == 2
    assert any(why.startswith("merge") for why in ct.events.values())


def test_distorted_sphere_contour_tree_is_the_two_ends():
    vol = datasets.distorted_sphere(32)
    lo, hi = vol.finite_range
    iso = list(np.linspace(lo, hi, 10)[1:-1])
    counts, ct = _tree([vol] * len(iso), iso)
    assert counts == [1] * len(iso)
    assert ct.representatives == [(0, 0), (len(iso) - 1, 0)]


def test_similarity_map_and_its_representatives():
    vol = two_blobs()
    iso = [0.2, 0.25, 0.3, 0.6, 0.65]
    sim = baselines.similarity_map(baselines.distance_fields([vol] * 5, iso))
    assert sim.shape == (5, 5)
    assert np.allclose(np.diag(sim), 1.0) and np.allclose(sim, sim.T)
    assert sim[0, 1] > sim[0, 4]               # neighbours are more alike than far levels
    # two blocks of alike levels: one representative from each
    i, j = np.indices((6, 6))
    block = np.where(i // 3 == j // 3, 1.0 - 0.1 * np.abs(i - j), 0.1)
    first_two = baselines.similarity_representatives(block, 2)
    assert {first_two[0] // 3, first_two[1] // 3} == {0, 1}
    assert first_two[0] in (1, 4)               # the middle of a block is its most representative
    assert len(baselines.similarity_representatives(block, 99)) == 6


def test_select_method_returns_the_baseline_as_the_selection(small_params):
    kw = dict(epsilon=2.0, levels=6, jobs=1, **small_params)
    ct = pcsel.select("distorted-sphere", method="contour-tree", **kw)
    assert ct.representatives == [(0, 0), (5, 0)] == ct.baselines["contour-tree"]
    assert ct.parameters["method"] == "contour-tree"
    own = pcsel.select("distorted-sphere", **kw)
    assert ct.baselines["pcsel"] == own.representatives
    assert own.baselines["contour-tree"] == [(0, 0), (5, 0)]
    sm = own.baselines["similarity-map"]
    assert len({lv for lv, _ in sm}) == len({lv for lv, _ in own.representatives})
    with pytest.raises(ParameterError, match="method"):
        pcsel.select("distorted-sphere", method="nope", **kw)


def test_contour_tree_needs_volumes_similarity_map_does_not():
    rng = np.random.default_rng(0)
    levels = [rng.normal(size=(60, 3)) * (1 + 0.2 * i) for i in range(4)]
    with pytest.raises(ParameterError, match="contour-tree"):
        pcsel.select(levels, epsilon=0.5, method="contour-tree", jobs=1)
    sel = pcsel.select(levels, epsilon=0.5, method="similarity-map", jobs=1)
    assert "contour-tree" not in sel.baselines
    assert sel.representatives == sel.baselines["similarity-map"]


# ----------------------------------------------------------------------------- reference implementation
# The straightforward baselines as first written (one ``ndimage.label`` of each side per level, overlaps
# by ``np.unique`` over whole volumes, one distance field per level, one joint histogram per pair): the
# fast implementation in pcsel.baselines must give exactly the same relations, arcs, events and
# representatives, and the same similarity map.

_REF_UPPER = ndimage.generate_binary_structure(3, 3)
_REF_LOWER = ndimage.generate_binary_structure(3, 1)


def _ref_regions(volume, isovalue):
    data = np.asarray(volume.data)
    finite = np.isfinite(data)
    upper = finite & (data > isovalue)
    lower = finite & ~upper
    return ndimage.label(upper, structure=_REF_UPPER)[0], ndimage.label(lower, structure=_REF_LOWER)[0]


def _ref_majority(labels):
    labels = labels[labels > 0]
    return 0 if labels.size == 0 else int(np.bincount(labels).argmax())


def _ref_sides(volume, isovalue, comp, lab_u, lab_l):
    v = comp.vertices[:, ::-1] if volume.axes == "zyx" else comp.vertices
    idx = (v - np.asarray(volume.origin)) / np.asarray(volume.spacing)
    shape = np.asarray(volume.data.shape) - 1
    lo = np.clip(np.floor(idx + 1e-9).astype(np.int64), 0, shape)
    hi = np.clip(np.ceil(idx - 1e-9).astype(np.int64), 0, shape)
    data = np.asarray(volume.data)
    up_is_lo = data[lo[:, 0], lo[:, 1], lo[:, 2]] > isovalue
    up = np.where(up_is_lo[:, None], lo, hi)
    dn = np.where(up_is_lo[:, None], hi, lo)
    return (_ref_majority(lab_u[up[:, 0], up[:, 1], up[:, 2]]),
            _ref_majority(lab_l[dn[:, 0], dn[:, 1], dn[:, 2]]))


def _ref_overlaps(a, b):
    both = (a > 0) & (b > 0)
    if not both.any():
        return set()
    m = int(b.max()) + 1
    return {(int(c) // m, int(c) % m) for c in np.unique(a[both].astype(np.int64) * m + b[both])}


def ref_contour_tree(volumes, isovalues, components):
    n = len(components)
    sides, labels = [], []
    for i in range(n):
        if not components[i]:
            sides.append([])
            labels.append(None)
            continue
        lab_u, lab_l = _ref_regions(volumes[i], float(isovalues[i]))
        sides.append([_ref_sides(volumes[i], float(isovalues[i]), c, lab_u, lab_l) for c in components[i]])
        labels.append((lab_u, lab_l))
    relations = []
    for i in range(n - 1):
        if labels[i] is None or labels[i + 1] is None:
            continue
        over_u = _ref_overlaps(labels[i][0], labels[i + 1][0])
        over_l = _ref_overlaps(labels[i][1], labels[i + 1][1])
        for k, (a, b) in enumerate(sides[i]):
            for k2, (a2, b2) in enumerate(sides[i + 1]):
                if a and b and a2 and b2 and (a, a2) in over_u and (b, b2) in over_l:
                    relations.append(((i, k), (i + 1, k2)))
    succ, pred = {}, {}
    for s, t in relations:
        succ.setdefault(s, []).append(t)
        pred.setdefault(t, []).append(s)

    def regular(s, t):
        return len(succ.get(s, ())) == 1 and len(pred.get(t, ())) == 1

    arcs = []
    for node in [(i, k) for i in range(n) for k in range(len(components[i]))]:
        p = pred.get(node, [])
        if len(p) == 1 and regular(p[0], node):
            continue
        arc = [node]
        while len(succ.get(arc[-1], ())) == 1 and regular(arc[-1], succ[arc[-1]][0]):
            arc.append(succ[arc[-1]][0])
        arcs.append(arc)
    events = {}
    first = min((i for i in range(n) if components[i]), default=0)
    last = max((i for i in range(n) if components[i]), default=0)
    for arc in arcs:
        head, tail = arc[0], arc[-1]
        p = pred.get(head, [])
        events[head] = ("first" if head[0] == first else "birth") if not p else ("merge" if len(p) > 1 else "split")
        s = succ.get(tail, [])
        why = ("last" if tail[0] == last else "death") if not s else ("splits" if len(s) > 1 else "joins")
        events[tail] = events[head] + "+" + why if tail == head else why
    reps = sorted({a[0] for a in arcs} | {a[-1] for a in arcs})
    return relations, arcs, events, reps


def ref_distance_fields(volumes, isovalues, max_voxels=40 ** 3):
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


def ref_similarity_map(fields, bins=128):
    fields = np.asarray(fields, dtype=np.float64)
    top = float(fields.max()) if fields.size else 0.0
    if top <= 0:
        return np.zeros((fields.shape[0], fields.shape[0]))
    q = np.minimum((fields / top * bins).astype(np.int64), bins - 1)
    L, m = q.shape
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


def _sweep(vol, count, lo=None, hi=None):
    flo, fhi = vol.finite_range
    lo = flo if lo is None else lo
    hi = fhi if hi is None else hi
    return [vol] * count, [lo + (i + 1) * (hi - lo) / (count + 1) for i in range(count)]


def _nan_blob():
    f = np.array(datasets.gauss_blob(28).data, dtype=np.float32)
    f[:, 11:13, :] = np.nan                   # a NaN wall cuts the blobs
    f[3, 4, 5] = np.inf
    return Volume(f)


def _series():
    x, y, z = _grid(24)
    vols = []
    for t in range(6):
        f = np.exp(-((x + 5) ** 2 + y * y + z * z) / 10.0)
        if t >= 2:
            c = 6.0 - 2.2 * (t - 2)
            f = np.maximum(f, np.exp(-((x - c) ** 2 + y * y + z * z) / 10.0))
        vols.append(Volume(f.astype(np.float32)))
    return vols, [0.5] * 6


def _shell():
    x, y, z = _grid(30)
    return Volume(np.abs(np.sqrt(x * x + y * y + z * z) - 7.0).astype(np.float32))


CASES = {
    "distorted-sphere": lambda: _sweep(datasets.distorted_sphere(24), 10),
    "gauss-blob": lambda: _sweep(datasets.gauss_blob(32), 14),
    "bucky-ball": lambda: _sweep(datasets.bucky_ball(36), 12, 0.3, 0.95),
    "bucky-ball-full": lambda: _sweep(datasets.bucky_ball(32), 9),
    "rayleigh-taylor": lambda: _sweep(datasets.rayleigh_taylor((24, 20, 40)), 16),
    "two-blobs": lambda: ([two_blobs()] * 9, list(np.linspace(0.02, 0.7, 9))),
    "shell": lambda: ([_shell()] * 7, [1.0, 2.5, 4.0, 5.5, 8.0, 9.5, 11.0]),
    "nan-wall": lambda: _sweep(_nan_blob(), 10),
    "uint8": lambda: _sweep(Volume((np.asarray(datasets.gauss_blob(24).data) * 250).astype(np.uint8)), 8),
    "zyx-spacing": lambda: _sweep(Volume(np.asarray(datasets.gauss_blob(24).data)[:, :20, :22], (2.0, 1.0, 0.5),
                                         (3.0, -1.0, 2.0), axes="zyx"), 9),
    "descending": lambda: tuple(reversed(x) for x in _sweep(datasets.gauss_blob(24), 9)),
    "time-series": _series,
    "5jets": lambda: (datasets.five_jets(20, 4), [0.5] * 4),
    "noise": lambda: _sweep(Volume(_noise((14, 15, 16), 0.8, 5, nan=0.002)), 7),  # ambiguous faces, ties
}


@pytest.fixture(scope="module", params=sorted(CASES))
def case(request):
    volumes, isovalues = CASES[request.param]()
    volumes, isovalues = list(volumes), [float(v) for v in isovalues]
    comps = [level_components(v, iso, 0.0)[0] for v, iso in zip(volumes, isovalues)]
    return request.param, volumes, isovalues, comps


def test_contour_tree_equals_the_reference(case):
    _, volumes, isovalues, comps = case
    ct = baselines.contour_tree(volumes, isovalues, comps)
    relations, arcs, events, reps = ref_contour_tree(volumes, isovalues, comps)
    assert ct.representatives == reps
    assert ct.relations == relations and ct.arcs == arcs and ct.events == events


def test_similarity_map_equals_the_reference(case):
    _, volumes, isovalues, _ = case
    fields = baselines.distance_fields(volumes, isovalues)
    ref_fields = ref_distance_fields(volumes, isovalues)
    assert np.array_equal(fields, ref_fields)
    sim, ref = baselines.similarity_map(fields), ref_similarity_map(ref_fields)
    assert np.allclose(sim, ref, rtol=0, atol=1e-12)
    for count in (1, 2, 3, len(isovalues)):
        assert (baselines.similarity_representatives(sim, count)
                == baselines.similarity_representatives(ref, count))


# ----------------------------------------------------------------------------- the sweep's regions

def _noise(shape, sigma, seed, nan=0.0):
    from scipy.ndimage import gaussian_filter

    rng = np.random.default_rng(seed)
    f = rng.standard_normal(shape)
    f = (gaussian_filter(f, sigma) if sigma else f).astype(np.float32)
    if nan:
        f[rng.random(shape) < nan] = np.nan
    return f


NOISE = {
    "white": lambda: _noise((9, 10, 11), 0, 1),          # every voxel its own piece: saddles everywhere
    "smooth-nan": lambda: _noise((20, 18, 22), 1.0, 2, nan=0.01),
    "gauss-blob": lambda: np.asarray(datasets.gauss_blob(20).data),
    "rayleigh-taylor": lambda: np.asarray(datasets.rayleigh_taylor((16, 16, 24)).data),
}


@pytest.mark.parametrize("name", sorted(NOISE))
@pytest.mark.parametrize("block", [None, 2, 1])
def test_sweep_regions_are_the_ndimage_labels_of_every_level(name, block, monkeypatch):
    """Voxel by voxel, and numbered alike: the sweep's regions are ndimage.label's of every level."""
    data = NOISE[name]()
    if block:  # labelling blocks / scan slabs of `block` slices: pieces cut at block boundaries
        monkeypatch.setattr(baselines, "_BLOCK_VOXELS", block * data.shape[1] * data.shape[2])
        monkeypatch.setattr(baselines, "_SCAN_VOXELS", data.shape[1] * data.shape[2])
    finite = np.isfinite(data)
    lo, hi = float(np.nanmin(data)), float(np.nanmax(data))
    iso = [lo + (i + 1) * (hi - lo) / 9 for i in range(8)]
    pieces, band, face, diagonal = baselines._pieces(data, iso)
    assert band[pieces][finite].min() >= 1 and not pieces[~finite].any()
    for side, structure in (("upper", _REF_UPPER), ("lower", _REF_LOWER)):
        seen = []
        for i, reg, key in baselines._sweep_regions(band, face, diagonal, len(iso), side):
            above = finite & (data > iso[i])
            ref = ndimage.label(above if side == "upper" else finite & ~above, structure=structure)[0]
            assert np.array_equal(reg[pieces] + 1, ref), (side, i)
            assert np.array_equal(key, [pieces.ravel()[np.flatnonzero(ref.ravel() == r)[0]]
                                        for r in range(1, ref.max() + 1)])
            seen.append(i)
        assert seen == (list(range(len(iso)))[::-1] if side == "upper" else list(range(len(iso))))


@pytest.mark.parametrize("name", ["rayleigh-taylor", "bucky-ball", "nan-wall", "gauss-blob", "zyx-spacing"])
def test_contour_tree_across_block_boundaries_equals_the_reference(name, monkeypatch):
    volumes, isovalues = CASES[name]()
    volumes, isovalues = list(volumes), [float(v) for v in isovalues]
    comps = [level_components(v, iso, 0.0)[0] for v, iso in zip(volumes, isovalues)]
    shape = volumes[0].data.shape
    monkeypatch.setattr(baselines, "_BLOCK_VOXELS", 3 * shape[1] * shape[2])
    monkeypatch.setattr(baselines, "_SCAN_VOXELS", 2 * shape[1] * shape[2])
    ct = baselines.contour_tree(volumes, isovalues, comps)
    relations, arcs, events, reps = ref_contour_tree(volumes, isovalues, comps)
    assert (ct.relations, ct.arcs, ct.events, ct.representatives) == (relations, arcs, events, reps)


def test_numpy_isovalues_compare_like_python_floats():
    """float32 data against np.float64 isovalues: compared as float(isovalue), as the reference does."""
    f = np.asarray(datasets.gauss_blob(20).data, dtype=np.float32).copy()
    iso = [np.float64(v) for v in np.linspace(0.1, 0.7, 7)]
    f[f.shape[0] // 2] = np.float32(iso[3])  # a slice of values equal to an isovalue in float32
    vol = Volume(f)
    comps = [level_components(vol, float(v), 0.0)[0] for v in iso]
    ct = baselines.contour_tree([vol] * len(iso), iso, comps)
    assert (ct.relations, ct.arcs, ct.events, ct.representatives) == ref_contour_tree([vol] * len(iso), iso, comps)


def test_majority_rows_ties_go_to_the_smallest_label():
    rng = np.random.default_rng(3)
    for n_rows in (1, 3, 5_000_000):  # the last one takes the sort-based path
        for _ in range(30 if n_rows < 100 else 3):
            rows = np.sort(rng.integers(0, min(n_rows, 4), rng.integers(0, 30)))
            labels = rng.integers(0, 5, rows.size) * rng.integers(1, 4)
            got = baselines._majority_rows(rows, labels, n_rows)
            for r in range(min(n_rows, 4)):
                mine = labels[(rows == r) & (labels > 0)]
                assert got[r] == (np.bincount(mine).argmax() if mine.size else 0)


def test_time_series_of_different_shapes_is_a_one_line_error():
    a, b = Volume(np.asarray(datasets.gauss_blob(16).data)), Volume(np.asarray(datasets.gauss_blob(18).data))
    comps = [level_components(v, 0.3, 0.0)[0] for v in (a, b)]
    with pytest.raises(ParameterError, match="differ in shape"):
        baselines.contour_tree([a, b], [0.3, 0.3], comps)
    with pytest.raises(ParameterError, match="Volume"):
        baselines.contour_tree([np.asarray(a.data)] * 2, [0.3, 0.3], comps)
    with pytest.raises(ParameterError, match="one entry per level"):
        baselines.contour_tree([a], [0.3, 0.3], comps)
