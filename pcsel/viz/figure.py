"""A static figure like the paper's Fig. 4: the representatives above the graph.

Top: one clipped render of all representatives, coloured by path (the
scene of :func:`pcsel.viz.view`). Middle (up to 24 representatives): each
representative on its own, labelled with its level value. Bottom: the graph
-- square nodes showing their render, one column per level with the level
value under it, long paths in the middle, representatives outlined in red,
other methods' choices (``sel.baselines``) marked with triangles.
Drawn with matplotlib's Agg canvas (no display needed).
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from ..errors import InputError, ParameterError, PcselError, check_int
from .layout import graph_layout
from .render import PATH_COLORS, Progress, get_renderer, render_thumbnails
from .view import view_scene

__all__ = ["write_figure", "figure_path", "FIGURE_FORMATS", "DEFAULT_NAME"]

#: File extensions a figure can be written as (matplotlib picks the format from it).
FIGURE_FORMATS = (".png", ".pdf", ".svg", ".svgz", ".eps", ".ps", ".jpg", ".jpeg", ".tif", ".tiff", ".webp")
#: The file written when the path given is an existing folder.
DEFAULT_NAME = "figure.png"


def figure_path(path, param: str = "'path'", func: str = "write_figure") -> Path:
    """The file a figure given ``path`` is written to, checked before anything is rendered.

    An existing folder gets :data:`DEFAULT_NAME` inside it (as ``pcsel report``
    writes ``report.html`` into a folder); any other path must end in one of
    :data:`FIGURE_FORMATS` (matplotlib would otherwise add ``.png`` to the
    name and write another file than the one asked for).

    Raises
    ------
    ParameterError
        One line naming ``param``, the accepted extensions listed.
    """
    out = Path(path)
    if out.is_dir():
        return out / DEFAULT_NAME
    if out.suffix.lower() not in FIGURE_FORMATS:
        raise ParameterError(f"The {param} parameter of {func} must be a folder or a file name ending in "
                             f"{', '.join(FIGURE_FORMATS)}. Got {str(out)!r} instead.")
    if any(p.exists() and not p.is_dir() for p in out.parents):
        raise ParameterError(f"The {param} parameter of {func} must be a file in a folder; {str(out)!r} is "
                             f"inside a file.")
    return out

BASELINE_COLORS = ["#2e7d32", "#8e24aa", "#ef6c00", "#00838f", "#5d4037"]
MAX_STRIP = 24
#: ``levels="auto"``: the mark under a level inserted for a change in its neighbours' surfaces or an event
#: (grid levels are unmarked).
WHY_MARKS = {"change": ("o", "#1565c0", "level: change"), "event": ("D", "#e65100", "level: event")}


def _matplotlib():
    try:
        import matplotlib
        from matplotlib.figure import Figure
    except ImportError:  # pragma: no cover - installed with the viz extra
        raise PcselError("pcsel figure needs matplotlib: pip install 'pcsel[viz]'") from None
    matplotlib.rcParams["font.size"] = 9
    return Figure


def _decode(png: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def write_figure(sel, path, *, cache_dir=None, cache=None, thumbnails: dict | None = None, clip: bool = True,
                 dpi: int = 150, title: str | None = None, progress: Progress | None = None) -> Path:
    """Write the figure (PNG, PDF or SVG by the file's suffix).

    Parameters
    ----------
    sel : Selection
    path : path
        Output file; its suffix picks the format (:data:`FIGURE_FORMATS`). An
        existing folder gets ``figure.png`` inside it.
    cache_dir : path, optional
        Thumbnail cache (``RESULTS/thumbnails``).
    cache : None, path, URL or pcsel.cache.Cache, optional
        Stage cache that also keeps the renders.
    thumbnails : dict, optional
        Renders from :func:`pcsel.viz.render_thumbnails` to use instead.
    clip : bool
        Clip the top render (see :func:`pcsel.viz.view`).
    dpi : int
    title : str, optional

    Returns
    -------
    Path
        The file written.
    """
    out = figure_path(path)  # before anything is rendered
    dpi = check_int("dpi", dpi, "write_figure")
    Figure = _matplotlib()
    if thumbnails is None:
        thumbnails = render_thumbnails(sel, cache_dir=cache_dir, cache=cache, progress=progress)
    layout = graph_layout(sel)
    cols, rows = max(layout.columns, 1), max(layout.rows, 1)
    reps = [tuple(n) for n in sel.representatives]
    strip = reps if 0 < len(reps) <= MAX_STRIP else []
    width = float(np.clip(cols * 0.62 + 1.0, 7.0, 24.0))
    graph_h = width / (cols + 1) * (rows + 1.2) * 1.05
    scene_h = min(width * 0.32, 6.0)
    strip_h = width / max(len(strip), 12) * 1.35 if strip else 0.0
    total_h = scene_h + strip_h + graph_h + 1.1  # + title, level values, legend
    fig = Figure(figsize=(width, total_h), dpi=dpi)
    heights = [scene_h] + ([strip_h] if strip else []) + [graph_h]
    grid = fig.add_gridspec(len(heights), 1, height_ratios=heights, hspace=0.08,
                            left=0.02, right=0.98, top=1 - 0.35 / total_h, bottom=0.75 / total_h)

    # -- the representatives, one clipped scene
    ax = fig.add_subplot(grid[0])
    scene = view_scene(sel, clip=clip)
    px_w = int(width * dpi)
    px_h = int(scene_h * dpi)
    img = get_renderer(px_w, px_h).render(scene.shapes) if scene.shapes else np.full((px_h, px_w, 3), 255, np.uint8)
    ax.imshow(_crop(img), interpolation="antialiased")
    ax.set_axis_off()
    p = sel.parameters
    ax.set_title(title or f"{p.get('source', 'selection')}: {len(reps)} representatives of "
                 f"{len(sel.components)} components, \u03b5 = {p.get('epsilon'):g}, "
                 f"{p.get('deviation', 'samples')} deviation", fontsize=11)

    # -- each representative on its own
    path_of = {tuple(n): k for k, q in enumerate(sel.paths) for n in q}
    values = {lv["index"]: lv["value"] for lv in sel.levels}
    if strip:
        sub = grid[1].subgridspec(1, max(len(strip), 12), wspace=0.05)
        for i, n in enumerate(strip):
            a = fig.add_subplot(sub[0, i])
            th = thumbnails.get(n)
            if th is not None:
                a.imshow(_decode(th.thumb))
            a.set_xticks([])
            a.set_yticks([])
            color = PATH_COLORS[path_of.get(n, 0) % len(PATH_COLORS)]
            for s in a.spines.values():
                s.set_edgecolor(color)
                s.set_linewidth(2.5)
            a.set_xlabel(f"L{n[0]}:{n[1]}\n{values.get(n[0], 0):.4g}", fontsize=7, labelpad=2)

    # -- the graph
    ax = fig.add_subplot(grid[-1])
    half = 0.4

    def centre(n):
        c, r = layout.positions[n]
        return c, -r

    for e in sel.edges:
        (x1, y1), (x2, y2) = centre(tuple(e.source)), centre(tuple(e.target))
        ax.plot([x1, x2], [y1, y2], color="#777", lw=1.2, zorder=1)
    rep_set = set(reps)
    names = list(sel.baselines)
    base_of: dict = {}
    for name, nodes in sel.baselines.items():
        for n in nodes:
            base_of.setdefault(tuple(n), []).append(name)
    for c in sel.components:
        n = c.node
        x, y = centre(n)
        th = thumbnails.get(n)
        if th is not None:
            ax.imshow(_decode(th.thumb), extent=(x - half, x + half, y - half, y + half), zorder=2,
                      interpolation="antialiased")
        is_rep = n in rep_set
        ax.add_patch(_square(x, y, half, "#e00" if is_rep else "#999", 2.4 if is_rep else 0.6))
        for name in base_of.get(n, []):
            k = names.index(name)
            ax.plot(x + half - 0.1 - 0.2 * k, y + half - 0.1, marker="v", ms=5,
                    color=BASELINE_COLORS[k % len(BASELINE_COLORS)], zorder=4, ls="none")
    for why, (marker, colour, _label) in WHY_MARKS.items():  # levels="auto": why each inserted level is there
        xs = [lv["index"] for lv in sel.levels if lv.get("why") == why]
        if xs:
            ax.plot(xs, [-(rows - 1) - 0.52] * len(xs), marker=marker, ms=4, ls="none", color=colour, zorder=4)
    ax.set_xlim(-0.6, cols - 0.4)
    ax.set_ylim(-(rows - 1) - 0.6, 0.6)
    ax.set_aspect("equal")
    ticks = [lv["index"] for lv in sel.levels]
    step = max(1, int(np.ceil(len(ticks) / 40)))
    ax.set_xticks(ticks[::step])
    ax.set_xticklabels([f"{lv['value']:.3g}" for lv in sel.levels][::step], rotation=90 if cols > 20 else 0,
                       fontsize=7)
    ax.set_yticks([])
    for s in ("top", "right", "left"):
        ax.spines[s].set_visible(False)
    ax.set_xlabel("level value")
    handles = [_legend_square("#e00", f"selected by {p.get('method', 'pcsel')} ({len(reps)})")]
    for k, name in enumerate(names):
        from matplotlib.lines import Line2D

        handles.append(Line2D([], [], marker="v", ls="none", color=BASELINE_COLORS[k % len(BASELINE_COLORS)],
                              label=f"{name} ({len(sel.baselines[name])})"))
    for why, (marker, colour, label) in WHY_MARKS.items():
        count = sum(1 for lv in sel.levels if lv.get("why") == why)
        if count:
            from matplotlib.lines import Line2D

            handles.append(Line2D([], [], marker=marker, ls="none", color=colour, label=f"{label} ({count})"))
    fig.legend(handles=handles, loc="lower left", bbox_to_anchor=(0.02, 0.0), ncol=min(len(handles), 5),
               frameon=False, fontsize=8)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=dpi)
    except (OSError, ValueError) as exc:
        raise InputError(f"{out}: cannot write the figure ({exc}).") from None
    return out


def _crop(img: np.ndarray, pad: int = 8) -> np.ndarray:
    """``img`` without its white margins (keeping ``pad`` pixels)."""
    ys, xs = np.nonzero((img < 250).any(axis=2))
    if len(ys) == 0:
        return img
    y0, y1 = max(ys.min() - pad, 0), min(ys.max() + pad + 1, img.shape[0])
    x0, x1 = max(xs.min() - pad, 0), min(xs.max() + pad + 1, img.shape[1])
    return img[y0:y1, x0:x1]


def _square(x, y, half, color, lw):
    from matplotlib.patches import Rectangle

    return Rectangle((x - half, y - half), 2 * half, 2 * half, fill=False, edgecolor=color, lw=lw, zorder=3)


def _legend_square(color, label):
    from matplotlib.lines import Line2D

    return Line2D([], [], marker="s", ms=9, ls="none", markerfacecolor="none", markeredgecolor=color,
                  markeredgewidth=2, label=label)
