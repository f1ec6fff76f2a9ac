"""The options of a run, in groups, each validated once where it is built.

:func:`pcsel.select` takes flat keyword arguments (and the CLI flags map onto
them one to one); it builds these frozen groups first, and everything after
that receives the groups:

- :class:`ReadOptions` -- how to read the input (``spacing``, ``.raw`` layout, memory budget);
- :class:`LevelOptions` -- which levels (``levels``, ``isovalues``, ``value_range``,
  ``isovalue``) and the component floor ``min_area``;
- :class:`SamplingOptions` -- the clouds (``coarse_points``, ``dense_points``,
  ``sampling``, ``seed``);
- :class:`RefineOptions` -- matching and refinement (``epsilon``, ``measure``,
  ``refinement``) and whose representatives the result carries (``method``);
- :class:`RunOptions` -- how to run (``cache``, ``jobs``, ``scheduler``,
  ``progress``, ``reuse``). It is kept apart so that it can never enter a
  cache key or the recorded parameters: it changes where a result is
  computed, never the result.

Every check raises :class:`~pcsel.errors.ParameterError` with the one
message template "The 'epsilon' parameter of select must be ... Got -1
instead." and names the Python parameter (the CLI flag of the same name is
``--`` plus the name with dashes).
"""

from __future__ import annotations

import math
import os
import re
import sys
from dataclasses import dataclass, field, fields

from .errors import (
    ParameterError,
    check_choice,
    check_int,
    check_memory,
    check_nonnegative,
    check_positive,
)

__all__ = [
    "ReadOptions", "LevelOptions", "SamplingOptions", "RefineOptions", "RunOptions", "Options",
    "parse_spacing", "resolve_byteorder", "check_jobs", "MAX_COORDINATE", "BYTEORDERS",
    "MEASURES", "METHODS", "SAMPLINGS", "REFINEMENTS", "DEVIATIONS",
]

#: Masses of the MCF problem (see :func:`pcsel.transport.transport_plan`).
MEASURES = ("uniform", "integer")
#: Whose representatives a selection carries (see :mod:`pcsel.baselines`).
METHODS = ("pcsel", "contour-tree", "similarity-map")
#: Cloud sampling schemes (see :mod:`pcsel.sampling`).
SAMPLINGS = ("poisson", "vertices")
#: Path subdivision schemes (see :mod:`pcsel.refinement`).
REFINEMENTS = ("greedy", "split", "optimal")
#: How a node's deviation from an interpolate is measured (see :mod:`pcsel.deviation`).
DEVIATIONS = ("surface", "samples")

_FUNC = "select"
_ADDRESS = re.compile(r"^(tcp|tls|ws|wss|ucx|inproc)://\S+$")


#: Largest world coordinate (and coordinate span) pcsel accepts. Areas square products of two
#: lengths in float64 (NaN areas from a 1e200 voxel, an OverflowError from 1e160), and Open3D's
#: closest-point queries (the surface deviation) square distances in float32: they return no
#: triangle once coordinates reach ~1e19 (measured: a 24^3 grid of 1e18 voxels). 1e15 leaves room.
MAX_COORDINATE = 1e15

#: Byte orders of ``.raw`` files.
BYTEORDERS = ("little", "big")


def parse_spacing(spacing, func: str = _FUNC) -> tuple[float, float, float] | None:
    """``spacing`` as three finite floats in ``(0, MAX_COORDINATE]`` (from a sequence or ``"sx,sy,sz"``), or None.

    The one place spacing is parsed: arrays, files and cache keys all take its result.
    """
    if spacing is None:
        return None
    try:
        parts = ([p for p in re.split(r"[,x]", spacing) if p.strip()] if isinstance(spacing, str)
                 else list(spacing))
        sp = tuple(float(s) for s in parts)
    except (TypeError, ValueError, OverflowError):
        sp = ()
    if len(sp) != 3 or not all(math.isfinite(s) and s > 0 for s in sp):
        raise ParameterError(f"The 'spacing' parameter of {func} must be three numbers > 0. "
                             f"Got {spacing!r} instead.")
    if max(sp) > MAX_COORDINATE:
        raise ParameterError(f"The 'spacing' parameter of {func} must be three numbers > 0 and at most "
                             f"{MAX_COORDINATE:g} (cell areas and squared distances overflow beyond). "
                             f"Got {spacing!r} instead.")
    return sp


def dtype_byteorder(dtype) -> str | None:
    """The byte order a ``.raw`` dtype states itself (``'>f4'``: "big"), or None (``float32``, ``uint8``)."""
    if dtype is None:
        return None
    if isinstance(dtype, str):
        head = dtype.strip()[:1]
        return {"<": "little", ">": "big", "=": sys.byteorder}.get(head)
    import numpy as np

    try:
        order = np.dtype(dtype).byteorder
    except TypeError:
        return None
    return {"<": "little", ">": "big"}.get(order)


def resolve_byteorder(dtype, byteorder, func: str = _FUNC) -> str:
    """The byte order of a ``.raw`` file: the one its dtype states (``'>f4'``), else ``byteorder``.

    ``byteorder`` "little" is the default and yields to the dtype's; "big" with a
    little-endian dtype (``'<f4'``) is a contradiction, refused.
    """
    check_choice("byteorder", byteorder, func, BYTEORDERS)
    stated = dtype_byteorder(dtype)
    if stated is None or stated == byteorder:
        return byteorder
    import numpy as np

    try:
        single = np.dtype(dtype).itemsize == 1
    except TypeError:
        single = False
    if single:  # one byte: no order to disagree about
        return byteorder
    if byteorder == "big":
        raise ParameterError(f"The 'byteorder' parameter of {func} must agree with the byte order the 'dtype' "
                             f"{dtype!r} states ({stated}). Got {byteorder!r} instead.")
    return stated


def check_jobs(jobs, func: str = _FUNC) -> int:
    """``None`` -> all cores; else an integer >= 1."""
    if jobs is None:
        return max(1, os.cpu_count() or 1)
    if isinstance(jobs, bool) or not isinstance(jobs, int) and not hasattr(jobs, "__index__") or int(jobs) < 1:
        raise ParameterError(f"The 'jobs' parameter of {func} must be an integer >= 1 (or None for all "
                             f"cores). Got {jobs!r} instead.")
    return int(jobs)


@dataclass(frozen=True)
class ReadOptions:
    """How to read the input: voxel spacing, the layout of ``.raw`` files, the memory budget."""

    spacing: tuple[float, float, float] | None = None
    shape: object = None
    dtype: object = None
    byteorder: str = "little"
    max_memory: object = None

    def __post_init__(self):
        object.__setattr__(self, "spacing", parse_spacing(self.spacing))
        # the byte order a .raw file is read with: the one its dtype states ('>f4') wins over the default
        object.__setattr__(self, "byteorder", resolve_byteorder(self.dtype, self.byteorder))
        check_memory("max_memory", self.max_memory, _FUNC)

    def read_kw(self) -> dict:
        """Keyword arguments of :func:`pcsel.io.read_volume`."""
        return dict(shape=self.shape, dtype=self.dtype, byteorder=self.byteorder, spacing=self.spacing,
                    max_memory=self.max_memory)

    def key(self) -> list:
        """What of these options changes what is read (for cache keys)."""
        return sorted(dict(spacing=None if self.spacing is None else list(self.spacing), shape=self.shape,
                           dtype=None if self.dtype is None else str(self.dtype),
                           byteorder=self.byteorder).items())


@dataclass(frozen=True)
class LevelOptions:
    """Which levels: a sweep (``levels`` or ``isovalues``, ``value_range``), or a series' ``isovalue``.

    ``levels="auto"`` (volumes swept over isovalues, :mod:`pcsel.adaptive`): a uniform grid of
    ``grid_levels`` (default 16) refined up to ``max_levels`` (default 128) levels, events
    bracketed to ``event_tolerance`` (a fraction of the value range, default 0.005); those three
    apply to ``levels="auto"`` only.
    """

    levels: int | str | None = None
    isovalues: object = None
    value_range: object = None
    isovalue: float | None = None
    min_area: float | None = None
    max_levels: int | None = None
    grid_levels: int | None = None
    event_tolerance: float | None = None

    def __post_init__(self):
        if self.min_area is not None:
            check_nonnegative("min_area", self.min_area, _FUNC)
        if isinstance(self.levels, str) and self.levels.strip().lower() == "auto":
            object.__setattr__(self, "levels", "auto")
        elif self.levels is not None:
            check_int("levels", self.levels, _FUNC)
        for name in ("max_levels", "grid_levels", "event_tolerance"):
            if getattr(self, name) is not None and self.levels != "auto":
                raise ParameterError(f"The '{name}' parameter of select applies to levels='auto' only. "
                                     f"Got {name}={getattr(self, name)!r} with levels={self.levels!r} instead.")
        if self.levels == "auto":
            from .adaptive import EVENT_TOLERANCE, GRID_LEVELS, MAX_LEVELS

            grid = check_int("grid_levels", GRID_LEVELS if self.grid_levels is None else self.grid_levels,
                             _FUNC, minimum=2)
            top = check_int("max_levels", MAX_LEVELS if self.max_levels is None else self.max_levels, _FUNC,
                            minimum=2)
            if top < grid:
                raise ParameterError(f"The 'max_levels' parameter of select must be at least grid_levels "
                                     f"({grid}). Got {top!r} instead.")
            tol = check_positive("event_tolerance", EVENT_TOLERANCE if self.event_tolerance is None
                                 else self.event_tolerance, _FUNC)
            if tol >= 1:
                raise ParameterError(f"The 'event_tolerance' parameter of select must be a fraction of the "
                                     f"value range in (0, 1). Got {self.event_tolerance!r} instead.")
            object.__setattr__(self, "grid_levels", grid)
            object.__setattr__(self, "max_levels", top)
            object.__setattr__(self, "event_tolerance", tol)

    def auto_parameters(self) -> dict:
        """``selection.json`` parameters of ``levels="auto"`` (none for other levels)."""
        if self.levels != "auto":
            return {}
        return dict(grid_levels=self.grid_levels, max_levels=self.max_levels, event_tolerance=self.event_tolerance)


@dataclass(frozen=True)
class SamplingOptions:
    """The clouds: points on the largest component for matching and refinement, scheme, seed."""

    coarse_points: int = 256
    dense_points: int = 4096
    sampling: str = "poisson"
    seed: int = 0

    def __post_init__(self):
        check_int("coarse_points", self.coarse_points, _FUNC)
        check_int("dense_points", self.dense_points, _FUNC)
        check_choice("sampling", self.sampling, _FUNC, SAMPLINGS)
        check_int("seed", self.seed, _FUNC, minimum=0)


@dataclass(frozen=True)
class RefineOptions:
    """Matching and refinement: tolerance, MCF masses, subdivision scheme; whose representatives."""

    epsilon: float = 1.0
    measure: str = "uniform"
    refinement: str = "greedy"
    method: str = "pcsel"
    deviation: str = "surface"

    def __post_init__(self):
        object.__setattr__(self, "epsilon", check_positive("epsilon", self.epsilon, _FUNC))
        check_choice("measure", self.measure, _FUNC, MEASURES)
        check_choice("refinement", self.refinement, _FUNC, REFINEMENTS)
        check_choice("deviation", self.deviation, _FUNC, DEVIATIONS)
        check_choice("method", self.method, _FUNC, METHODS)


@dataclass(frozen=True)
class RunOptions:
    """How to run -- never part of a result or a cache key."""

    cache: object = None
    jobs: int | None = None
    scheduler: object = None
    progress: object = None
    reuse: object = None

    def __post_init__(self):
        from .cache import check_cache

        object.__setattr__(self, "cache", check_cache(self.cache))
        object.__setattr__(self, "jobs", check_jobs(self.jobs))
        if isinstance(self.scheduler, str) and not _ADDRESS.match(self.scheduler):
            raise ParameterError(f"The 'scheduler' parameter of select must be a Dask scheduler address like "
                                 f"'tcp://host:8786'. Got {self.scheduler!r} instead.")

    def executor(self):
        """The :class:`~pcsel.executor.Executor` of a run with these options."""
        from .cache import Reuse
        from .executor import Executor, _no_progress

        return Executor(self.cache, self.jobs, self.scheduler, self.progress or _no_progress,
                        self.reuse if self.reuse is not None else Reuse())


def _group_kwargs(cls, kw: dict) -> dict:
    return {f.name: kw.pop(f.name) for f in fields(cls) if f.name in kw}


@dataclass(frozen=True)
class Options:
    """All option groups of one :func:`pcsel.select` call (see the module docstring)."""

    read: ReadOptions = field(default_factory=ReadOptions)
    levels: LevelOptions = field(default_factory=LevelOptions)
    sampling: SamplingOptions = field(default_factory=SamplingOptions)
    refine: RefineOptions = field(default_factory=RefineOptions)

    @classmethod
    def from_kwargs(cls, **kw) -> "Options":
        """Split :func:`pcsel.select`'s keyword arguments into validated groups.

        Checked in the order a user reads them: the tolerance first, then
        sampling, levels, refinement and reading.
        """
        refine = _group_kwargs(RefineOptions, kw)
        check_positive("epsilon", refine.get("epsilon"), _FUNC)
        sampling = SamplingOptions(**_group_kwargs(SamplingOptions, kw))
        levels = LevelOptions(**_group_kwargs(LevelOptions, kw))
        refine = RefineOptions(**refine)
        read = ReadOptions(**_group_kwargs(ReadOptions, kw))
        if kw:
            raise TypeError(f"select() got unexpected keyword arguments {sorted(kw)}")
        return cls(read, levels, sampling, refine)

    @property
    def transport_seed(self) -> int:
        """The seed that changes a transport plan: only the integer measure spreads mass at random."""
        return self.sampling.seed if self.refine.measure == "integer" else 0

    def parameters(self, *, source: str, kind: str, unit: float, min_area: float,
                   resolution: float | None, raw: bool | None = None) -> dict:
        """``selection.json``'s ``parameters`` (schema 1, in its order): the options and what the
        input made of them (``unit`` of epsilon, the ``min_area`` used, the sampling ``resolution``).

        ``shape``, ``dtype`` and ``byteorder`` are the layout the ``.raw`` files were read with
        (``raw``: the input is a ``.raw`` file or a folder of them, found from ``source`` when not
        given), None for every other input.
        """
        lv, sa, rf, rd = self.levels, self.sampling, self.refine, self.read
        if raw is None:
            raw = _reads_raw(source)
        return dict(
            source=source, kind=kind, epsilon=rf.epsilon, epsilon_unit=unit, epsilon_world=rf.epsilon * unit,
            levels=lv.levels, isovalues=_floats(lv.isovalues), value_range=_floats(lv.value_range),
            isovalue=lv.isovalue, spacing=None if rd.spacing is None else list(rd.spacing),
            shape=_ints(rd.shape) if raw else None, dtype=_dtype_name(rd.dtype) if raw else None,
            byteorder=rd.byteorder if raw else None,
            coarse_points=sa.coarse_points, dense_points=sa.dense_points, sampling=sa.sampling,
            min_area=min_area, measure=rf.measure, refinement=rf.refinement, seed=sa.seed,
            resolution=resolution, deviation=rf.deviation, **lv.auto_parameters(),
        )


def _floats(values) -> list | None:
    if values is None:
        return None
    if isinstance(values, str):
        values = [v for v in values.split(",") if v.strip()]
    return [float(v) for v in values]


def _ints(values) -> list | None:
    """``.raw`` shape ``"X,Y,Z"`` (or a sequence) as a list of ints, as the reader parses it."""
    if values is None:
        return None
    if isinstance(values, str):
        values = [v for v in values.replace("x", ",").split(",") if v.strip()]
    try:
        return [int(v) for v in values]
    except (TypeError, ValueError):
        return None


def _dtype_name(dtype) -> str | None:
    """A ``.raw`` dtype's name without its byte order (``'>f4'`` -> ``float32``; the order is ``byteorder``)."""
    if dtype is None:
        return None
    import numpy as np

    try:
        return np.dtype(dtype).newbyteorder("=").name
    except TypeError:
        return str(dtype)


def _reads_raw(source) -> bool:
    """The input ``source`` (a path) is a ``.raw`` file or a folder holding ``.raw`` volumes."""
    from pathlib import Path

    if not isinstance(source, (str, os.PathLike)) or str(source).startswith("<"):
        return False
    path = Path(source)
    if path.suffix.lower() == ".raw":
        return True
    try:
        return path.is_dir() and any(p.suffix.lower() == ".raw" and not p.name.startswith(".")
                                     for p in path.iterdir())
    except OSError:
        return False
