"""Epsilon sweeps: how many representatives each tolerance keeps (the paper's Fig. 3 b-d).

:func:`sweep` runs the stages that do not depend on epsilon -- levels,
components, clouds, matching -- once (or reads them from a results folder:
``selection.json`` has the paths and areas, ``clouds.zarr`` the dense clouds)
and re-runs only the refinement (Sec. 6) per epsilon. Inside one sweep every
window's transport plan and every node's deviation is computed once, in
memory, and shared by all epsilons. The re-refinements themselves are not
stored in a stage cache; with an input (not a results folder) and a
``cache``, the one :func:`pcsel.select` run it starts from is.

Any refinement (``greedy``, ``split``, ``optimal``: the selection's own
``parameters.refinement``) and any levels, ``levels="auto"`` included: from an
input, the one select runs at the smallest epsilon, whose auto levels (the
most: a smaller epsilon splits a superset of the intervals) serve every
epsilon of the sweep; with a ``cache`` each of them is read back from the
``levels`` stage by the next sweep or select that needs it.

The count never rises as epsilon grows -- by construction
------------------------------------------------------------
A selection that keeps every dropped node within ``eps`` of the
interpolation between its two representatives keeps it within any
``eps' > eps`` too: it is a valid selection at ``eps'``. The greedy
refinement itself is not monotone in general (a longer first window moves
where the second one starts); the exact optimum is (every window feasible at
``eps`` is feasible at ``eps'``), ``optimal`` with its bound nearly always. So the sweep visits the epsilons in increasing
order and, when the greedy result at ``eps'`` has more representatives than
the best valid one found at a smaller ``eps``, reports that smaller
selection instead (``carried_from`` names the epsilon it came from). Every
reported selection is valid at its epsilon, and counts never rise.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .errors import InputError, ParameterError
from .refinement import refine
from .selection import SegmentRecord, Selection

__all__ = ["SweepPoint", "Sweep", "parse_epsilons", "refine_selection", "sweep", "write_sweep"]


@dataclass(frozen=True)
class SweepPoint:
    """The selection at one epsilon of a sweep.

    Attributes
    ----------
    epsilon : float
        In the selection's epsilon unit (cells for volumes).
    representatives : tuple of (level, component)
        The reported selection (valid at ``epsilon``).
    greedy_count : int
        How many representatives the refinement itself chose at ``epsilon``.
    carried_from : float or None
        The smaller epsilon whose selection is reported because the greedy
        one at this epsilon had more representatives (see the module Notes).
    """

    epsilon: float
    representatives: tuple
    greedy_count: int
    carried_from: float | None = None

    @property
    def count(self) -> int:
        """Number of representatives reported."""
        return len(self.representatives)

    @property
    def levels(self) -> list[int]:
        """Levels the representatives lie on, sorted, without repeats."""
        return sorted({lv for lv, _ in self.representatives})


@dataclass(eq=False)
class Sweep:
    """Representatives per epsilon, on one set of levels.

    Attributes
    ----------
    selection : Selection
        The selection the sweep started from (levels, paths, clouds).
    points : list of SweepPoint
        One per epsilon, by increasing epsilon.
    selections : dict float -> Selection
        The full selection reported at each epsilon.
    """

    selection: Selection
    points: list
    selections: dict = field(default_factory=dict, repr=False)

    @property
    def epsilons(self) -> list[float]:
        return [p.epsilon for p in self.points]

    @property
    def counts(self) -> list[int]:
        return [p.count for p in self.points]

    def rows(self) -> list[dict]:
        """One dict per epsilon: the table written by :func:`write_sweep`."""
        values = [lv["value"] for lv in self.selection.levels]
        ct = self.selection.baselines.get("contour-tree")
        out = []
        for p in self.points:
            out.append(dict(epsilon=p.epsilon, representatives=p.count, greedy=p.greedy_count,
                            carried_from="" if p.carried_from is None else p.carried_from,
                            contour_tree="" if ct is None else len(ct),
                            levels=" ".join(str(lv) for lv in p.levels),
                            values=" ".join(f"{values[lv]:.4g}" for lv in p.levels)))
        return out

    def markdown(self) -> str:
        """The table as Markdown."""
        rows = self.rows()
        head = list(rows[0]) if rows else ["epsilon"]
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for r in rows:
            lines.append("| " + " | ".join(f"{r[h]:g}" if isinstance(r[h], float) else str(r[h]) for h in head) + " |")
        return "\n".join(lines) + "\n"


def parse_epsilons(text) -> list[float]:
    """Epsilons from ``"start:stop:count"`` (inclusive, evenly spaced), ``"a,b,c"`` or one number.

    Raises
    ------
    ParameterError
        Naming 'epsilon' when the text is malformed or a value is not > 0.
    """
    def bad(why: str):
        return ParameterError(f"The 'epsilon' parameter of sweep must be start:stop:count, a,b,c or a "
                              f"number, all > 0 ({why}). Got {text!r} instead.")
    if isinstance(text, (int, float)):
        vals = [float(text)]
    elif isinstance(text, str) and ":" in text:
        parts = text.split(":")
        if len(parts) != 3:
            raise bad("three fields")
        try:
            a, b, c = float(parts[0]), float(parts[1]), int(parts[2])
        except ValueError:
            raise bad("numbers, and an integer count") from None
        if c < 1 or (c > 1 and not a < b):
            raise bad("start < stop, count >= 1")
        vals = [a] if c == 1 else [float(v) for v in np.linspace(a, b, c)]
    elif isinstance(text, str):
        try:
            vals = [float(v) for v in text.split(",") if v.strip()]
        except ValueError:
            raise bad("numbers") from None
    else:
        try:
            vals = [float(v) for v in text]
        except (TypeError, ValueError):
            raise bad("numbers") from None
    if not vals or not all(math.isfinite(v) and v > 0 for v in vals):
        raise bad("finite and > 0")
    return sorted(set(round(v, 12) for v in vals))


class _Memo:
    """What the epsilons of one sweep share, per path: plans, motions and exact deviations."""

    def __init__(self):
        self.paths: dict = {}

    def of(self, path) -> dict:
        return self.paths.setdefault(tuple(path), {})


def refine_selection(sel: Selection, epsilon: float, *, memo: _Memo | None = None) -> Selection:
    """``sel`` re-refined at another ``epsilon`` (same levels, paths and dense clouds).

    Parameters
    ----------
    sel : Selection
        A selection with its dense clouds (from :func:`pcsel.select` or
        :meth:`Selection.load`).
    epsilon : float
        In ``sel``'s epsilon unit (cells for volumes).

    Notes
    -----
    Sec. 6: only the refinement depends on epsilon.
    """
    if not sel.dense:
        raise InputError("refine_selection: the selection has no dense clouds (clouds.zarr missing?).")
    p = sel.parameters
    unit = float(p.get("epsilon_unit", 1.0))
    eps_world = float(epsilon) * unit
    method, measure, seed = p.get("refinement", "greedy"), p.get("measure", "uniform"), int(p.get("seed", 0))
    deviation = p.get("deviation", "samples")  # results written before the surface deviation used samples
    memo = memo or _Memo()
    area = {c.node: c.area for c in sel.components}
    radius = None
    if deviation == "surface":
        from .pipeline import deviation_radius

        if not sel.surfaces:
            raise InputError("refine_selection: the selection has no surfaces (surfaces.zarr missing?); "
                             "the surface deviation needs them.")
        radius = deviation_radius(p.get("resolution"))
    segments = []
    for k, path in enumerate(sel.paths):
        clouds = [sel.dense[n] for n in path]
        meshes = [sel.surfaces[n] for n in path] if deviation == "surface" else None
        segs = refine(clouds, [area[n] for n in path], eps_world, method=method, measure=measure, seed=seed,
                      deviation=deviation, meshes=meshes, radius=radius, memo=memo.of(path))
        for s in segs:
            segments.append(SegmentRecord(k, tuple(path[s.start: s.end + 1]), s.deviations))
    reps = sorted({s.nodes[0] for s in segments} | {s.nodes[-1] for s in segments})
    params = dict(p, epsilon=float(epsilon), epsilon_world=eps_world, method="pcsel")
    others = {k: v for k, v in sel.baselines.items() if k != "pcsel"}
    return replace(sel, parameters=params, segments=segments, representatives=reps, baselines=others)


def sweep(source, epsilons, *, progress=None, **select_kwargs) -> Sweep:
    """Representatives for every epsilon, re-running only the refinement.

    Parameters
    ----------
    source : Selection, results folder, or any input of :func:`pcsel.select`
        A results folder (``selection.json`` + ``clouds.zarr``) or a
        Selection is re-refined as it is; any other input runs
        :func:`pcsel.select` once (at the smallest epsilon, with
        ``select_kwargs`` -- e.g. ``levels``, ``cache``, ``jobs``).
    epsilons : str or sequence of float
        ``"0.5:4:8"`` (start:stop:count), ``"1,2,3"`` or numbers.
    progress : callable (stage, done, total), optional

    Returns
    -------
    Sweep
        Counts never rise with epsilon (see the module Notes).
    """
    eps = parse_epsilons(epsilons)
    report = progress or (lambda stage, done, total: None)
    if isinstance(source, Selection):
        base = source
    elif isinstance(source, (str, Path)) and (Path(source) / "selection.json").is_file():
        if select_kwargs:
            raise ParameterError(f"{source}: a results folder is swept as it is; "
                                 f"{', '.join(sorted(select_kwargs))} cannot change it.")
        base = Selection.load(source)
    else:
        from .pipeline import select

        base = select(source, epsilon=eps[0], progress=progress, **select_kwargs)
    memo = _Memo()
    points: list[SweepPoint] = []
    selections: dict = {}
    best: tuple[float, Selection] | None = None
    for j, e in enumerate(eps):
        report("sweep", j, len(eps))
        same = math.isclose(e, float(base.parameters.get("epsilon", -1)), rel_tol=1e-12)
        own = base.parameters.get("method", "pcsel") == "pcsel"  # a baseline's folder: re-refine
        s = base if same and own and base.segments else refine_selection(base, e, memo=memo)
        greedy = len(s.representatives)
        if best is not None and greedy > len(best[1].representatives):
            carried = best[1]
            s = replace(carried, parameters=dict(carried.parameters, epsilon=e,
                                                 epsilon_world=e * float(carried.parameters.get("epsilon_unit", 1.0)),
                                                 carried_from=best[0]))
            points.append(SweepPoint(e, tuple(s.representatives), greedy, best[0]))
        else:
            best = (e, s)
            points.append(SweepPoint(e, tuple(s.representatives), greedy, None))
        selections[e] = s
    report("sweep", len(eps), len(eps))
    return Sweep(base, points, selections)


def write_sweep(sw: Sweep, out_dir, *, salient: Sequence[int] | None = None, title: str | None = None) -> dict:
    """Write ``sweep.csv``, ``sweep.md`` and ``sweep.png`` into ``out_dir``.

    The plot has two panels: the number of representatives per epsilon
    (with the contour tree's count when known), and which levels are
    selected at each epsilon (the paper's Fig. 3 b-d); ``salient`` levels are
    marked.

    Returns
    -------
    dict
        ``{"csv": Path, "markdown": Path, "plot": Path}``.
    """
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{out}: cannot create the sweep folder ({exc.strerror}).") from None
    rows = sw.rows()
    with open(out / "sweep.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    (out / "sweep.md").write_text(sw.markdown(), encoding="utf-8")
    plot = out / "sweep.png"
    _plot(sw, plot, salient=salient, title=title)
    return {"csv": out / "sweep.csv", "markdown": out / "sweep.md", "plot": plot}


def _plot(sw: Sweep, path: Path, *, salient=None, title=None) -> None:
    try:
        import matplotlib
    except ImportError:
        raise ParameterError("The sweep plot needs matplotlib: pip install 'pcsel[viz]'.") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    eps = sw.epsilons
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.8), constrained_layout=True)
    ax1.step(eps, sw.counts, where="post", color="tab:red", lw=1.5)
    ax1.plot(eps, sw.counts, "o", color="tab:red", label="pcsel")
    ax1.plot(eps, [p.greedy_count for p in sw.points], "x", color="0.4", label="greedy alone")
    ct = sw.selection.baselines.get("contour-tree")
    if ct is not None:
        ax1.axhline(len(ct), color="tab:blue", ls="--", label=f"contour tree ({len(ct)})")
    ax1.set_xlabel("epsilon (cells)" if sw.selection.parameters.get("epsilon_unit", 1) != 1 or
                   sw.selection.parameters.get("kind") != "surfaces" else "epsilon")
    ax1.set_ylabel("representatives")
    ax1.set_ylim(bottom=0)
    ax1.legend(fontsize=8)
    n_levels = len(sw.selection.levels)
    for p in sw.points:
        ax2.plot(p.levels, [p.epsilon] * len(p.levels), "s", color="tab:red", ms=5)
    for lv in salient or ():
        ax2.axvline(lv, color="tab:green", ls=":", label="salient surface")
    ax2.set_xlim(-0.5, n_levels - 0.5)
    ax2.set_xlabel("level")
    ax2.set_ylabel("epsilon")
    if salient:
        ax2.legend(fontsize=8, loc="upper right")
    fig.suptitle(title or f"epsilon sweep: {sw.selection.parameters.get('source', '')}")
    fig.savefig(path, dpi=110)
    plt.close(fig)
