"""Off-screen renders of components: graph thumbnails, detail views, scenes.

Rendering runs on Open3D's Filament renderer without a window, so it works
on a headless machine without a GPU (software Vulkan via Mesa lavapipe, or
EGL). Two rules keep it from hanging (a known OffscreenRenderer problem):
only *tensor* geometry is added, and one renderer is created and reused for
every image of a size (there is never more than one alive: two make
Filament abort at exit).

Shading is done here, not by Filament: every vertex gets a two-sided
Lambert + Blinn-Phong colour for a light near the camera, and the mesh is
drawn with the unlit shader. Marching-cubes normals point inwards or
outwards depending on the data; two-sided shading looks the same either
way, and it is ~3x faster than Filament's lit shader on a CPU.

Thumbnails are cached in a folder (normally ``RESULTS/thumbnails/``), keyed
by node and a hash of the mesh and the render settings, so a second report
on the same results renders nothing.
"""

from __future__ import annotations

import atexit
import contextlib
import hashlib
import io
import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import PcselError

__all__ = ["Shape", "Thumbnail", "RenderError", "Renderer", "get_renderer", "render_thumbnails",
           "render_component", "component_shape", "png_bytes", "PATH_COLORS", "SURFACE_COLOR",
           "VIEW_DIRECTION", "RENDER_VERSION"]

#: Bump when the look of renders changes: invalidates cached thumbnails.
RENDER_VERSION = 2

#: Direction from the scene centre to the camera (world axes, z up).
VIEW_DIRECTION = (0.6, -1.0, 0.7)

#: Colour of a surface in thumbnails and detail renders (RGB in [0, 1]).
SURFACE_COLOR = (0.86, 0.56, 0.32)

#: Colours of paths in the viewer and figures (tab10 without red, which marks selection).
PATH_COLORS = ((0.12, 0.47, 0.71), (1.0, 0.50, 0.05), (0.17, 0.63, 0.17), (0.58, 0.40, 0.74),
               (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.50, 0.50, 0.50), (0.74, 0.74, 0.13),
               (0.09, 0.75, 0.81))

Progress = Callable[[str, int, int], None]


class RenderError(PcselError):
    """Off-screen rendering is not available (no Vulkan/EGL driver)."""


@dataclass(frozen=True)
class Shape:
    """One thing to draw.

    Attributes
    ----------
    vertices : (V, 3) float64 ndarray
        Vertex or point coordinates, world units.
    triangles : (T, 3) int ndarray
        Triangles; ``(0, 3)`` draws ``vertices`` as points.
    color : (3,) tuple of float
        Base RGB colour in [0, 1].
    name : str
        Name of the geometry (the viewer lists these).
    """

    vertices: np.ndarray
    triangles: np.ndarray
    color: tuple = SURFACE_COLOR
    name: str = "shape"

    @property
    def is_cloud(self) -> bool:
        return self.triangles.shape[0] == 0


@dataclass(frozen=True)
class Thumbnail:
    """The renders of one node.

    Attributes
    ----------
    node : (level, component)
    thumb : bytes
        PNG, ``size`` x ``size``.
    detail : bytes
        PNG, ``detail_size`` x ``detail_size``.
    seconds : float
        Time spent rendering (0 when read from the cache).
    cached : bool
    """

    node: tuple
    thumb: bytes
    detail: bytes
    seconds: float
    cached: bool


# ----------------------------------------------------------------------------- shading

def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _vertex_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals, (V, 3) float64 (zero for unused vertices)."""
    v = vertices[triangles]
    fn = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    n = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(n, triangles[:, k], fn)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.where(length > 0, length, 1.0)


def _shade(normals: np.ndarray, color, view_dir: np.ndarray) -> np.ndarray:
    """Two-sided headlight shading, (V, 3) float32 colours in [0, 1]."""
    light = _unit(view_dir + np.array([-0.35, 0.0, 0.6]))
    half = _unit(light + view_dir)
    diffuse = np.abs(normals @ light)
    spec = np.abs(normals @ half) ** 40
    col = np.asarray(color)[None, :] * (0.28 + 0.72 * diffuse)[:, None] + 0.3 * spec[:, None]
    return np.clip(col, 0.0, 1.0).astype(np.float32)


def _depth_shade(points: np.ndarray, color, view_dir: np.ndarray) -> np.ndarray:
    """Points nearer the camera brighter (clouds have no normals), (P, 3) float32."""
    depth = points @ view_dir
    span = np.ptp(depth) if len(depth) else 0.0
    t = (depth - depth.min()) / span if span > 0 else np.ones_like(depth)
    col = np.asarray(color)[None, :] * (0.45 + 0.55 * t)[:, None]
    return np.clip(col, 0.0, 1.0).astype(np.float32)


# ----------------------------------------------------------------------------- renderer

@contextlib.contextmanager
def _quiet_stdout():
    """Filament prints its start-up banner on fd 1; keep it off our stdout."""
    try:
        sys.stdout.flush()
        saved = os.dup(1)
    except (OSError, ValueError, AttributeError):
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


class Renderer:
    """One Open3D off-screen renderer of ``width`` x ``height`` pixels, reused.

    Use :func:`get_renderer` rather than this class: Filament dislikes many
    renderers in one process.
    """

    def __init__(self, width: int, height: int):
        import open3d as o3d
        from open3d.visualization import rendering

        self._o3d = o3d
        self._rendering = rendering
        o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
        self.width, self.height = int(width), int(height)
        try:
            with _quiet_stdout():
                self._r = rendering.OffscreenRenderer(self.width, self.height)
        except Exception as exc:  # Open3D raises RuntimeError without a driver
            raise RenderError(
                f"cannot start off-screen rendering ({exc}); install a software Vulkan/EGL driver "
                "(Debian: apt-get install mesa-vulkan-drivers libegl1).") from None
        self._r.scene.view.set_post_processing(False)
        self._first = True
        self._unlit = rendering.MaterialRecord()
        self._unlit.shader = "defaultUnlit"

    def render(self, shapes: Sequence[Shape], *, view_dir=VIEW_DIRECTION, center=None, radius=None,
               background=(1.0, 1.0, 1.0), point_size: float = 3.0, fov: float = 30.0) -> np.ndarray:
        """Render ``shapes`` seen from ``view_dir``, framed to their bounds.

        Parameters
        ----------
        shapes : sequence of Shape
        view_dir : (3,) float
            Direction from the centre to the camera; z is up.
        center : (3,) float, optional
            Look-at point; default the centre of the shapes' bounding box.
        radius : float, optional
            Radius of the sphere to fit in view; default the largest distance
            of a vertex from ``center``.

        Returns
        -------
        (height, width, 3) uint8 ndarray
        """
        o3d = self._o3d
        scene = self._r.scene
        scene.clear_geometry()
        scene.set_background([*background, 1.0])
        view = _unit(view_dir)
        shapes = [s for s in shapes if len(s.vertices)]
        if shapes:
            allv = np.concatenate([s.vertices for s in shapes])
            if center is None:
                center = (allv.min(axis=0) + allv.max(axis=0)) / 2
            if radius is None:
                radius = float(np.linalg.norm(allv - center, axis=1).max())
        center = np.zeros(3) if center is None else np.asarray(center, dtype=np.float64)
        radius = float(radius) if radius and radius > 0 else 1.0
        for k, s in enumerate(shapes):
            pos = o3d.core.Tensor(np.ascontiguousarray(s.vertices, dtype=np.float32))
            mat = self._unlit
            if s.is_cloud:
                geom = o3d.t.geometry.PointCloud(pos)
                geom.point.colors = o3d.core.Tensor(_depth_shade(s.vertices, s.color, view))
                mat = self._rendering.MaterialRecord()
                mat.shader = "defaultUnlit"
                mat.point_size = float(point_size)
            else:
                geom = o3d.t.geometry.TriangleMesh()
                geom.vertex.positions = pos
                geom.triangle.indices = o3d.core.Tensor(np.ascontiguousarray(s.triangles, dtype=np.int32))
                geom.vertex.colors = o3d.core.Tensor(_shade(_vertex_normals(s.vertices, s.triangles),
                                                            s.color, view))
            scene.add_geometry(f"{k}:{s.name}", geom, mat)
        dist = radius / np.sin(np.radians(fov / 2)) * 1.04
        aspect = self.width / self.height
        if aspect < 1:  # fit the sphere horizontally too
            dist /= aspect
        eye = center + view * dist
        up = np.array([0.0, 0.0, 1.0]) if abs(view[2]) < 0.99 else np.array([0.0, 1.0, 0.0])
        self._r.setup_camera(fov, center.astype(np.float32), eye.astype(np.float32), up.astype(np.float32))
        scene.camera.set_projection(fov, aspect, max(dist - 2 * radius, dist * 1e-3), dist + 2 * radius,
                                    self._rendering.Camera.FovType.Vertical)
        if self._first:
            with _quiet_stdout():
                img = np.asarray(self._r.render_to_image())
            self._first = False
        else:
            img = np.asarray(self._r.render_to_image())
        scene.clear_geometry()
        return np.array(img[:, :, :3], dtype=np.uint8)

    def close(self) -> None:
        if getattr(self, "_r", None) is not None:
            self._r.scene.clear_geometry()
            del self._r
            self._r = None


_RENDERERS: dict[tuple[int, int], Renderer] = {}


def get_renderer(width: int, height: int | None = None) -> Renderer:
    """The process's renderer, of this size.

    Only one renderer is alive at a time: asking for another size closes
    the current one first (two live renderers make Filament abort at exit).
    """
    key = (int(width), int(height if height is not None else width))
    if key not in _RENDERERS:
        _close_renderers()
        _RENDERERS[key] = Renderer(*key)
    return _RENDERERS[key]


@atexit.register
def _close_renderers() -> None:
    for r in _RENDERERS.values():
        r.close()
    _RENDERERS.clear()


# ----------------------------------------------------------------------------- images

def png_bytes(image: np.ndarray, size: int | None = None, *, colors: int | None = 128) -> bytes:
    """Encode an (H, W, 3) uint8 image as PNG.

    Parameters
    ----------
    image : (H, W, 3) uint8 ndarray
    size : int, optional
        Down-sample (Lanczos) to this width first.
    colors : int or None
        Palette PNG with this many colours (median cut, no dither): a shaded
        surface on white loses nothing visible and the file is ~2.3x smaller,
        which matters for a report with hundreds of them. None keeps RGB.
    """
    from PIL import Image

    im = Image.fromarray(np.ascontiguousarray(image))
    if size is not None and im.width != size:
        im = im.resize((size, max(1, round(im.height * size / im.width))), Image.LANCZOS)
    if colors is not None:
        im = im.quantize(colors=colors, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    buf = io.BytesIO()
    im.save(buf, format="PNG", optimize=True)
    return buf.getvalue()


def component_shape(sel, node, color=SURFACE_COLOR) -> Shape | None:
    """The mesh of ``node`` (or its dense cloud when there is no mesh)."""
    node = tuple(node)
    surf = sel.surfaces.get(node)
    name = f"L{node[0]}:{node[1]}"
    if surf is not None and len(surf.vertices):
        return Shape(surf.vertices, surf.triangles, tuple(color), name)
    cloud = sel.dense.get(node)
    if cloud is None:
        cloud = sel.coarse.get(node)
    if cloud is not None and len(cloud):
        return Shape(cloud, np.zeros((0, 3), dtype=np.int32), tuple(color), name)
    return None


def render_component(shape: Shape | None, size: int = 384) -> np.ndarray:
    """Render one component framed to its own bounds, (size, size, 3) uint8."""
    r = get_renderer(size)
    if shape is None:
        return np.full((size, size, 3), 235, dtype=np.uint8)
    return r.render([shape])


def _shape_key(shape: Shape | None, size: int, detail_size: int) -> str:
    """Hash of a node's geometry and the render settings (names its cached renders)."""
    h = hashlib.blake2b(digest_size=20)
    h.update(json.dumps([RENDER_VERSION, size, detail_size, VIEW_DIRECTION, SURFACE_COLOR]).encode())
    if shape is not None:
        h.update(np.ascontiguousarray(shape.vertices, dtype=np.float64).tobytes())
        h.update(np.ascontiguousarray(shape.triangles, dtype=np.int64).tobytes())
    return h.hexdigest()


#: Stage name of renders in a :mod:`pcsel.cache` stage cache (registered in :data:`pcsel.stages.STAGES`).
CACHE_STAGE = "thumbnail"


def _read_pngs(paths) -> tuple[bytes, bytes] | None:
    """The bytes of both cached renders when both exist and decode (PNG's chunk CRCs catch a flipped
    or truncated file); None otherwise: the node is rendered again and its files rewritten."""
    from PIL import Image

    out = []
    for p in paths:
        try:
            data = p.read_bytes()
            with Image.open(io.BytesIO(data)) as img:
                img.load()
        except Exception:  # noqa: BLE001 -- any damage is a miss, never a crash
            return None
        out.append(data)
    return out[0], out[1]


def render_thumbnails(sel, *, cache_dir=None, cache=None, size: int = 96, detail_size: int = 384,
                      progress: Progress | None = None) -> dict:
    """Thumbnail and detail render of every component of a selection.

    Parameters
    ----------
    sel : Selection
    cache_dir : path, optional
        Folder of cached renders (normally ``RESULTS/thumbnails``); renders
        whose node, mesh and settings match are read instead of rendered.
        None switches caching off.
    cache : None, path, URL or pcsel.cache.Cache, optional
        A stage cache (see :func:`pcsel.cache.check_cache`) that also keeps
        the renders, as stage ``"thumbnail"``, next to the other stages'
        results.
    size, detail_size : int
        Pixel width of the thumbnail and of the detail render. The
        thumbnail is the detail render down-sampled (anti-aliased).
    progress : callable(stage, done, total), optional
        Called with stage ``"thumbnails"`` after each node.

    Returns
    -------
    dict (level, component) -> Thumbnail
        In the order of ``sel.components``.
    """
    from ..errors import check_int

    size = check_int("size", size, "render_thumbnails", 8)
    detail_size = check_int("detail_size", detail_size, "render_thumbnails", 8)
    folder = Path(cache_dir) if cache_dir is not None else None
    if folder is not None:
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError:
            folder = None
    stage_cache = None
    if cache is not None:
        from ..cache import check_cache, stage_key

        stage_cache = check_cache(cache)
    nodes = [c.node for c in sel.components]
    out = {}
    if progress:
        progress("thumbnails", 0, len(nodes))
    for k, node in enumerate(nodes):
        shape = component_shape(sel, node)
        key = _shape_key(shape, size, detail_size)
        skey = stage_key(CACHE_STAGE, shape=key) if stage_cache is not None else None
        stem = f"L{node[0]:03d}_C{node[1]:03d}"
        paths = None
        if folder is not None:
            paths = (folder / f"{stem}_{key}_thumb.png", folder / f"{stem}_{key}_detail.png")
        entry = None
        kept = _read_pngs(paths) if paths is not None else None
        if kept is not None:
            out[node] = Thumbnail(node, kept[0], kept[1], 0.0, True)
        elif stage_cache is not None and (entry := stage_cache.load(CACHE_STAGE, skey)) is not None:
            thumb, detail = entry.arrays["thumb"].tobytes(), entry.arrays["detail"].tobytes()
            out[node] = Thumbnail(node, thumb, detail, 0.0, True)
            if paths is not None:
                _store(folder, stem, paths, thumb, detail)
        else:
            t0 = time.perf_counter()
            img = render_component(shape, detail_size)
            detail = png_bytes(img)
            thumb = png_bytes(img, size)
            out[node] = Thumbnail(node, thumb, detail, time.perf_counter() - t0, False)
            if paths is not None:
                _store(folder, stem, paths, thumb, detail)
            if stage_cache is not None:
                stage_cache.store(CACHE_STAGE, skey, arrays=dict(thumb=np.frombuffer(thumb, np.uint8),
                                                                detail=np.frombuffer(detail, np.uint8)),
                                  values=dict(node=list(node), size=size, detail_size=detail_size))
        if progress:
            progress("thumbnails", k + 1, len(nodes))
    return out


def _store(cache: Path, stem: str, paths, thumb: bytes, detail: bytes) -> None:
    """Write a node's renders, removing its stale ones; a read-only cache is skipped."""
    try:
        for old in cache.glob(f"{stem}_*.png"):
            if old not in paths:
                old.unlink()
        for p, data in zip(paths, (thumb, detail)):
            tmp = p.with_suffix(".tmp")
            tmp.write_bytes(data)
            os.replace(tmp, p)
    except OSError:
        pass
