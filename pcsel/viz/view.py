"""The 3-D view of a selection: Open3D's viewer, or the same scene off-screen.

The representatives (or all components, or one level's) are drawn coloured
by path, each under its own name (``L3:0 path 1``) so a user can toggle them
in the viewer's geometry list. Nested isosurfaces hide each other, so the
scene is clipped like the paper's Fig. 4: the half of every component facing
the camera is cut away by a vertical plane through its centre, so nested
shells open up and no component disappears (``clip=False`` draws whole
surfaces). Along a path the colour lightens with the level. ``screenshot=`` renders the same
scene with the off-screen renderer -- no window, works headless without a
GPU.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError, ParameterError, check_int
from .render import PATH_COLORS, VIEW_DIRECTION, RenderError, Shape, _unit, component_shape, get_renderer

__all__ = ["SceneItem", "Scene", "view_scene", "view", "clip_shape", "viewer_geometries", "SCREENSHOT_FORMATS",
           "screenshot_path"]

#: File extensions a screenshot can be written as (PIL picks the format from it).
SCREENSHOT_FORMATS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")


def screenshot_path(path, param: str = "'screenshot'", func: str = "view") -> Path:
    """``path`` as the screenshot file, checked before anything is rendered.

    Raises
    ------
    ParameterError
        One line naming ``param``: no or an unknown extension (the accepted ones
        listed), an existing folder, or a parent that is a file.
    """
    out = Path(path)
    rule = f"The {param} parameter of {func} must be an image file name ending in {', '.join(SCREENSHOT_FORMATS)}"
    if out.is_dir():
        raise ParameterError(f"{rule}; {str(out)!r} is a folder.")
    if out.suffix.lower() not in SCREENSHOT_FORMATS:
        raise ParameterError(f"{rule}. Got {str(out)!r} instead.")
    if any(p.exists() and not p.is_dir() for p in out.parents):
        raise ParameterError(f"{rule}, in a folder; {str(out)!r} is inside a file.")
    return out


@dataclass(frozen=True)
class SceneItem:
    """One drawn component: its name, node, path and colour."""

    name: str
    node: tuple
    path: int
    color: tuple


@dataclass(frozen=True)
class Scene:
    """What :func:`view` draws.

    Attributes
    ----------
    items : list of SceneItem
    shapes : list of Shape
        The (clipped) geometry of each item, same order.
    screenshot : Path or None
        The PNG written, when asked for.
    """

    items: list
    shapes: list
    screenshot: Path | None = None

    @property
    def names(self) -> list:
        return [it.name for it in self.items]


def clip_shape(shape: Shape, center, normal) -> Shape:
    """Keep the triangles (points) of ``shape`` behind the plane through ``center``.

    Parameters
    ----------
    shape : Shape
    center : (3,) float
        A point of the clipping plane.
    normal : (3,) float
        Points towards the removed half (the camera).
    """
    side = (shape.vertices - np.asarray(center)) @ np.asarray(normal) <= 0
    if shape.is_cloud:
        return Shape(shape.vertices[side], shape.triangles, shape.color, shape.name)
    keep = side[shape.triangles].all(axis=1)
    if not keep.any():  # nothing left: draw nothing (not the vertices as a cloud)
        return Shape(shape.vertices[:0], shape.triangles[:0], shape.color, shape.name)
    return Shape(shape.vertices, shape.triangles[keep], shape.color, shape.name)


def view_scene(sel, *, level: int | None = None, all: bool = False, clip: bool = True,
               view_dir=VIEW_DIRECTION) -> Scene:
    """The components :func:`view` draws, coloured by path and (optionally) clipped.

    Parameters
    ----------
    sel : Selection
    level : int, optional
        Only this level (index), all its components.
    all : bool
        All components instead of the representatives.
    clip : bool
        Cut away the half of every component facing the camera (a vertical
        plane through its bounding-box centre), as in the paper's Fig. 4.
    """
    if level is not None:
        levels = [lv["index"] for lv in sel.levels]
        if level not in levels:
            raise ParameterError(f"The 'level' parameter of view must be one of 0..{len(levels) - 1}. "
                                 f"Got {level!r} instead.")
        nodes = [c.node for c in sel.components if c.node[0] == level]
    elif all:
        nodes = [c.node for c in sel.components]
    else:
        nodes = [tuple(n) for n in sel.representatives]
    path_of = {tuple(n): k for k, p in enumerate(sel.paths) for n in p}
    items, shapes = [], []
    for n in nodes:
        k = path_of.get(n, 0)
        # the path's colour, lighter with the level, so nested surfaces of one path differ
        t = n[0] / max(len(sel.levels) - 1, 1)
        color = tuple(float(c + (1 - c) * 0.55 * t) for c in PATH_COLORS[k % len(PATH_COLORS)])
        shape = component_shape(sel, n, color)
        if shape is None:
            continue
        name = f"L{n[0]}:{n[1]} path {k + 1}"
        items.append(SceneItem(name, n, k, color))
        shapes.append(Shape(shape.vertices, shape.triangles, color, name))
    if clip:
        normal = _unit([VIEW_DIRECTION[0], VIEW_DIRECTION[1], 0.0])
        shapes = [clip_shape(s, (s.vertices.min(axis=0) + s.vertices.max(axis=0)) / 2, normal)
                  for s in shapes]
    return Scene(items, shapes)


def _has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")) or os.name == "nt"


def view(sel, *, level: int | None = None, all: bool = False, clip: bool = True, screenshot=None,
         width: int = 1280, height: int = 800) -> Scene:
    """Show a selection in Open3D's viewer, or render it to ``screenshot``.

    Parameters
    ----------
    sel : Selection
    level, all, clip
        What to draw (see :func:`view_scene`).
    screenshot : path, optional
        Write the scene off-screen to this image instead of opening a window
        (the extension picks the format: one of :data:`SCREENSHOT_FORMATS`).
    width, height : int
        Window / screenshot size in pixels.

    Returns
    -------
    Scene
        The drawn items (names, nodes, paths, colours).

    Raises
    ------
    ParameterError
        ``screenshot`` is not an image file name (checked before rendering).
    RenderError
        No display for the viewer (use ``screenshot``), or no off-screen
        rendering driver.
    """
    out = None if screenshot is None else screenshot_path(screenshot)  # before anything is drawn
    width, height = check_int("width", width, "view", 8), check_int("height", height, "view", 8)
    scene = view_scene(sel, level=level, all=all, clip=clip)
    bounds = _bounds(scene.shapes)
    if out is not None:
        from PIL import Image

        r = get_renderer(width, height)
        img = r.render(scene.shapes, center=bounds[0], radius=bounds[1])
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            Image.fromarray(img).save(out)
        except OSError as exc:
            raise InputError(f"{out}: cannot write the screenshot ({exc.strerror or exc}).") from None
        return Scene(scene.items, scene.shapes, out)
    if not _has_display():
        raise RenderError("no display for the viewer (DISPLAY is not set); use --screenshot FILE.png "
                          "to render the view off-screen.")
    _show(scene, width, height)
    return scene


def _bounds(shapes):
    vs = [s.vertices for s in shapes if len(s.vertices)]
    if not vs:
        return np.zeros(3), 1.0
    allv = np.concatenate(vs)
    c = (allv.min(axis=0) + allv.max(axis=0)) / 2
    return c, float(np.linalg.norm(allv - c, axis=1).max())


def viewer_geometries(scene: Scene) -> list:
    """The named geometries :func:`view` hands to Open3D's viewer.

    Returns
    -------
    list of dict
        ``name``, ``geometry`` (tensor mesh or cloud), ``material``: one
        per item of ``scene``; the viewer lists them by name with a
        check box each.
    """
    import open3d as o3d
    from open3d.visualization import rendering

    geoms = []
    for item, s in zip(scene.items, scene.shapes):
        mat = rendering.MaterialRecord()
        mat.base_color = [*item.color, 1.0]
        if s.is_cloud:
            g = o3d.t.geometry.PointCloud(o3d.core.Tensor(s.vertices.astype(np.float32)))
            mat.shader = "defaultUnlit"
            mat.point_size = 3.0
        else:
            g = o3d.t.geometry.TriangleMesh()
            g.vertex.positions = o3d.core.Tensor(s.vertices.astype(np.float32))
            g.triangle.indices = o3d.core.Tensor(s.triangles.astype(np.int32))
            g.compute_vertex_normals()
            nrm = g.vertex.normals.numpy()
            if len(nrm) and (nrm * (s.vertices - s.vertices.mean(axis=0))).sum() < 0:
                g.vertex.normals = o3d.core.Tensor(-nrm)  # marching cubes may point inwards
            mat.shader = "defaultLit"
        geoms.append({"name": item.name, "geometry": g, "material": mat})
    return geoms


def _show(scene: Scene, width: int, height: int) -> None:  # pragma: no cover - needs a display
    import open3d as o3d

    geoms = viewer_geometries(scene)
    c, r = _bounds(scene.shapes)
    eye = c + _unit(VIEW_DIRECTION) * r * 3.0
    o3d.visualization.draw(geoms, title="pcsel view", width=width, height=height, show_ui=True,
                           lookat=c.astype(np.float32), eye=eye.astype(np.float32),
                           up=np.array([0, 0, 1], np.float32))
