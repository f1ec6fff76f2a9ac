"""Refining a path into sub-paths whose ends are the representatives (Sec. 6).

A *window* ``[f, l]`` of a path is accepted when every intermediate node
``o`` is within ``epsilon`` (Hausdorff) of the MCF interpolate between the
dense clouds of ``f`` and ``l`` evaluated at ``t_o`` (see
:func:`pcsel.interpolation.interpolation_parameter`).

``greedy`` (the paper's "Subdivide Paths", the default): start with
``l = f + 2``; while the window passes, ``l += 1``; when it fails, the
sub-path ``[f, l - 1]`` (which passed) is accepted and the next window starts
at ``f = l - 1``. At the path's end the last window is accepted.

``split`` (Sec. 3's description): test the whole path, split it at the worst
node when it fails, and recurse on both halves.

``optimal`` (beyond the paper): the fewest representatives, both ends
included, such that every dropped node lies within ``epsilon`` of the
interpolation between the two kept nodes around it -- a shortest path over
the feasible windows (window ``[f, l]`` is feasible iff every ``o`` in
``(f, l)`` is within ``epsilon``). Ties go to the solution whose largest
deviation is smallest (then to the greedy's segments, then to the first
found). See :func:`_optimal` for how windows are tested lazily and pruned,
and what the pruning guarantees.

Every way, every node that is not a segment end lies within ``epsilon`` of
the interpolation between the two representatives around it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from .errors import ParameterError
from .hausdorff import CloudTrees
from .interpolation import interpolate, interpolation_parameter
from .transport import TransportPlan, transport_plan
from .options import REFINEMENTS

__all__ = ["Segment", "refine", "refine_path", "window_radius", "chunk_starts", "join_chunks", "REFINEMENTS",
           "OPTIMAL_MAX_FAILURES"]

#: ``optimal``: after this many consecutive infeasible windows from one start, longer windows from that
#: start are not tried (a heuristic bound: feasibility is not monotone in the window's length).
#: None tries every window no proof excludes: the exact optimum.
OPTIMAL_MAX_FAILURES: int | None = 3

#: ``greedy`` on several workers: the fewest nodes a chunk of a path's walk starts with (:func:`chunk_starts`).
MIN_CHUNK = 4


PlanFn = Callable[[int, int], TransportPlan]
DeviationFn = Callable[[int, np.ndarray], float]
#: ``(f, l, o, t, bound) -> deviation`` of node ``o`` from window ``[f, l]``'s interpolate at ``t``;
#: with a ``bound`` it may return any value above the bound once the deviation is known to exceed it.
WindowDeviationFn = Callable[[int, int, int, float, "float | None"], float]


@dataclass(frozen=True)
class Segment:
    """An accepted sub-path, by positions along its path.

    Attributes
    ----------
    start, end : int
        Positions of the two representatives that bound the sub-path.
    deviations : tuple of float
        Hausdorff distance between each intermediate node (``start + 1`` ..
        ``end - 1``) and its interpolate.
    """

    start: int
    end: int
    deviations: tuple[float, ...] = ()

    @property
    def max_deviation(self) -> float:
        """Largest deviation inside the segment (0 when it has no interior)."""
        return max(self.deviations, default=0.0)


def _parameter(f: int, l: int, o: int, areas) -> float:
    return interpolation_parameter(areas[f], areas[o], areas[l], (o - f) / (l - f))


def _value(d) -> tuple[float, bool]:
    """``(value, exact)`` of what a window deviation returned: a float (exact) or a Deviation."""
    if hasattr(d, "exact"):
        return float(d.value), bool(d.exact)
    return float(d), True


def _window(f: int, l: int, areas, epsilon: float, window_deviation: WindowDeviationFn,
            stop_early: bool) -> tuple[bool, list[float]]:
    """Test window ``[f, l]``; return (passed, deviations of the nodes tested).

    With ``stop_early`` the first node above ``epsilon`` ends the test, and
    the deviation function may return bounds that decide it (a lower bound
    above ``epsilon``, an upper bound within it): :func:`_exact` replaces
    those of a window that becomes a segment. It then tests node ``l - 1``
    first: the greedy grows a window by one node, and the node that was its
    end is where it most often fails (on the surface measure a probe then
    rejects the window before its motion is computed). The decision is the
    same in any order; the deviations come back in path order (of a failed
    window: those of the nodes tested).
    """
    devs: dict = {}
    ok = True
    bound = epsilon if stop_early else None
    order = range(f + 1, l)
    if stop_early and l - f > 2:  # the newest node first: a window grown by one most often fails there
        order = [l - 1, *range(f + 1, l - 1)]
    for o in order:
        d = window_deviation(f, l, o, _parameter(f, l, o, areas), bound)
        devs[o] = d
        if _value(d)[0] > epsilon:
            ok = False
            if stop_early:
                break
    return ok, [devs[o] for o in range(f + 1, l) if o in devs]


def _exact(f: int, l: int, devs: list, areas, epsilon: float, window_deviation: WindowDeviationFn) -> Segment:
    """Segment ``[f, l]`` with the exact deviation of every node (bounds are computed again, unbounded)."""
    values = []
    for o, d in zip(range(f + 1, l), devs):
        value, exact = _value(d)
        if not exact:
            value, exact = _value(window_deviation(f, l, o, _parameter(f, l, o, areas), None))
        values.append(value)
    return Segment(f, l, tuple(values))


def refine_path(clouds: Sequence[np.ndarray], areas: Sequence[float], epsilon: float, *,
                method: str = "greedy", plan_fn: PlanFn | None = None,
                deviation_fn: DeviationFn | None = None,
                window_deviation: WindowDeviationFn | None = None,
                max_failures: int | None = OPTIMAL_MAX_FAILURES,
                max_window: int | None = None, start: int = 0, until=None) -> list[Segment]:
    """Subdivide one path into segments whose ends represent it within ``epsilon``.

    Parameters
    ----------
    clouds : sequence of (N_k, 3) float64 ndarray
        Dense cloud of every node along the path, in path order.
    areas : sequence of float
        Surface area of every node (for the interpolation parameter).
    epsilon : float
        Hausdorff tolerance, in the clouds' length unit.
    method : {"greedy", "split", "optimal"}
        Subdivision scheme (see the module docstring).
    plan_fn : callable (f, l) -> TransportPlan, optional
        Optimal plan between nodes ``f`` and ``l``; lets the caller cache and
        warm-start. Defaults to :func:`pcsel.transport.transport_plan`.
    deviation_fn : callable (o, points) -> float, optional
        Hausdorff distance between node ``o`` and an interpolate; defaults to
        :func:`pcsel.hausdorff.hausdorff` against ``clouds[o]``, with the
        k-d tree of each node kept across windows (:class:`~pcsel.hausdorff.CloudTrees`).
        This is the ``samples`` deviation: the interpolated cloud is
        :func:`pcsel.interpolation.interpolate` of ``plan_fn(f, l)`` at ``t``.
    window_deviation : callable (f, l, o, t, bound) -> float, optional
        Any other deviation of node ``o`` from the interpolation of window
        ``[f, l]`` at ``t`` (e.g. :mod:`pcsel.deviation`'s surface measure);
        replaces ``plan_fn`` and ``deviation_fn``. ``bound`` is epsilon when
        the window stops at its first failing node (greedy), None when every
        value must be exact (split).
    max_failures, max_window : int or None
        ``optimal`` only: stop trying longer windows from a start after
        ``max_failures`` consecutive infeasible ones, and never try windows
        longer than ``max_window`` steps (None: no bound; both None give the
        exact optimum). See :func:`_optimal`.
    start, until : int, and int or collection of int or None
        ``greedy`` only: walk from node ``start`` (not 0) and stop at the
        first segment start at or past ``until`` (or in it, a collection) --
        one chunk of a walk split over several workers (:func:`join_chunks`).

    Returns
    -------
    list of Segment
        Consecutive segments covering the path; a path of one node gives one
        segment ``(0, 0)``. With ``start`` or ``until``: those of the chunk.

    Notes
    -----
    Sec. 6, "Subdivide Paths".
    """
    n = len(clouds)
    if len(areas) != n:
        raise ParameterError(f"The 'areas' parameter of refine_path must have one area per cloud ({n}). "
                             f"Got {len(areas)} instead.")
    if n == 0:
        return []
    if n == 1:
        return [Segment(0, 0)]
    chunked = start != 0 or until is not None
    if chunked and (method != "greedy" or not 0 <= int(start) < n):
        raise ParameterError(f"The 'start' and 'until' parameters of refine_path are for method 'greedy' and "
                             f"a start in 0..{n - 1}. Got method {method!r}, start {start!r} instead.")
    if window_deviation is None:
        window_deviation = _samples_deviation(clouds, plan_fn, deviation_fn)
    args = (areas, float(epsilon), window_deviation)
    if method == "greedy":
        return _greedy(n, *args, start=int(start), until=until)
    if method == "split":
        return _split(0, n - 1, *args)
    if method == "optimal":
        return _optimal(n, *args, max_failures=max_failures, max_window=max_window)
    raise ParameterError(f"The 'method' parameter of refine_path must be one of "
                         f"{', '.join(repr(m) for m in REFINEMENTS)}. Got {method!r} instead.")


def _samples_deviation(clouds, plan_fn: PlanFn | None, deviation_fn: DeviationFn | None) -> WindowDeviationFn:
    """The ``samples`` deviation: Hausdorff distance between node ``o``'s cloud and the MCF interpolate."""
    if plan_fn is None:
        def plan_fn(f: int, l: int) -> TransportPlan:
            return transport_plan(clouds[f], clouds[l])
    if deviation_fn is None:
        trees = CloudTrees(clouds)  # one k-d tree per node, reused by every window

        def deviation_fn(o: int, pts: np.ndarray) -> float:
            return trees.hausdorff(o, pts)

    def window_deviation(f: int, l: int, o: int, t: float, bound) -> float:
        return float(deviation_fn(o, interpolate(clouds[f], clouds[l], plan_fn(f, l), t)))
    return window_deviation


def _greedy(n: int, *args, start: int = 0, until=None) -> list[Segment]:
    """The greedy walk from ``start``; with ``until`` it stops at its first segment start after
    ``start`` that is ``>= until`` (an int) or in ``until`` (a collection of positions)."""
    last = n - 1
    segments: list[Segment] = []
    if start >= last:
        return segments
    f, l, devs = start, start + 1, []
    while True:
        if l == last:
            segments.append(_exact(f, l, devs, *args))
            return segments
        ok, cand = _window(f, l + 1, *args, stop_early=True)
        if ok:
            l, devs = l + 1, cand
        else:
            segments.append(_exact(f, l, devs, *args))
            f, l, devs = l, l + 1, []
            if until is not None and (f >= until if isinstance(until, int) else f in until):
                return segments


def chunk_starts(n: int, chunks: int, weights: Sequence[float] | None = None) -> list[int]:
    """Where the greedy walks of a path split in ``chunks`` pieces start (:func:`join_chunks`).

    The pieces hold about equal shares of ``weights`` (one per node, e.g. its
    vertex count; equal by default), each at least :data:`MIN_CHUNK` nodes.
    """
    chunks = max(1, min(int(chunks), n // MIN_CHUNK))
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=np.float64)
    cum = np.cumsum(w) - w
    starts = [0]
    for k in range(1, chunks):
        s = int(np.searchsorted(cum, k * w.sum() / chunks))
        if s - starts[-1] >= MIN_CHUNK and n - 1 - s >= MIN_CHUNK:
            starts.append(s)
    return starts


def join_chunks(n: int, chunks: Sequence[tuple[int, list[Segment]]],
                resume: Callable[[int, frozenset], list[Segment]]) -> list[Segment]:
    """The greedy walk of a whole path from greedy walks begun at several positions.

    ``chunks``: ``(start, segments)`` by increasing start, the first at 0;
    each walk ran from its start until its first segment start at or past
    the next chunk's start (:func:`_greedy` with ``until``), the last to the
    path's end. The greedy is memoryless -- from a segment start on, its
    segments depend on nothing before -- so once the walk from 0 reaches a
    segment start that a later walk also reached, that walk's segments
    continue it. Where it reaches none, ``resume(position, targets)`` walks
    on from ``position`` until a start in ``targets`` (the later walks'
    starts) or the end. The result is the segments of ``_greedy`` from 0.
    """
    at = []  # per chunk: segment start -> index of the segment that begins there (its end: past the last)
    for _, segs in chunks:
        idx = {s.start: i for i, s in enumerate(segs)}
        if segs:
            idx.setdefault(segs[-1].end, len(segs))
        at.append(idx)

    def later(k: int, pos: int):
        """(chunk, segment index) of the first walk after chunk ``k`` with a segment start at ``pos``."""
        return next(((j, at[j][pos]) for j in range(k + 1, len(chunks)) if pos in at[j]), None)

    out: list[Segment] = []
    k, i, pos = 0, 0, 0
    while True:
        segs = chunks[k][1][i:]
        out += segs
        if segs:
            pos = segs[-1].end
        if pos >= n - 1:
            return out
        nxt = later(k, pos)
        if nxt is None:  # no later walk passed through here: walk on until one did
            targets = frozenset(p for j in range(k + 1, len(chunks)) for p in at[j] if p > pos)
            more = resume(pos, targets)
            out += more
            if more:
                pos = more[-1].end
            if pos >= n - 1 or not more:
                return out
            nxt = later(k, pos)  # the resumed walk stopped at a start in targets
        k, i = nxt


def _split(f: int, l: int, *args) -> list[Segment]:
    if l - f <= 1:
        return [Segment(f, l)]
    ok, devs = _window(f, l, *args, stop_early=False)
    devs = [_value(d)[0] for d in devs]
    if ok:
        return [Segment(f, l, tuple(devs))]
    k = f + 1 + int(np.argmax(devs))
    return _split(f, k, *args) + _split(k, l, *args)


def _optimal(n: int, *args, max_failures: int | None, max_window: int | None) -> list[Segment]:
    """The fewest segments (then the smallest largest deviation): a shortest path over feasible windows.

    Positions are visited in order; the best ``(segments, largest deviation)``
    of reaching ``f`` is final when ``f`` is visited (every window into it
    starts earlier), and windows ``[f, l]`` relax ``l``. A window is tested
    once (:func:`_window` with ``stop_early``: it stops at its first node
    above epsilon; the deviations of a feasible window are exact), lazily,
    through the caller's ``window_deviation``, so plans, motions and
    deviations come from :func:`refine`'s memo and cache.

    Exact prunings (they never change the answer):

    - the greedy walk runs first (its windows are tested anyway) and is the
      incumbent; a window that cannot lead to a strictly better solution
      (``segments so far + 1``, plus 1 unless it ends the path, with the
      largest deviation so far, already no better than the incumbent) is
      not tested, and the incumbent improves as the path's end is reached;
    - a window that cannot strictly improve its end's best is not tested.

    The bound (a heuristic: a longer window can pass where a shorter one
    failed, so nothing proves a failure final): after ``max_failures``
    consecutive infeasible windows from ``f``, longer ones from ``f`` are
    not tried; no window longer than ``max_window`` is tried. Windows
    skipped by the exact prunings are not failures.

    Guarantees. With both bounds None the result is the exact optimum (the
    fewest representatives, then the smallest largest deviation), checked
    against brute force over all subsets. With bounds it is the optimum
    over the windows tried: always valid, never more representatives than
    the greedy (the greedy's own segments are the incumbent), never fewer
    than the exact optimum, and equal to it whenever a failing window
    implies that every longer window from the same start fails (deviations
    that only grow as a window grows) -- ``max_failures=1`` then suffices.
    """
    last = n - 1
    tested: dict = {}

    def test(f: int, l: int) -> tuple[bool, list[float]]:
        got = tested.get((f, l))
        if got is None:
            ok, devs = _window(f, l, *args, stop_early=True)
            if ok:  # ties are broken on exact values, not on the bounds that decided the window
                devs = list(_exact(f, l, devs, *args).deviations)
            got = tested[(f, l)] = (ok, devs)
        return got

    # the incumbent: the greedy walk (the same decisions as _greedy, over the memoized windows)
    greedy: list[tuple[int, int, list[float]]] = []
    f, l, devs = 0, 1, []
    while True:
        if l == last:
            greedy.append((f, l, devs))
            break
        ok, cand = test(f, l + 1)
        if ok:
            l, devs = l + 1, cand
        else:
            greedy.append((f, l, devs))
            f, l, devs = l, l + 1, []
    greedy_key = (len(greedy), max((max(d, default=0.0) for _, _, d in greedy), default=0.0))
    incumbent = greedy_key

    best: dict[int, tuple[int, float]] = {0: (0, 0.0)}
    came: dict[int, tuple[int, list[float]]] = {}

    def relax(l: int, key: tuple[int, float], f: int, devs: list[float]) -> None:
        nonlocal incumbent
        if l not in best or key < best[l]:
            best[l], came[l] = key, (f, devs)
            if l == last and key < incumbent:
                incumbent = key

    for f in range(last):
        segs, worst = best[f]  # final: every window into f starts before f; [f - 1, f] always passes
        relax(f + 1, (segs + 1, worst), f, [])
        fails = 0
        for l in range(f + 2, last + 1):
            if (max_window is not None and l - f > max_window) or (max_failures is not None and fails >= max_failures):
                break
            floor = (segs + 1, worst)  # the best this window can give its end
            if l in best and best[l] <= floor:
                continue
            if (segs + 1 + (l < last), worst) >= incumbent:
                continue
            ok, devs = test(f, l)
            if not ok:
                fails += 1
                continue
            fails = 0
            relax(l, (segs + 1, max([worst, *devs])), f, devs)

    if not best[last] < greedy_key:  # a tie keeps the greedy's segments
        return [Segment(f, l, tuple(d)) for f, l, d in greedy]
    out: list[Segment] = []
    l = last
    while l != 0:
        f, devs = came[l]
        out.append(Segment(f, l, tuple(devs)))
        l = f
    return out[::-1]


def refine(clouds: Sequence[np.ndarray], areas: Sequence[float], epsilon: float, *,
           method: str = "greedy", measure: str = "uniform", seed: int = 0,
           cache=None, cloud_ids: Sequence[str] | None = None, reuse=None,
           deviation: str = "samples", meshes: Sequence | None = None, mesh_ids: Sequence[str] | None = None,
           radius: float | None = None, memo: dict | None = None,
           max_failures: int | None = OPTIMAL_MAX_FAILURES, max_window: int | None = None,
           start: int = 0, until=None) -> list[Segment]:
    """Segments of one path (:func:`refine_path`), with what its windows compute memoized.

    Parameters
    ----------
    clouds, areas, epsilon, method
        As :func:`refine_path`.
    measure, seed
        Masses of the windows' transport plans (:func:`pcsel.transport.transport_plan`).
    cache : pcsel.cache.Cache, optional
        With the clouds' fingerprints ``cloud_ids`` (and, for the surface
        deviation, the meshes' ``mesh_ids``), every window's plan, motion and
        every deviation is kept there, independently of ``epsilon`` (stages
        ``plan``, ``deviation``, ``motion``, ``surface-deviation``): a re-run
        with another epsilon computes only what it has not seen.
    reuse : pcsel.cache.Reuse, optional
        Counts what was reused and computed.
    deviation : {"samples", "surface"}
        ``samples``: Hausdorff distance between the node's dense cloud and the
        interpolated cloud (the paper's literal reading). ``surface``: the
        deviation of the surfaces themselves (:mod:`pcsel.deviation`), which
        needs ``meshes`` (the path's components). ``radius``: the median
        radius of its smoothing (world units); None derives one per window
        from the window's two clouds (their median nearest-neighbour spacing),
        for clouds whose density differs from component to component.
    memo : dict, optional
        In-process memo shared by several calls on the same path (a sweep
        over epsilons): plans, motions and exact deviations.
    max_failures, max_window
        ``optimal``'s bounds (:func:`refine_path`).
    start, until
        ``greedy``: one chunk of the walk (:func:`refine_path`).
    """
    from . import cache as _cache
    from .cache import Reuse, fingerprint_array, stage_key
    from .stages import STAGES

    reuse = reuse if reuse is not None else Reuse()
    use_cache = cache is not None and cloud_ids is not None and all(cloud_ids)
    memo = {} if memo is None else memo

    def memoized(stage: str, key, compute, load: bool = True):
        got = STAGES[stage].decode(cache.load(stage, key)) if key is not None and load else None
        if got is not None:
            reuse.add(stage, reused=1)
            return got
        got = compute()
        _cache.COMPUTED[stage] += 1
        reuse.add(stage, computed=1)
        if key is not None:
            arrays, values = STAGES[stage].encode(got)
            cache.store(stage, key, arrays=arrays, values=values)
        return got

    def plan_key(f: int, l: int):
        return stage_key("plan", a=cloud_ids[f], b=cloud_ids[l], measure=measure,
                         seed=seed if measure == "integer" else 0) if use_cache else None

    def plan_fn(f: int, l: int) -> TransportPlan:
        if ("plan", f, l) not in memo:
            plan = memoized("plan", plan_key(f, l),
                            lambda: transport_plan(clouds[f], clouds[l], measure=measure, seed=seed))
            if plan.method == "dense-fallback":  # reported in Selection.notes
                reuse.add("dense-fallback", computed=1)
            memo[("plan", f, l)] = plan
        return memo[("plan", f, l)]

    if deviation == "samples":
        trees = CloudTrees(clouds)  # one k-d tree per dense cloud, kept across windows

        def deviation_fn(o: int, pts: np.ndarray) -> float:
            key = stage_key("deviation", node=cloud_ids[o], points=fingerprint_array(pts)) if use_cache else None
            return memoized("deviation", key, lambda: float(trees.hausdorff(o, pts)))

        return refine_path(clouds, areas, epsilon, method=method, plan_fn=plan_fn, deviation_fn=deviation_fn,
                           max_failures=max_failures, max_window=max_window, start=start, until=until)
    if deviation != "surface":
        raise ParameterError(f"The 'deviation' parameter of refine must be 'samples' or 'surface'. "
                             f"Got {deviation!r} instead.")
    from .deviation import (PROBE_STRIDES, CloudMotion, Deviation, Surfaces, ball_neighbours, probe_bound,
                            surface_deviation, vertex_neighbours, window_motion, window_probe)

    if meshes is None:
        raise ParameterError("The 'surface' deviation of refine needs the path's 'meshes'.")
    if "surfaces" not in memo:  # one scene and vertex tree per node, built on first use
        memo["surfaces"] = Surfaces(meshes)
    surfaces = memo["surfaces"]
    keyed = use_cache and mesh_ids is not None and all(mesh_ids)

    def motion_key(f: int, l: int):
        return stage_key("motion", plan=plan_key(f, l), f=mesh_ids[f], l=mesh_ids[l],
                         radius=None if radius is None else float(radius)) if keyed else None

    def normals_of(o: int):
        """Normal under every point of node ``o``'s dense cloud on its own mesh (kept across windows)."""
        if ("normals", o) not in memo:
            memo[("normals", o)] = None if surfaces[o].is_cloud else surfaces[o].closest(clouds[o])[1]
        return memo[("normals", o)]

    def neighbours_of(o: int, r: float):
        """Ball neighbours of node ``o``'s dense cloud at radius ``r`` (kept across windows)."""
        if ("neighbours", o, r) not in memo:
            memo[("neighbours", o, r)] = ball_neighbours(clouds[o], r)
        return memo[("neighbours", o, r)]

    def vertices_of(o: int):
        """Nearest dense points of node ``o``'s vertices (kept across windows; None for clouds)."""
        if ("vertices", o) not in memo:
            memo[("vertices", o)] = None if surfaces[o].is_cloud else vertex_neighbours(clouds[o], surfaces[o].vertices)
        return memo[("vertices", o)]

    def cloud_motion_fn(f: int, l: int):
        if ("clouds", f, l) not in memo:
            r = window_radius(radius, clouds[f], clouds[l])
            memo[("clouds", f, l)] = CloudMotion(surfaces[f], surfaces[l], clouds[f], clouds[l], plan_fn(f, l),
                                                 radius=r, normals_a=lambda: normals_of(f),
                                                 normals_b=lambda: normals_of(l),
                                                 neighbours_a=lambda: neighbours_of(f, r),
                                                 neighbours_b=lambda: neighbours_of(l, r),
                                                 vertex_neighbours_a=lambda: vertices_of(f),
                                                 vertex_neighbours_b=lambda: vertices_of(l))
        return memo[("clouds", f, l)]

    def known_motion(f: int, l: int):
        """The window's motion when this run has it or the cache keeps it (counted as reused), else None."""
        if ("motion", f, l) not in memo and keyed:
            got = STAGES["motion"].decode(cache.load("motion", motion_key(f, l)))
            if got is not None:
                reuse.add("motion", reused=1)
                memo[("motion", f, l)] = got
        return memo.get(("motion", f, l))

    def motion_fn(f: int, l: int):
        if known_motion(f, l) is None:
            def compute():
                cm = cloud_motion_fn(f, l)  # its radius and plan: the window's, computed once
                return window_motion(surfaces[f], surfaces[l], clouds[f], clouds[l], cm.plan, radius=cm.radius,
                                     clouds=cm)
            memo[("motion", f, l)] = memoized("motion", motion_key(f, l), compute, load=False)
        return memo[("motion", f, l)]

    def probe_fn(f: int, l: int, forward: bool, stride: int):
        if ("probe", f, l, forward, stride) not in memo:
            memo[("probe", f, l, forward, stride)] = window_probe(cloud_motion_fn(f, l), forward=forward,
                                                                  stride=stride)
        return memo[("probe", f, l, forward, stride)]

    def probe_lower_bound(f: int, l: int, o: int, t: float, bound: float) -> float | None:
        """A lower bound above ``bound`` from the window's probes, or None: the forward probes first
        (a window they reject never moves its last end), each coarse first (:data:`PROBE_STRIDES`)."""
        lb = 0.0
        for forward in (True, False):
            for stride in PROBE_STRIDES:
                probe = probe_fn(f, l, forward, stride)
                if probe is None:  # clouds: no probes
                    return None
                lb = max(lb, probe_bound(surfaces, o, probe, t))
                if lb > bound:  # a subset of the advected vertices is already too far: decided
                    return lb
        return None

    def deviation_of(f: int, l: int, o: int, t: float, bound) -> Deviation:
        """The deviation, first bounded from below by the window's probes while its motion is unknown
        (:func:`probe_lower_bound`); with a bound, only decided (``certify``: a node well within it is
        accepted on upper bounds)."""
        if bound is not None and known_motion(f, l) is None:
            lb = probe_lower_bound(f, l, o, t, bound)
            if lb is not None:
                return Deviation(lb, False)
        return surface_deviation(surfaces, o, f, l, motion_fn(f, l), t, bound=bound, certify=bound is not None)

    def window_deviation(f: int, l: int, o: int, t: float, bound) -> Deviation:
        exact_key = ("surface", f, l, o, t)
        if exact_key in memo:
            return Deviation(memo[exact_key], True)
        lower, upper = memo.get(("bounds", f, l, o, t), (-math.inf, math.inf))
        if bound is not None and (lower > bound or upper <= bound):  # decided by a bound of another epsilon
            return Deviation(lower if lower > bound else upper, False)
        base = dict(motion=motion_key(f, l), node=mesh_ids[o], t=float(t)) if keyed else None
        key = stage_key("surface-deviation", **base) if keyed else None
        got = STAGES["surface-deviation"].decode(cache.load("surface-deviation", key)) if keyed else None
        if got is None and keyed and bound is not None:  # a lower bound found under the same epsilon
            lb_key = stage_key("surface-deviation", bound=float(bound), **base)
            got = STAGES["surface-deviation"].decode(cache.load("surface-deviation", lb_key))
        if got is not None:
            reuse.add("surface-deviation", reused=1)
        else:
            got = deviation_of(f, l, o, t, bound)
            _cache.COMPUTED["surface-deviation"] += 1
            reuse.add("surface-deviation", computed=1)
            if keyed:
                store_key = key if got.exact else stage_key("surface-deviation", bound=float(bound), **base)
                arrays, values = STAGES["surface-deviation"].encode(got)
                cache.store("surface-deviation", store_key, arrays=arrays, values=values)
        if got.exact:
            memo[exact_key] = got.value
        elif got.value > bound:
            memo[("bounds", f, l, o, t)] = (max(lower, got.value), upper)
        else:
            memo[("bounds", f, l, o, t)] = (lower, min(upper, got.value))
        return got

    return refine_path(clouds, areas, epsilon, method=method, window_deviation=window_deviation,
                       max_failures=max_failures, max_window=max_window, start=start, until=until)


def window_radius(radius: float | None, A: np.ndarray, B: np.ndarray) -> float:
    """The surface deviation's median radius for window ``(A, B)``: ``radius`` when given, else
    :func:`pcsel.deviation.default_radius` of the window's own point spacing (clouds whose
    density differs from component to component)."""
    from .deviation import default_radius

    return float(radius) if radius is not None else default_radius(_cloud_spacing(A, B))


def _cloud_spacing(*clouds: np.ndarray) -> float:
    """Median nearest-neighbour distance over the points of ``clouds`` (each to its own cloud)."""
    from scipy.spatial import cKDTree

    d = np.concatenate([cKDTree(c).query(c, k=2)[0][:, 1] for c in clouds if c.shape[0] > 1] or [np.zeros(0)])
    d = d[d > 0]
    return float(np.median(d)) if d.size else 1.0
