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

Either way every node that is not a segment end lies within ``epsilon`` of
the interpolation between the two representatives around it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from .errors import ParameterError
from .hausdorff import CloudTrees
from .interpolation import interpolate, interpolation_parameter
from .transport import TransportPlan, transport_plan
from .options import REFINEMENTS

__all__ = ["Segment", "refine", "refine_path", "window_radius", "REFINEMENTS"]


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


def _window(f: int, l: int, areas, epsilon: float, window_deviation: WindowDeviationFn,
            stop_early: bool) -> tuple[bool, list[float]]:
    """Test window ``[f, l]``; return (passed, deviations of the nodes tested).

    With ``stop_early`` the first node above ``epsilon`` ends the test, and
    its deviation may be a lower bound above ``epsilon`` (the decision is exact).
    """
    devs: list[float] = []
    ok = True
    bound = epsilon if stop_early else None
    for o in range(f + 1, l):
        t = interpolation_parameter(areas[f], areas[o], areas[l], (o - f) / (l - f))
        d = float(window_deviation(f, l, o, t, bound))
        devs.append(d)
        if d > epsilon:
            ok = False
            if stop_early:
                break
    return ok, devs


def refine_path(clouds: Sequence[np.ndarray], areas: Sequence[float], epsilon: float, *,
                method: str = "greedy", plan_fn: PlanFn | None = None,
                deviation_fn: DeviationFn | None = None,
                window_deviation: WindowDeviationFn | None = None) -> list[Segment]:
    """Subdivide one path into segments whose ends represent it within ``epsilon``.

    Parameters
    ----------
    clouds : sequence of (N_k, 3) float64 ndarray
        Dense cloud of every node along the path, in path order.
    areas : sequence of float
        Surface area of every node (for the interpolation parameter).
    epsilon : float
        Hausdorff tolerance, in the clouds' length unit.
    method : {"greedy", "split"}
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

    Returns
    -------
    list of Segment
        Consecutive segments covering the path; a path of one node gives one
        segment ``(0, 0)``.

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
    if window_deviation is None:
        window_deviation = _samples_deviation(clouds, plan_fn, deviation_fn)
    args = (areas, float(epsilon), window_deviation)
    if method == "greedy":
        return _greedy(n, *args)
    if method == "split":
        return _split(0, n - 1, *args)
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


def _greedy(n: int, *args) -> list[Segment]:
    last = n - 1
    segments: list[Segment] = []
    f, l, devs = 0, 1, []
    while True:
        if l == last:
            segments.append(Segment(f, l, tuple(devs)))
            return segments
        ok, cand = _window(f, l + 1, *args, stop_early=True)
        if ok:
            l, devs = l + 1, cand
        else:
            segments.append(Segment(f, l, tuple(devs)))
            f, l, devs = l, l + 1, []


def _split(f: int, l: int, *args) -> list[Segment]:
    if l - f <= 1:
        return [Segment(f, l)]
    ok, devs = _window(f, l, *args, stop_early=False)
    if ok:
        return [Segment(f, l, tuple(devs))]
    k = f + 1 + int(np.argmax(devs))
    return _split(f, k, *args) + _split(k, l, *args)


def refine(clouds: Sequence[np.ndarray], areas: Sequence[float], epsilon: float, *,
           method: str = "greedy", measure: str = "uniform", seed: int = 0,
           cache=None, cloud_ids: Sequence[str] | None = None, reuse=None,
           deviation: str = "samples", meshes: Sequence | None = None, mesh_ids: Sequence[str] | None = None,
           radius: float | None = None, memo: dict | None = None) -> list[Segment]:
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

        return refine_path(clouds, areas, epsilon, method=method, plan_fn=plan_fn, deviation_fn=deviation_fn)
    if deviation != "surface":
        raise ParameterError(f"The 'deviation' parameter of refine must be 'samples' or 'surface'. "
                             f"Got {deviation!r} instead.")
    from .deviation import (CloudMotion, Deviation, Surfaces, probe_bound, surface_deviation, window_motion,
                            window_probe)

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

    def cloud_motion_fn(f: int, l: int):
        if ("clouds", f, l) not in memo:
            memo[("clouds", f, l)] = CloudMotion(surfaces[f], surfaces[l], clouds[f], clouds[l], plan_fn(f, l),
                                                 radius=window_radius(radius, clouds[f], clouds[l]),
                                                 normals_a=lambda: normals_of(f), normals_b=lambda: normals_of(l))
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

    def probe_fn(f: int, l: int, forward: bool):
        if ("probe", f, l, forward) not in memo:
            memo[("probe", f, l, forward)] = window_probe(cloud_motion_fn(f, l), forward=forward)
        return memo[("probe", f, l, forward)]

    def deviation_of(f: int, l: int, o: int, t: float, bound) -> Deviation:
        """The deviation, first bounded from below by the window's probes while its motion is unknown
        (the forward probe first: a window it rejects never moves its last end)."""
        if bound is not None and known_motion(f, l) is None:
            lb = 0.0
            for forward in (True, False):
                probe = probe_fn(f, l, forward)
                if probe is None:
                    break
                lb = max(lb, probe_bound(surfaces, o, probe, t))
                if lb > bound:  # a subset of the advected vertices is already too far: decided
                    return Deviation(lb, False)
        return surface_deviation(surfaces, o, f, l, motion_fn(f, l), t, bound=bound)

    def window_deviation(f: int, l: int, o: int, t: float, bound) -> float:
        exact_key = ("surface", f, l, o, t)
        if exact_key in memo:
            return memo[exact_key]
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
        return got.value

    return refine_path(clouds, areas, epsilon, method=method, window_deviation=window_deviation)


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
