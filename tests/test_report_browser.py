"""The HTML report in a real headless browser (Debian chromium driven by Playwright).

No browser download: Playwright's Python package drives the system chromium
through ``executable_path``. Skipped when either is missing. The report uses
stand-in thumbnails (one solid grey per node) so no rendering is needed;
tests/test_viz.py checks the real renders.
"""

from __future__ import annotations

import io
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

import pcsel
from pcsel.matching import Edge
from pcsel.selection import ComponentRecord, SegmentRecord, Selection
from pcsel.viz.render import Thumbnail, png_bytes

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run"]

sync_api = pytest.importorskip("playwright.sync_api", reason="needs Playwright: pip install playwright")
if not Path(CHROMIUM).exists():
    pytest.skip("needs chromium (Debian: apt-get install chromium)", allow_module_level=True)


def grey(k: int) -> int:
    return 40 + (k * 23) % 180


def stand_in_thumbnails(sel) -> dict:
    out = {}
    for k, c in enumerate(sel.components):
        img = np.full((24, 24, 3), grey(k), dtype=np.uint8)
        out[c.node] = Thumbnail(c.node, png_bytes(img), png_bytes(np.repeat(np.repeat(img, 4, 0), 4, 1)), 0.0, False)
    return out


def big_selection(levels: int = 40, paths: int = 8) -> Selection:
    """Hundreds of nodes: ``paths`` paths over all ``levels`` levels, greedy-like segments."""
    comps, edges, all_paths, segs = [], [], [], []
    for p in range(paths):
        nodes = [(lv, p) for lv in range(levels)]
        all_paths.append(nodes)
        comps += [ComponentRecord(lv, p, 100.0 + lv, 16, 256, (0.0, 0.0, 0.0)) for lv, _ in nodes]
        edges += [Edge(nodes[i], nodes[i + 1], 0.1 * i) for i in range(levels - 1)]
        for s in range(0, levels - 1, 4):
            seg = nodes[s:s + 5]
            segs.append(SegmentRecord(p, tuple(seg), tuple(0.1 * j for j in range(1, len(seg) - 1))))
    comps.sort(key=lambda c: c.node)
    reps = sorted({s.start for s in segs} | {s.end for s in segs})
    return Selection(version="test", parameters=dict(epsilon=1.0, epsilon_unit=1.0, epsilon_world=1.0,
                                                     min_area=0.0, source="big"),
                     levels=[dict(index=i, value=float(i), source="", components=paths, dropped=[])
                             for i in range(levels)],
                     components=comps, edges=edges, paths=all_paths, segments=segs, representatives=reps,
                     baselines={"contour-tree": [all_paths[0][0], all_paths[0][-1]]})


@pytest.fixture(scope="module")
def sel() -> Selection:
    s = pcsel.select(pcsel.datasets.gauss_blob(n=32), epsilon=4, levels=10, coarse_points=64, dense_points=256)
    s.baselines = {"contour-tree": [s.paths[0][0], s.paths[0][-1], s.paths[1][0]]}
    return s


@pytest.fixture(scope="module")
def report(sel, tmp_path_factory) -> Path:
    return pcsel.viz.write_report(sel, tmp_path_factory.mktemp("html") / "report.html",
                                  thumbnails=stand_in_thumbnails(sel))


@pytest.fixture(scope="module")
def browser():
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS, timeout=60_000)
        yield b
        b.close()


class Page:
    """A loaded report with every console error and request recorded."""

    def __init__(self, browser, path: Path, inline: bool = False):
        self.errors, self.requests = [], []
        self.ctx = browser.new_context(viewport={"width": 1400, "height": 850})
        self.page = self.ctx.new_page()
        self.page.set_default_timeout(15_000)
        self.page.on("console", lambda m: self.errors.append(m.text) if m.type == "error" else None)
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))
        self.page.on("requestfailed", lambda r: self.errors.append("failed " + r.url[:80]))

        def route(r):
            self.requests.append(r.request.url)
            if r.request.url.startswith(("file:", "data:")):
                r.continue_()
            else:
                r.abort()

        self.page.route("**/*", route)
        self.page.on("request", lambda r: self.requests.append(r.url))
        self.page.goto(path.as_uri())
        # the report itself, or (inline: a notebook output) the report in the page's one iframe
        self.view = self.page.main_frame
        if inline:
            self.view = self.page.wait_for_selector("iframe.pcsel-report", state="attached").content_frame()
        self.view.wait_for_function("window.pcselReport !== undefined")

    def close(self):
        self.ctx.close()


@pytest.fixture
def page(browser, report):
    p = Page(browser, report)
    yield p
    p.close()


def png_pixels(png: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def test_loads_without_errors_or_network(page):
    page.page.wait_for_timeout(200)
    assert page.errors == []
    assert page.requests and all(u.startswith(("file:", "data:")) for u in page.requests), page.requests


def test_one_node_per_component_each_showing_its_image(page, sel):
    nodes = page.page.locator("#nodes .node")
    assert nodes.count() == len(sel.components)
    ids = nodes.evaluate_all("els => els.map(e => e.dataset.id)")
    assert ids == [f"{c.level},{c.component}" for c in sel.components]
    hrefs = page.page.locator("#nodes .node image").evaluate_all("els => els.map(e => e.getAttribute('href'))")
    assert len(hrefs) == len(sel.components) and all(h.startswith("data:image/png;base64,") for h in hrefs)
    # the image is really drawn: the middle of the node has the node's own grey
    for k in (0, len(sel.components) - 1):
        shot = png_pixels(nodes.nth(k).locator("image").screenshot())
        h, w = shot.shape[:2]
        centre = shot[h // 3:2 * h // 3, w // 3:2 * w // 3].reshape(-1, 3).astype(int)
        assert np.abs(np.median(centre, axis=0) - grey(k)).max() <= 3
    # representatives outlined, the level value under every column
    assert page.page.locator("#nodes .node.rep").count() == len(sel.representatives)
    labels = page.page.locator("#cols .level-label").all_text_contents()
    assert len(labels) == len(sel.levels)
    assert float(labels[0]) == pytest.approx(sel.levels[0]["value"], rel=1e-3)


def test_click_node_fills_the_detail_panel(page, sel):
    non_rep = next(c for c in sel.components if c.node not in set(sel.representatives))
    page.page.click(f'.node[data-id="{non_rep.level},{non_rep.component}"]')
    assert page.page.text_content("#detail-title") == f"Component L{non_rep.level}:{non_rep.component}"
    assert page.page.get_attribute("#detail-img", "src").startswith("data:image/png;base64,")
    rows = dict(page.page.locator("#detail-table tr").evaluate_all(
        "trs => trs.map(tr => [tr.cells[0].textContent, tr.cells[1].textContent])"))
    assert float(rows["level value"]) == pytest.approx(sel.levels[non_rep.level]["value"], rel=1e-5)
    assert float(rows["area"]) == pytest.approx(non_rep.area, rel=1e-3)
    assert rows["points (coarse / dense)"] == f"{non_rep.coarse_points} / {non_rep.dense_points}"
    assert rows["selected by pcsel"] == "no"
    seg = next(s for s in sel.segments if non_rep.node in s.nodes[1:-1])
    dev = seg.deviations[seg.nodes.index(non_rep.node) - 1]
    assert float(rows["deviation from interpolation"].split()[0]) == pytest.approx(dev, rel=1e-3)
    assert float(rows["segment max deviation"].split()[0]) == pytest.approx(seg.max_deviation, rel=1e-3)
    rep = sel.representatives[0]
    page.page.click(f'.node[data-id="{rep[0]},{rep[1]}"]')
    rows = dict(page.page.locator("#detail-table tr").evaluate_all(
        "trs => trs.map(tr => [tr.cells[0].textContent, tr.cells[1].textContent])"))
    assert rows["selected by pcsel"] == "yes" and rows["chosen by contour-tree"] == "yes"
    assert page.errors == []


def test_click_path_highlights_it_and_plots_deviation(page, sel):
    k = 1
    path = sel.paths[k]
    page.page.locator(f'.edge[data-path="{k}"] .hit').first.click()
    hl = page.page.locator("#nodes .node.hl").evaluate_all("els => els.map(e => e.dataset.id)")
    assert sorted(hl) == sorted(f"{lv},{c}" for lv, c in path)
    assert page.page.locator(".edge.hl").count() == len(path) - 1
    assert page.page.text_content("#path-title") == f"Path {k + 1}"
    # one point per node (representatives as red squares at 0), one line per segment, the epsilon line
    assert page.page.locator("#devplot circle, #devplot rect.rep").count() == len(path)
    reps_on_path = sum(1 for n in path if n in set(sel.representatives))
    assert page.page.locator("#devplot rect.rep").count() == reps_on_path
    assert page.page.locator("#devplot polyline").count() == sum(1 for s in sel.segments if s.path == k)
    assert page.page.locator("#devplot line.eps").count() == 1
    # another path replaces the highlight; clicking the background clears it
    page.page.locator('.edge[data-path="0"] .hit').first.click()
    assert page.page.locator("#nodes .node.hl").count() == len(sel.paths[0])
    page.page.mouse.click(300, 800)
    assert page.page.locator(".hl").count() == 0


def test_edge_hover_shows_distance(page, sel):
    e = sel.edges[0]
    page.page.locator(f'.edge[data-source="{e.source[0]},{e.source[1]}"] .hit').hover()
    tip = page.page.locator("#tooltip")
    assert tip.is_visible()
    assert float(re.search(r"distance ([0-9.e+-]+)", tip.text_content()).group(1)) == pytest.approx(e.distance, rel=1e-3)


def test_representatives_only_toggle(page, sel):
    reps = {f"{lv},{c}" for lv, c in sel.representatives}
    base = {f"{lv},{c}" for lv, c in sel.baselines["contour-tree"]}
    page.page.check("#mode-reps")
    visible = page.page.locator("#nodes .node").evaluate_all(
        "els => els.filter(e => getComputedStyle(e).display !== 'none').map(e => e.dataset.id)")
    assert set(visible) == reps | base
    shown = "els => els.map(e => getComputedStyle(e).display !== 'none')"
    assert not any(page.page.locator(".edge").evaluate_all(shown))
    # representative-to-representative links instead, one per segment (SVG lines: test the style)
    links = page.page.locator(".link").evaluate_all(shown)
    assert len(links) == sum(1 for s in sel.segments if s.start != s.end) and all(links)
    page.page.uncheck("#baseline-0")  # hide the baseline: only pcsel's representatives are left
    visible = page.page.locator("#nodes .node").evaluate_all(
        "els => els.filter(e => getComputedStyle(e).display !== 'none').map(e => e.dataset.id)")
    assert set(visible) == reps
    assert page.page.locator(".bl-mark").first.is_hidden()
    page.page.check("#mode-full")
    assert page.page.locator("#nodes .node:visible").count() == len(sel.components)


def test_pan_and_zoom(page):
    vp = lambda: page.page.get_attribute("#viewport", "transform")  # noqa: E731
    scale = lambda: float(re.search(r"scale\(([0-9.e+-]+)\)", vp()).group(1))  # noqa: E731
    k0 = scale()
    page.page.mouse.move(500, 400)
    page.page.mouse.wheel(0, -300)
    page.page.wait_for_timeout(50)
    assert scale() > k0 * 1.3
    before = vp()
    page.page.mouse.move(500, 700)
    page.page.mouse.down()
    page.page.mouse.move(600, 650, steps=5)
    page.page.mouse.up()
    assert vp() != before and page.page.locator(".hl").count() == 0  # a drag is not a click
    page.page.click("#fit")
    assert scale() == pytest.approx(k0, rel=1e-6)


def test_hundreds_of_nodes(browser, tmp_path):
    sel = big_selection()
    path = pcsel.viz.write_report(sel, tmp_path / "big.html", thumbnails=stand_in_thumbnails(sel))
    p = Page(browser, path)
    try:
        assert p.page.locator("#nodes .node").count() == len(sel.components) == 320
        assert p.page.locator("#nodes .node.rep").count() == len(sel.representatives)
        scale = float(re.search(r"scale\(([0-9.e+-]+)\)", p.page.get_attribute("#viewport", "transform")).group(1))
        assert scale < 0.5  # fitted: the whole graph is in view
        p.page.click('.node[data-id="20,3"]')
        assert p.page.locator("#nodes .node.hl").count() == 40
        assert p.errors == []
    finally:
        p.close()


# ----------------------------------------------------------------------------- the notebook repr

def notebook_page(tmp_path: Path, fragment: str, hidden: bool = False) -> Path:
    """A page holding ``fragment`` as Jupyter puts an output's HTML into the notebook's page
    (``hidden``: in a collapsed output, laid out only when it is shown)."""
    path = tmp_path / "notebook.html"
    style = ' style="display:none"' if hidden else ""
    path.write_text('<!DOCTYPE html><html><head><meta charset="utf-8"><title>notebook</title></head><body>'
                    f'<div class="cell">In [1]: sel</div><div class="output_html"{style}>' + fragment
                    + '</div></body></html>', encoding="utf-8")
    return path


def check_inline_view(p: Page, sel, images: bool) -> None:
    """The repr's iframe holds the working graph view of ``sel``, offline."""
    f = p.view
    # fitted into the iframe: the whole graph in view
    box = f.locator("#viewport").bounding_box()
    graph = f.locator("#graph").bounding_box()
    assert box["width"] > 0.5 * graph["width"] or box["height"] > 0.3 * graph["height"], (box, graph)
    assert box["x"] >= graph["x"] - 1 and box["x"] + box["width"] <= graph["x"] + graph["width"] + 1
    nodes = f.locator("#nodes .node")
    assert nodes.count() == len(sel.components)
    assert f.locator("#nodes .node.rep").count() == len(sel.representatives)
    if images:
        assert f.locator("#nodes .node image").count() == len(sel.components)
    else:  # no renders: each node shows its name, and there is no image to load
        assert f.locator("#nodes .node image").count() == 0
        assert f.locator("#nodes .node-label").all_text_contents() == [f"L{c.level}:{c.component}"
                                                                       for c in sel.components]
    non_rep = next(c for c in sel.components if c.node not in set(sel.representatives))
    f.click(f'.node[data-id="{non_rep.level},{non_rep.component}"]')
    assert f.text_content("#detail-title") == f"Component L{non_rep.level}:{non_rep.component}"
    rows = dict(f.locator("#detail-table tr").evaluate_all(
        "trs => trs.map(tr => [tr.cells[0].textContent, tr.cells[1].textContent])"))
    assert float(rows["area"]) == pytest.approx(non_rep.area, rel=1e-3)
    assert rows["selected by pcsel"] == "no"
    k = 1
    f.locator(f'.edge[data-path="{k}"] .hit').first.click()
    assert f.locator("#nodes .node.hl").count() == len(sel.paths[k])
    # the summary above the view, the page's own text
    assert p.page.text_content(".pcsel-selection pre") == sel.summary()
    p.page.wait_for_timeout(200)
    assert p.errors == []
    assert p.requests and all(u.startswith(("file:", "data:")) for u in p.requests), p.requests


def test_notebook_repr_of_a_fresh_selection(browser, sel, tmp_path, monkeypatch):
    import time

    import pcsel.viz.render as render

    def no_render(*a, **k):
        raise AssertionError("the notebook repr must not render")

    monkeypatch.setattr(render, "render_component", no_render)
    t0 = time.perf_counter()
    fragment = sel._repr_html_()
    assert time.perf_counter() - t0 < 2.0
    assert fragment.startswith('<div class="pcsel-selection">') and "<iframe" in fragment
    assert "<script" not in fragment.split("srcdoc=", 1)[1]  # the page is escaped inside the attribute
    p = Page(browser, notebook_page(tmp_path, fragment), inline=True)
    try:
        check_inline_view(p, sel, images=False)
    finally:
        p.close()


def test_notebook_repr_of_a_loaded_selection_and_show_with_renders(browser, sel, tmp_path):
    from pcsel.viz.notebook import show

    loaded = Selection.load(sel.save(tmp_path / "res"))
    assert loaded._repr_html_() == sel._repr_html_()
    # in a collapsed output: the iframe has no size when its script runs, and is fitted once shown
    p = Page(browser, notebook_page(tmp_path, loaded._repr_html_(), hidden=True), inline=True)
    try:
        transform = "document.getElementById('viewport').getAttribute('transform')"
        assert p.view.evaluate(transform) is None  # not fitted into a box of no size
        p.page.evaluate("document.querySelector('.output_html').style.display = 'block'")
        for _ in range(100):  # (wait_for_function polls with eval, which the page's CSP forbids)
            if p.view.evaluate(transform):
                break
            p.page.wait_for_timeout(50)
        check_inline_view(p, loaded, images=False)
    finally:
        p.close()
    view = show(loaded, thumbnails=stand_in_thumbnails(loaded), height=500)
    assert 'height:500px' in view._repr_html_()
    p = Page(browser, notebook_page(tmp_path, view._repr_html_()), inline=True)
    try:
        check_inline_view(p, loaded, images=True)
    finally:
        p.close()
