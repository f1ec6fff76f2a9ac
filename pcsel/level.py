"""A level: one surface of the input set (one isovalue, one time step, one file).

Levels are ordered by their generating parameter; components of consecutive
levels are matched into paths (Sec. 5).
"""

from __future__ import annotations

import math
import mmap
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .components import Component

__all__ = ["Level", "MeshSpill", "SpilledLevel", "natural_key", "number_in_name", "numbers_in_names",
           "sweep_isovalues"]


@dataclass(frozen=True)
class Level:
    """The components of one level.

    Attributes
    ----------
    index : int
        Position in the ordered input set.
    value : float
        The generating parameter: isovalue, time step, or the number in the
        file/folder name (else the index).
    source : str
        Where the level came from (file path, ``"isovalue 0.35"``, ...).
    components : tuple of Component
        Kept components, numbered as documented (by decreasing area; for
        surface folders by file order, then by decreasing area).
    dropped_areas : tuple of float
        Areas of components dropped for being below ``min_area``.
    """

    index: int
    value: float
    source: str
    components: tuple[Component, ...] = field(default_factory=tuple)
    dropped_areas: tuple[float, ...] = field(default_factory=tuple)


# ----------------------------------------------------------------------------- meshes between stages

@dataclass(frozen=True)
class _Slot:
    """One component in a spill file: byte offsets and counts of its arrays, its area and centroid."""

    vertices: int
    nverts: int
    vdtype: str
    triangles: int
    ntris: int
    area: float
    centroid: tuple | None  # the value the level stage computed, if it did


@dataclass(frozen=True)
class SpilledLevel:
    """The components of one level in a :class:`MeshSpill` file (what a sampling task is sent)."""

    path: str
    slots: tuple

    def components(self, buf: np.ndarray | None = None) -> list[Component]:
        """The components, as copy-on-write views of the file (mapped here unless ``buf`` is its map)."""
        if buf is None:
            buf = _map(self.path)
        out = []
        for s in self.slots:
            vdt = np.dtype(s.vdtype)
            v = buf[s.vertices:s.vertices + 3 * vdt.itemsize * s.nverts].view(vdt).reshape(-1, 3)
            t = buf[s.triangles:s.triangles + 12 * s.ntris].view(np.int32).reshape(-1, 3)
            comp = Component(v, t, s.area)
            if s.centroid is not None:
                comp.__dict__["centroid"] = np.array(s.centroid, dtype=np.float64)
            out.append(comp)
        return out


def _map(path) -> np.ndarray:
    """A file's bytes as a writeable, copy-on-write memory map (pages shared with the page cache)."""
    with open(path, "rb") as fh:
        return np.frombuffer(mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_COPY), np.uint8)


def _mapping(buf: np.ndarray) -> mmap.mmap:
    view = buf.base
    return view.obj if isinstance(view, memoryview) else view


class MeshSpill:
    """The meshes of a run's levels, in one scratch file instead of in memory.

    Sampling needs every level's components before it starts (the density is
    set by the largest component of the whole set), and the results keep
    them. :meth:`put` appends a level's arrays to the file as soon as the
    level is built and returns a small :class:`SpilledLevel` in their place;
    :meth:`components` maps the file once, copy-on-write, so every component
    is a view of the page cache: resident only while it is read, and
    reclaimable. Without a folder, or once a write fails (disk full), levels
    stay in memory as they are.
    """

    def __init__(self, folder: Path | None):
        self.path = None if folder is None else Path(folder) / "meshes.bin"
        self._fh = None
        self._size = 0
        self._buf = None
        self._failed = False

    def put(self, components) -> list | SpilledLevel:
        """``components`` written to the file (a :class:`SpilledLevel`), or the list itself."""
        components = list(components)
        if self.path is None or self._failed or self._buf is not None or not components:
            return components
        start = self._size
        try:
            if self._fh is None:
                self._fh = open(self.path, "wb")
            slots = []
            for c in components:
                v, t = np.ascontiguousarray(c.vertices), np.ascontiguousarray(c.triangles, dtype=np.int32)
                voff, toff = self._write(v), self._write(t)
                centroid = c.__dict__.get("centroid")
                slots.append(_Slot(voff, v.shape[0], v.dtype.str, toff, t.shape[0], float(c.area),
                                   None if centroid is None else tuple(float(x) for x in centroid)))
            self._fh.flush()
        except OSError:  # disk full or the like: this level and the next ones stay in memory
            self._size = start
            self._failed = True
            self._close()
            return components
        return SpilledLevel(str(self.path), tuple(slots))

    def _write(self, a: np.ndarray) -> int:
        at = self._size
        self._fh.write(memoryview(a).cast("B") if a.size else b"")
        pad = -a.nbytes % 8  # keep every array 8-byte aligned in the map
        self._fh.write(bytes(pad))
        self._size += a.nbytes + pad
        return at

    def _close(self) -> None:
        if self._fh is not None:
            try:
                self._fh.close()
            except OSError:
                pass
            self._fh = None

    def release(self) -> None:
        """Drop the file's pages from this process's resident memory (they are read again on use).

        Only for pages nothing has written to (a private map forgets writes):
        the pipeline calls it after sampling and at the end of a run.
        """
        if self._buf is not None and self._buf.size and hasattr(mmap, "MADV_DONTNEED"):
            _mapping(self._buf).madvise(mmap.MADV_DONTNEED)

    def components(self, level) -> list[Component]:
        """The components of a level :meth:`put` returned (``level``), from one map of the whole file."""
        if not isinstance(level, SpilledLevel):
            return level
        if self._buf is None:
            self._close()
            self._buf = _map(self.path)
        return level.components(self._buf)


_NUM = re.compile(r"[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?")


def natural_key(name: str) -> list:
    """Sort key treating digit runs as numbers (``f2 < f10``)."""
    return [(0, int(tok), "") if tok.isdigit() else (1, 0, tok.lower())
            for tok in re.split(r"(\d+)", name) if tok]


def _last_number(name: str):
    """``(head, token, glued)`` of the last number in ``name``: the text before it, the number
    with its sign, and whether that sign is glued to a letter or digit (``t-1``); None if no number."""
    m = None
    for m in _NUM.finditer(name):
        pass
    if m is None:
        return None
    tok, pos = m.group(), m.start()
    return name[:pos], tok, tok[0] in "+-" and pos > 0 and name[pos - 1].isalnum()


def numbers_in_names(names) -> list[float | None]:
    """The last number in each of a folder's names (``iso_0.35`` -> 0.35), or None.

    A sign glued to a letter (``t-1``) is a minus sign when another name has the same text
    before its number without one (``t-1, t0, t1`` are -1, 0, 1); otherwise it separates
    (``frame-1, frame-2`` are 1, 2).
    """
    parts = [_last_number(n) for n in names]
    plain = {p[0] for p in parts if p is not None and not p[2]}
    out: list[float | None] = []
    for p in parts:
        if p is None:
            out.append(None)
            continue
        head, tok, glued = p
        if glued and head not in plain:
            tok = tok[1:]
        try:
            out.append(float(tok))
        except ValueError:  # pragma: no cover - the pattern only matches numbers
            out.append(None)
    return out


def number_in_name(name: str) -> float | None:
    """The last number in a file or folder stem (``iso_0.35`` -> 0.35, ``frame-3`` -> 3), or None."""
    return numbers_in_names([name])[0]


def sweep_isovalues(vmin: float, vmax: float, count: int) -> list[float]:
    """``count`` isovalues evenly spaced strictly inside ``(vmin, vmax)``.

    ``vmin + (i + 1) (vmax - vmin) / (count + 1)`` for ``i = 0 .. count-1``; when ``vmax - vmin``
    overflows (values near +-1.8e308) the same points are computed on the halved range (exact).
    """
    if math.isfinite(vmax - vmin):
        step = (vmax - vmin) / (count + 1)
        return [float(vmin + (i + 1) * step) for i in range(count)]
    lo, hi = vmin / 2, vmax / 2
    step = (hi - lo) / (count + 1)
    return [float(2 * (lo + (i + 1) * step)) for i in range(count)]
