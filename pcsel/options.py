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
    "parse_spacing", "check_jobs", "MEASURES", "METHODS", "SAMPLINGS", "REFINEMENTS", "DEVIATIONS",
]

#: Masses of the MCF problem (see :func:`pcsel.transport.transport_plan`).
MEASURES = ("uniform", "integer")
#: Whose representatives a selection carries (see :mod:`pcsel.baselines`).
METHODS = ("pcsel", "contour-tree", "similarity-map")
#: Cloud sampling schemes (see :mod:`pcsel.sampling`).
SAMPLINGS = ("poisson", "vertices")
#: Path subdivision schemes (see :mod:`pcsel.refinement`).
REFINEMENTS = ("greedy", "split")
#: How a node's deviation from an interpolate is measured (see :mod:`pcsel.deviation`).
DEVIATIONS = ("surface", "samples")

_FUNC = "select"
_ADDRESS = re.compile(r"^(tcp|tls|ws|wss|ucx|inproc)://\S+$")


def parse_spacing(spacing, func: str = _FUNC) -> tuple[float, float, float] | None:
    """``spacing`` as three finite floats > 0 (from a sequence or ``"sx,sy,sz"``), or None.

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
    return sp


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
    """Which levels: a sweep (``levels`` or ``isovalues``, ``value_range``), or a series' ``isovalue``."""

    levels: int | None = None
    isovalues: object = None
    value_range: object = None
    isovalue: float | None = None
    min_area: float | None = None

    def __post_init__(self):
        if self.min_area is not None:
            check_nonnegative("min_area", self.min_area, _FUNC)
        if self.levels is not None:
            check_int("levels", self.levels, _FUNC)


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
                   resolution: float | None) -> dict:
        """``selection.json``'s ``parameters`` (schema 1, in its order): the options and what the
        input made of them (``unit`` of epsilon, the ``min_area`` used, the sampling ``resolution``)."""
        lv, sa, rf = self.levels, self.sampling, self.refine
        return dict(
            source=source, kind=kind, epsilon=rf.epsilon, epsilon_unit=unit, epsilon_world=rf.epsilon * unit,
            levels=lv.levels, isovalues=_floats(lv.isovalues), value_range=_floats(lv.value_range),
            isovalue=lv.isovalue, spacing=None if self.read.spacing is None else list(self.read.spacing),
            coarse_points=sa.coarse_points, dense_points=sa.dense_points, sampling=sa.sampling,
            min_area=min_area, measure=rf.measure, refinement=rf.refinement, seed=sa.seed,
            resolution=resolution, deviation=rf.deviation,
        )


def _floats(values) -> list | None:
    if values is None:
        return None
    if isinstance(values, str):
        values = [v for v in values.split(",") if v.strip()]
    return [float(v) for v in values]
