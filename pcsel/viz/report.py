"""The HTML graph view: one self-contained file (no network at all).

The graph of the paper's Fig. 1: square nodes showing a render of their
component, one column per level (value underneath), paths as rows with the
long ones near the vertical centre, matching edges with their distance on
hover, pcsel's representatives outlined in red and other methods' choices
(``sel.baselines``) marked beside them. Clicking a node shows its large
render and statistics; clicking a path (an edge, or any of its nodes)
highlights it and plots each node's deviation against epsilon. With
``parameters["method"]`` set to a baseline, the red outlines are that
method's representatives (the selection's), and pcsel's are a baseline. Scripts,
styles and images (base64 PNG) are all inside the file.
"""

from __future__ import annotations

import base64
import json
import os
from importlib import resources
from pathlib import Path

from ..errors import InputError
from .layout import graph_layout
from .render import Progress, render_thumbnails

__all__ = ["write_report", "report_data", "node_deviations"]

#: Pixel size of a node and the gaps between nodes in the graph's own units.
NODE, GAP_X, GAP_Y = 96, 36, 40

BASELINE_COLORS = ["#2e7d32", "#8e24aa", "#ef6c00", "#00838f", "#5d4037"]


def _id(node) -> str:
    return f"{node[0]},{node[1]}"


def _uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def node_deviations(sel) -> dict:
    """Each node's segment and deviation.

    Returns
    -------
    dict (level, component) -> (segment index or None, deviation)
        Interior nodes of a segment get its deviation (world units);
        representatives (segment ends) get 0 and the first segment they
        end.
    """
    out = {}
    for k, seg in enumerate(sel.segments):
        for j, n in enumerate(seg.nodes):
            n = tuple(n)
            if 0 < j < len(seg.nodes) - 1:
                out[n] = (k, float(seg.deviations[j - 1]))
            elif n not in out:
                out[n] = (k, 0.0)
    return out


def deviation_text(parameters: dict) -> str:
    """How the run measured deviations, in words (``parameters.deviation``; older results: samples)."""
    if parameters.get("deviation", "samples") == "surface":
        return "surface deviation (advected end meshes vs the node's mesh)"
    return "sample deviation (Hausdorff of the dense clouds)"


def report_data(sel, thumbnails: dict, *, title: str | None = None) -> dict:
    """Everything the page shows, as JSON-ready data (images as data URIs)."""
    layout = graph_layout(sel)
    devs = node_deviations(sel)
    reps = set(map(tuple, sel.representatives))
    path_of = {tuple(n): k for k, p in enumerate(sel.paths) for n in p}
    extra = len(sel.paths)
    baseline_of: dict = {}
    for name, nodes in sel.baselines.items():
        for n in nodes:
            baseline_of.setdefault(tuple(n), []).append(name)
    values = {lv["index"]: lv["value"] for lv in sel.levels}
    nodes = []
    paths = [dict(nodes=[_id(n) for n in p], segments=[]) for p in sel.paths]
    for c in sel.components:
        n = c.node
        if n not in path_of:  # a node on no path gets a path of its own
            path_of[n] = extra
            paths.append(dict(nodes=[_id(n)], segments=[]))
            extra += 1
        col, row = layout.positions[n]
        seg, dev = devs.get(n, (None, 0.0))
        th = thumbnails.get(n)
        nodes.append(dict(
            id=_id(n), level=n[0], component=n[1], label=f"L{n[0]}:{n[1]}", value=values.get(n[0]),
            col=col, row=row, area=c.area, coarse=c.coarse_points, dense=c.dense_points,
            centroid=[float(x) for x in c.centroid], path=path_of[n], segment=seg, deviation=dev,
            rep=n in reps, baselines=baseline_of.get(n, []),
            thumb=_uri(th.thumb) if th else "", detail=_uri(th.detail) if th else ""))
    segments = []
    for k, s in enumerate(sel.segments):
        segments.append(dict(path=s.path, nodes=[_id(n) for n in s.nodes],
                             deviations=[float(d) for d in s.deviations], max_deviation=s.max_deviation))
        paths[s.path]["segments"].append(k)
    p = sel.parameters
    eps = p.get("epsilon")
    stats = (f"{len(sel.levels)} levels, {len(sel.components)} components, {len(sel.paths)} paths, "
             f"{len(sel.representatives)} representatives, \u03b5 = {eps:g}"
             + (f" cells = {p['epsilon_world']:.4g}" if p.get("epsilon_unit", 1) != 1 else "")
             + f", {deviation_text(p)}"
             + (f"; representatives of {p['method']} (pcsel's are the baseline 'pcsel')"
                if p.get("method", "pcsel") != "pcsel" else ""))
    return dict(
        title=title or f"pcsel: {p.get('source', 'selection')}",
        stats=stats,
        epsilon=eps, epsilon_world=float(p.get("epsilon_world", eps)), deviation=deviation_text(p),
        levels=[dict(index=lv["index"], value=lv["value"], why=lv.get("why")) for lv in sel.levels],
        nodes=nodes,
        edges=[dict(source=_id(e.source), target=_id(e.target), distance=float(e.distance),
                    path=path_of.get(tuple(e.source), 0)) for e in sel.edges],
        paths=paths, segments=segments,
        representatives=len(sel.representatives),
        method=str(p.get("method", "pcsel")),
        baselines={k: [_id(n) for n in v] for k, v in sel.baselines.items()},
        baseline_colors=BASELINE_COLORS,
        notes=list(sel.notes),
        layout=dict(node=NODE, gap_x=GAP_X, gap_y=GAP_Y, columns=layout.columns, rows=layout.rows),
    )


def render_html(data: dict) -> str:
    """The page for ``data`` (from :func:`report_data`)."""
    template = resources.files(__package__).joinpath("report_template.html").read_text(encoding="utf-8")
    # "</" inside the JSON would end the <script> element early
    blob = json.dumps(data, allow_nan=False, separators=(",", ":")).replace("</", "<\\/")
    title = (data["title"].replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;"))
    return template.replace("__TITLE__", title, 1).replace("__DATA__", blob, 1)


def write_report(sel, path, *, cache_dir=None, cache=None, thumbnails: dict | None = None, size: int = 96,
                 detail_size: int = 384, title: str | None = None, progress: Progress | None = None) -> Path:
    """Write the interactive HTML graph view of a selection.

    Parameters
    ----------
    sel : Selection
    path : path
        The HTML file to write (a folder gets ``report.html`` inside).
    cache_dir : path, optional
        Thumbnail cache (``RESULTS/thumbnails`` from the CLI); None renders
        everything.
    cache : None, path, URL or pcsel.cache.Cache, optional
        Stage cache that also keeps the renders (see :func:`render_thumbnails`).
    thumbnails : dict, optional
        Renders from :func:`pcsel.viz.render_thumbnails` to use instead.
    size, detail_size : int
        Pixel size of node thumbnails and of the detail render.
    title : str, optional
    progress : callable(stage, done, total), optional

    Returns
    -------
    Path
        The file written.
    """
    out = Path(path)
    if out.is_dir():
        out = out / "report.html"
    if thumbnails is None:
        thumbnails = render_thumbnails(sel, cache_dir=cache_dir, cache=cache, size=size, detail_size=detail_size,
                                       progress=progress)
    html = render_html(report_data(sel, thumbnails, title=title))
    tmp = out.with_name(f".{out.name}.tmp")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_text(html, encoding="utf-8")
        os.replace(tmp, out)
    except OSError as exc:
        raise InputError(f"{out}: cannot write the report ({exc.strerror or exc}).") from None
    return out
