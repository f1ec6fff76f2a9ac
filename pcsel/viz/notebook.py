"""Selections in Jupyter: the report's page, inline.

A :class:`~pcsel.Selection` shown in a notebook (``sel`` at the end of a cell:
``Selection._repr_html_``) is its summary and the graph view of ``pcsel
report`` -- the same self-contained page (:func:`pcsel.viz.report.render_html`),
put in an ``<iframe srcdoc="...">`` (HTML-escaped, sandboxed to scripts only),
so it needs no network, no file and no server, and its styles and scripts
cannot touch the notebook's.

The repr renders nothing: nodes without a render show their name
(``L3:0``) and the page is ready in milliseconds, for a fresh
:func:`pcsel.select` result as for a loaded results folder. Renders are
opt-in with :func:`show`: ``show(sel, thumbnails="res/thumbnails")`` uses
the renders ``pcsel report`` cached there and renders (and keeps there)
the missing ones; ``thumbnails=True`` renders everything (0.2-0.6 s per
component); a dict from :func:`pcsel.viz.render_thumbnails` is used as it is.
"""

from __future__ import annotations

import html

from .report import render_html, report_data

__all__ = ["notebook_html", "show", "NotebookView", "HEIGHT"]

#: Height of the inline view, pixels.
HEIGHT = 640


def notebook_html(sel, thumbnails: dict | None = None, *, height: int = HEIGHT, title: str | None = None) -> str:
    """The summary and the report page of ``sel`` in an iframe, as one HTML fragment.

    Parameters
    ----------
    sel : Selection
    thumbnails : dict, optional
        Renders per node (:func:`pcsel.viz.render_thumbnails`); None: none.
    height : int
        Pixel height of the iframe.
    title : str, optional
        The page's title (default ``pcsel: <source>``).
    """
    from ..errors import check_int

    height = check_int("height", height, "notebook_html", 100)
    page = render_html(report_data(sel, thumbnails or {}, title=title))
    summary = html.escape(sel.summary())
    return (f'<div class="pcsel-selection">'
            f'<pre style="margin:0 0 6px 0;white-space:pre-wrap">{summary}</pre>'
            f'<iframe class="pcsel-report" title="pcsel graph view" sandbox="allow-scripts" '
            f'style="width:100%;height:{height}px;border:1px solid #ccc" '
            f'srcdoc="{html.escape(page, quote=True)}"></iframe></div>')


class NotebookView:
    """An HTML fragment Jupyter shows (what :func:`show` returns)."""

    def __init__(self, fragment: str):
        self.html = fragment

    def _repr_html_(self) -> str:
        return self.html

    def __repr__(self) -> str:
        return f"NotebookView({len(self.html)} characters of HTML)"


def show(sel, thumbnails=None, *, cache=None, height: int = HEIGHT, size: int = 96, detail_size: int = 384,
         title: str | None = None) -> NotebookView:
    """The inline view of ``sel``, with renders when asked.

    Parameters
    ----------
    sel : Selection
    thumbnails : None, False, True, path or dict
        None / False: no renders (as the repr); True: render every component
        (no cache folder); a folder (``"res/thumbnails"``): cached renders
        read from it, missing ones rendered and kept there; a dict: those
        renders.
    cache : None, path, URL or pcsel.cache.Cache
        Stage cache that also keeps renders (see :func:`pcsel.viz.render_thumbnails`).
    height : int
        Pixel height of the view.
    size, detail_size : int
        Render sizes.
    """
    if thumbnails is None or thumbnails is False:
        renders = None
    elif isinstance(thumbnails, dict):
        renders = thumbnails
    else:
        from .render import render_thumbnails

        folder = None if thumbnails is True else thumbnails
        renders = render_thumbnails(sel, cache_dir=folder, cache=cache, size=size, detail_size=detail_size)
    return NotebookView(notebook_html(sel, renders, height=height, title=title))
