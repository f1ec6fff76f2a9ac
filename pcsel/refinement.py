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

__all__ = ["Segment", "refine", "refine_path", "REFINEMENTS"]


PlanFn = Callable[[int, int], TransportPlan]
DeviationFn = Callable[[int, np.ndarray], float]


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


def _window(f: int, l: int, clouds, areas, epsilon: float, plan_fn: PlanFn,
            deviation_fn: DeviationFn, stop_early: bool) -> tuple[bool, list[float]]:
    """Test window ``[f, l]``; return (passed, deviations of the nodes tested)."""
    plan = plan_fn(f, l)
    devs: list[float] = []
    ok = True
    for o in range(f + 1, l):
        t = interpolation_parameter(areas[f], areas[o], areas[l], (o - f) / (l - f))
        d = float(deviation_fn(o, interpolate(clouds[f], clouds[l], plan, t)))
        devs.append(d)
        if d > epsilon:
            ok = False
            if stop_early:
                break
    return ok, devs


def refine_path(clouds: Sequence[np.ndarray], areas: Sequence[float], epsilon: float, *,
                method: str = "greedy", plan_fn: PlanFn | None = None,
                deviation_fn: DeviationFn | None = None) -> list[Segment]:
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
    if plan_fn is None:
        def plan_fn(f: int, l: int) -> TransportPlan:
            return transport_plan(clouds[f], clouds[l])
    if deviation_fn is None:
        trees = CloudTrees(clouds)  # one k-d tree per node, reused by every window

        def deviation_fn(o: int, pts: np.ndarray) -> float:
            return trees.hausdorff(o, pts)
    args = (clouds, areas, float(epsilon), plan_fn, deviation_fn)
    if method == "greedy":
        return _greedy(n, *args)
    if method == "split":
        return _split(0, n - 1, *args)
    raise ParameterError(f"The 'method' parameter of refine_path must be one of "
                         f"{', '.join(repr(m) for m in REFINEMENTS)}. Got {method!r} instead.")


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
           cache=None, cloud_ids: Sequence[str] | None = None, reuse=None) -> list[Segment]:
    """Segments of one path (:func:`refine_path`), with its windows' plans and deviations memoized.

    With a ``cache`` (:class:`pcsel.cache.Cache`) and the clouds' fingerprints
    ``cloud_ids``, the dense transport plan of every window ``(f, l)`` and the
    deviation of every node from an interpolate are memoized independently of
    ``epsilon`` (stages ``plan`` and ``deviation``): a re-run with another
    epsilon solves only the windows it has not seen. ``reuse``
    (:class:`pcsel.cache.Reuse`) counts what was reused and computed.
    """
    from . import cache as _cache
    from .cache import Reuse, fingerprint_array, stage_key
    from .stages import STAGES

    reuse = reuse if reuse is not None else Reuse()
    use_cache = cache is not None and cloud_ids is not None
    plans: dict = {}
    trees = CloudTrees(clouds)  # one k-d tree per dense cloud, kept across windows

    def memo(stage: str, key, compute):
        got = STAGES[stage].decode(cache.load(stage, key)) if key is not None else None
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

    def plan_fn(f: int, l: int) -> TransportPlan:
        if (f, l) not in plans:
            key = stage_key("plan", a=cloud_ids[f], b=cloud_ids[l], measure=measure,
                            seed=seed if measure == "integer" else 0) if use_cache else None
            plan = memo("plan", key, lambda: transport_plan(clouds[f], clouds[l], measure=measure, seed=seed))
            if plan.method == "dense-fallback":  # reported in Selection.notes
                reuse.add("dense-fallback", computed=1)
            plans[(f, l)] = plan
        return plans[(f, l)]

    def deviation_fn(o: int, pts: np.ndarray) -> float:
        key = stage_key("deviation", node=cloud_ids[o], points=fingerprint_array(pts)) if use_cache else None
        return memo("deviation", key, lambda: float(trees.hausdorff(o, pts)))

    return refine_path(clouds, areas, epsilon, method=method, plan_fn=plan_fn, deviation_fn=deviation_fn)
