"""Adaptive isovalues (``levels="auto"``): a coarse grid, refined where surfaces change or topology does.

A uniform sweep spends its levels evenly; the surfaces do not change evenly.
``levels="auto"`` starts from a coarse uniform grid (``grid_levels``, default
16, spaced as ``levels`` would be) and inserts isovalues, each the midpoint
of two consecutive levels, round by round until nothing asks for one or the
budget (``max_levels`` levels in all, default 128) is spent. Two things ask:

- **change** -- two consecutive levels with the same number of components
  whose matched components lie more than epsilon apart (the largest
  two-sided Hausdorff distance of a matched pair, vertices to the other
  mesh's triangles, Open3D's ``RaycastingScene``).
  Components are matched as Sec. 5 matches them (pairs sorted by distance,
  added greedily), with that Hausdorff distance as the pair's distance, each
  evaluated only when the greedy order reaches it (a bounding-box bound
  orders the rest).
- **event** -- two consecutive levels whose component counts differ (a
  split, a merge, a birth or a death): bisected until the interval is at
  most ``event_tolerance`` (a fraction of the value range, default 0.005)
  wide, so the last surface before the event and the first after it are
  both levels.

Neither splits an interval narrower than the event tolerance (a jump in the
surfaces, like the distorted sphere's kink, is bracketed like an event).
Each round inserts one midpoint per open interval -- events first, then the
largest changes -- and extracts them together (one ``levels`` stage call
each, in parallel, cached per isovalue: an isovalue seen before, by any run
on the same input, is read back, so a run that refines further reuses every
level it already has). Every inserted isovalue is a level of the result;
``levels[].why`` in ``selection.json`` records why (``grid``, ``change``,
``event``). Matching and refinement then run on these levels as on any
others.

Only volumes swept over isovalues take auto levels (a time series' levels
are its time steps, a folder of surfaces has no isovalues). What it does not
see: two events between consecutive levels that leave the count as it was
(a birth and a death, a split and a merge), unless the surfaces' change
flags the interval. The search holds the meshes of its levels in memory
(and one Open3D scene per compared component) until it ends.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass, field, replace

__all__ = ["AutoLevels", "auto_levels", "search", "matched_hausdorff", "WHY", "GRID_LEVELS", "MAX_LEVELS",
           "EVENT_TOLERANCE"]

#: Why a level is there: the starting grid, a change in its neighbours' surfaces, a topology event.
WHY = ("grid", "change", "event")
#: Levels of the starting uniform grid.
GRID_LEVELS = 16
#: Levels in all (grid included).
MAX_LEVELS = 128
#: Width, as a fraction of the value range, to which events are bracketed.
EVENT_TOLERANCE = 0.005


@dataclass(frozen=True, eq=False)
class AutoLevels:
    """The levels an adaptive search chose.

    Attributes
    ----------
    input : InputSet
        The input with these levels (as if given as ``isovalues``).
    area_floor : float
        ``min_area`` used (world units).
    level_keys : list of str or None
        Cache key of every level (None entries without a cache).
    built : list of (components, dropped areas, notes)
        Every level's ``levels`` stage result, in level order.
    why : list of str
        Every level's reason (:data:`WHY`).
    rounds : int
        Insertion rounds run.
    open : int
        Intervals that still asked for a level when the budget ran out (0: it converged).
    notes : list of str
    """

    input: object
    area_floor: float
    level_keys: list
    built: list
    why: list
    rounds: int
    open: int = 0
    notes: list = field(default_factory=list)

    @property
    def values(self) -> list[float]:
        return list(self.input.values)


def _surfaces(comps) -> list:
    from .deviation import Surface

    return [Surface(c) for c in comps]


def _to(surface, points) -> float:
    """Largest distance from ``points`` to ``surface``'s triangles (Open3D, float32: to ~1e-5 of the extent)."""
    import numpy as np
    import open3d as o3d

    if surface.is_cloud:
        return float(surface.distances(points).max())
    q = np.ascontiguousarray(points - surface.centre, dtype=np.float32)
    return float(surface.scene.compute_distance(o3d.core.Tensor(q)).numpy().max())


def _hausdorff(a, b) -> float:
    """Two-sided Hausdorff distance between two meshes (:class:`pcsel.deviation.Surface`): every vertex
    to the other's triangles."""
    if a.vertices.shape[0] == 0 or b.vertices.shape[0] == 0:
        return float("inf")
    return max(_to(b, a.vertices), _to(a, b.vertices))


def _box_bound(a, b) -> float:
    """A lower bound of :func:`_hausdorff`: the extreme vertex of one along an axis is within the distance
    of the other, whose extreme along that axis is at least as far out."""
    import numpy as np

    lo = np.abs(a.vertices.min(axis=0) - b.vertices.min(axis=0))
    hi = np.abs(a.vertices.max(axis=0) - b.vertices.max(axis=0))
    return float(max(lo.max(), hi.max())) * (1.0 - 1e-12)


def matched_hausdorff(A, B, distance=_hausdorff, bound=_box_bound) -> list[tuple[int, int, float]]:
    """Greedy matching (Sec. 5's rule: pairs by ``(d, s, t)``, each side used once) on ``distance``.

    ``A``, ``B``: the components of two levels (anything ``distance`` takes). A pair's
    distance is computed only when the greedy order reaches it: every pair waits in a heap
    under ``bound`` (a lower bound of ``distance``), is evaluated when it comes first and
    put back under its exact value, and an exact pair that comes first is added (if both its
    sides are free). The result is the matching of the full sorted table.

    Returns
    -------
    list of (s, t, d)
        In the order added; ``min(len(A), len(B))`` pairs.
    """
    n, m = len(A), len(B)
    heap = [(bound(A[s], B[t]), s, t, False) for s in range(n) for t in range(m)]
    heapq.heapify(heap)
    used_s, used_t, out = set(), set(), []
    while heap and len(out) < min(n, m):
        d, s, t, exact = heapq.heappop(heap)
        if s in used_s or t in used_t:
            continue
        if not exact:
            heapq.heappush(heap, (distance(A[s], B[t]), s, t, True))
            continue
        used_s.add(s)
        used_t.add(t)
        out.append((s, t, d))
    return out


@dataclass
class _Level:
    value: float
    why: str
    result: tuple
    key: str | None
    _surfaces: list | None = None

    @property
    def count(self) -> int:
        return len(self.result[0])

    @property
    def surfaces(self) -> list:
        if self._surfaces is None:
            self._surfaces = _surfaces(self.result[0])
        return self._surfaces


def search(ex, source, opts, area_floor_of, ship=None) -> AutoLevels:
    """The adaptive levels of ``source`` for the options ``opts`` (``opts.levels.levels == "auto"``).

    Parameters
    ----------
    ex : pcsel.executor.Executor
        Runs the ``levels`` stage calls (cache, workers).
    source
        What :func:`pcsel.select` was given.
    opts : pcsel.options.Options
    area_floor_of : callable (InputSet) -> float
        The ``min_area`` of the run for the resolved input.
    ship : callable, optional
        :meth:`pcsel.executor.Executor.memo_map`'s ``ship`` for level calls.

    Raises
    ------
    ParameterError
        Naming 'levels' when the input is not a volume swept over isovalues.
    """
    from .cache import stage_key
    from .errors import ParameterError
    from .inputs import VolumeLevel, resolve_input
    from .options import LevelOptions

    lv = opts.levels
    grid = LevelOptions(levels=lv.grid_levels, value_range=lv.value_range, isovalues=lv.isovalues,
                        isovalue=lv.isovalue, min_area=lv.min_area)
    inp = resolve_input(source, grid, opts.read)
    if inp.kind != "isovalues":  # resolve_input refuses levels for the others already; kept as a guard
        raise ParameterError(f"The 'levels' parameter of select can be 'auto' only for a volume swept over "
                             f"isovalues; the input is {inp.kind}.")
    values = list(inp.values)
    step = (values[-1] - values[0]) / (len(values) - 1)
    width = (values[-1] - values[0]) + 2 * step  # the swept range: values lie at lo + (i + 1) step
    tol = lv.event_tolerance * width
    eps = opts.refine.epsilon * inp.unit
    area_floor = area_floor_of(inp)
    volume = inp.volumes()[0]
    levels: dict[float, _Level] = {}

    def extract(batch: list[tuple[float, str]], fps=None) -> None:
        vals = [v for v, _ in batch]
        if ex.cache is not None and fps is None:
            fps = resolve_input(source, LevelOptions(isovalues=vals, min_area=lv.min_area), opts.read).fingerprints()
        keys = [stage_key("levels", level=fp, min_area=area_floor) if fp else None
                for fp in (fps or [None] * len(vals))]
        results = ex.memo_map("levels", "surfaces", keys, [(VolumeLevel(volume, v), area_floor) for v in vals],
                              done0=len(levels), total=len(levels) + len(vals), ship=ship)
        for (v, why), key, res in zip(batch, keys, results):
            levels[v] = _Level(v, why, res, key)

    extract([(v, "grid") for v in values], inp.fingerprints() if ex.cache is not None else None)
    change: dict[tuple[float, float], float] = {}  # (a, b) -> largest matched Hausdorff distance

    def changed(a: _Level, b: _Level) -> float:
        if (a.value, b.value) not in change:
            pairs = matched_hausdorff(a.surfaces, b.surfaces)
            change[(a.value, b.value)] = max((d for _, _, d in pairs), default=0.0)
        return change[(a.value, b.value)]

    rounds = still_open = 0
    while True:
        vals = sorted(levels)
        events, changes = [], []
        for a, b in zip(vals, vals[1:]):
            mid = 0.5 * (a + b)
            if b - a <= tol or not a < mid < b:
                continue
            la, lb = levels[a], levels[b]
            if la.count != lb.count:
                events.append(mid)
            else:
                d = changed(la, lb)
                if d > eps:
                    changes.append((-d, mid))
        room = lv.max_levels - len(levels)
        changes.sort()
        batch = [(m, "event") for m in events] + [(m, "change") for _, m in changes]
        if not batch or room <= 0:
            still_open = len(batch)
            break
        extract(batch[:room])
        rounds += 1
    for lvl in levels.values():  # the scenes were for the search only
        lvl._surfaces = None

    vals = sorted(levels)
    keys = [levels[v].key for v in vals]
    notes = list(inp.notes)
    if still_open:
        notes.append(f"levels 'auto' stopped at max_levels {lv.max_levels} with {still_open} interval(s) still "
                     f"asking for a level (raise max_levels, or epsilon, to refine them).")

    def fingerprints():
        return resolve_input(source, LevelOptions(isovalues=vals, min_area=lv.min_area), opts.read).fingerprints()

    final = replace(inp, values=list(vals), sources=[f"isovalue {v:.6g}" for v in vals],
                    builders=[VolumeLevel(volume, v) for v in vals], isovalues=list(vals), notes=notes,
                    _fingerprints=fingerprints, _volumes=lambda: [volume] * len(vals))
    return AutoLevels(final, area_floor, keys if ex.cache is not None else [None] * len(vals),
                      [levels[v].result for v in vals], [levels[v].why for v in vals], rounds, still_open,
                      notes)


def auto_levels(source, *, epsilon: float, grid_levels: int | None = None, max_levels: int | None = None,
                event_tolerance: float | None = None, value_range=None, min_area: float | None = None,
                spacing=None, cache=None, jobs: int | None = 1, progress=None, reuse=None) -> AutoLevels:
    """The isovalues ``levels="auto"`` chooses for ``source`` (no sampling, matching or refinement).

    Parameters as :func:`pcsel.select`; ``epsilon`` in its units (cells for volumes).

    Returns
    -------
    AutoLevels
        ``.values`` and ``.why`` are what a :func:`pcsel.select` run with the same
        parameters uses.
    """
    from .options import Options, RunOptions
    from .pipeline import MIN_AREA_CELLS

    opts = Options.from_kwargs(epsilon=epsilon, levels="auto", grid_levels=grid_levels, max_levels=max_levels,
                               event_tolerance=event_tolerance, value_range=value_range, min_area=min_area,
                               spacing=spacing)
    run = RunOptions(cache=cache, jobs=jobs, progress=progress, reuse=reuse)

    def floor(inp):
        return MIN_AREA_CELLS * inp.cell_area if opts.levels.min_area is None else opts.levels.min_area

    with run.executor() as ex:
        return search(ex, source, opts, floor)
