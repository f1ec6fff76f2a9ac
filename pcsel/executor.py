"""How a run executes its stage calls: cache, worker processes or a Dask cluster, scratch space.

:class:`Executor` is the one object that knows *where* a stage call runs.
The driver (:mod:`pcsel.pipeline`) hands it a stage name (an entry of
:data:`pcsel.stages.STAGES`), the cache key and the arguments of every call;
:meth:`Executor.memo_map` reads the hits from the cache and computes the
misses -- in this process, in joblib worker processes, or as tasks on a Dask
cluster -- publishing each result to the cache from the process that
computed it. Nothing it decides enters a cache key: ``jobs``, ``scheduler``
and ``progress`` change where and how visibly a call runs, never its result.

It also owns the run's scratch folder (``pcsel-run-<pid>-*`` under
``$TMPDIR``): the file-backed copy of a volume shared by all workers and the
mesh file levels are streamed to (:class:`pcsel.level.MeshSpill`), removed
when the run ends; a killed run's folder is removed by the next run.
"""

from __future__ import annotations

import glob
import os
import shutil
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from . import cache as _cache
from .cache import Cache, Reuse
from .errors import ParameterError, PcselError
from .stages import STAGES, run

__all__ = ["Executor", "Progress", "SCRATCH_PREFIX"]

#: progress(stage, done, total) -- called as stages advance.
Progress = Callable[[str, int, int], None]

#: Name prefix of a run's scratch folder under ``$TMPDIR``.
SCRATCH_PREFIX = "pcsel-run-"


def _compute_and_store(stage: str, cache: Cache | None, key: str | None, args: tuple):
    """Compute one stage call and publish it to the cache (runs in any process)."""
    result = run(stage, args)
    _cache.COMPUTED[stage] += 1
    if cache is not None and key is not None:
        arrays, values = STAGES[stage].encode(result)
        cache.store(stage, key, arrays=arrays, values=values)
    return result


def _no_progress(stage: str, done: int, total: int) -> None:
    return None


class _CheckedProgress:
    """A user's ``progress`` callback whose failure names the stage that called it.

    An exception raised by the callback stops the run as a :class:`ParameterError`
    ("the progress callback raised ValueError('x') in stage 'sampling'"), chained from it.
    What the run finished is already published complete (cache entries are atomic), and
    nothing is written as a result.
    """

    def __init__(self, fn):
        self.fn = fn

    def __call__(self, stage: str, done: int, total: int) -> None:
        try:
            self.fn(stage, done, total)
        except PcselError:
            raise
        except Exception as exc:
            raise ParameterError(f"The 'progress' callback raised {exc!r} in stage {stage!r} (at {done} of "
                                 f"{total}); the run was stopped.") from exc


#: Seconds between a worker's checks that the process that started it is still there.
PARENT_POLL = 0.2

#: Bytes a local worker's memory may grow by before loky replaces it (loky's default: 300 MB).
WORKER_GROWTH = 4 << 30


def _die_with_parent(parent: int) -> None:
    """Initializer of the local worker processes: leave when ``parent`` (the run's process) is gone.

    A run stopped by SIGTERM, SIGKILL or ``os._exit`` cannot stop its joblib
    workers itself; each worker watches its parent from a daemon thread (a
    changed ``getppid()``: the worker was re-parented) and exits within
    :data:`PARENT_POLL` seconds, or when the call it runs returns control to
    Python. What it was writing to the cache is never published half (see
    :mod:`pcsel.cache`).

    It also raises loky's memory-leak limit to :data:`WORKER_GROWTH`: loky
    replaces a worker whose memory grew by 300 MB since its first call, and
    a worker that refined a path of large meshes keeps that much (Open3D's
    allocator does not hand it back), so the next call waited for a fresh
    worker to import everything again (and the run printed loky's warning).
    """
    try:
        from joblib.externals.loky import process_executor

        process_executor._MAX_MEMORY_LEAK_SIZE = max(process_executor._MAX_MEMORY_LEAK_SIZE, WORKER_GROWTH)
    except (ImportError, AttributeError):  # pragma: no cover - another joblib
        pass
    direct = os.getppid() == parent

    def watch() -> None:
        while True:
            time.sleep(PARENT_POLL)
            if (os.getppid() != parent) if direct else not pid_alive(parent):
                os._exit(1)

    threading.Thread(target=watch, daemon=True, name="pcsel-parent-watch").start()


@dataclass
class Executor:
    """How one run executes: cache, parallel backend, progress and reuse accounting.

    Parameters
    ----------
    cache : Cache or None
    jobs : int
        Local worker processes (1: everything in this process).
    scheduler : str or distributed.Client, optional
        A Dask scheduler address or client: calls run as tasks on its cluster.
    report : callable (stage, done, total)
    reuse : Reuse
        Filled with the reused / computed counts per stage.
    """

    cache: Cache | None
    jobs: int
    scheduler: object = None
    report: Progress = field(default=_no_progress)
    reuse: Reuse = field(default_factory=Reuse)
    _client: object = None
    _scratch: Path | None = None
    _shared: dict = field(default_factory=dict)
    _spills: list = field(default_factory=list)

    def __post_init__(self):
        if self.report is None:
            self.report = _no_progress
        elif not callable(self.report):
            raise ParameterError(f"The 'progress' parameter of select must be a callable (stage, done, total) "
                                 f"or None. Got {self.report!r} instead.")
        elif self.report is not _no_progress and not isinstance(self.report, _CheckedProgress):
            self.report = _CheckedProgress(self.report)

    def __enter__(self):
        if self.scheduler is not None:
            try:
                from distributed import Client
            except ImportError:
                raise ParameterError("The 'scheduler' parameter of select needs Dask: "
                                     "pip install 'pcsel[dask]'.") from None
            if isinstance(self.scheduler, str):
                try:
                    self._client = Client(self.scheduler, timeout=30, set_as_default=False)
                except (OSError, TimeoutError) as exc:
                    raise ParameterError(f"The 'scheduler' parameter of select must name a running Dask "
                                         f"scheduler. Could not reach {self.scheduler!r} ({exc}).") from None
            else:
                self._client = self.scheduler
        return self

    def __exit__(self, *exc):
        self._shared.clear()
        for spill in self._spills:  # what the run read of its meshes need not stay resident
            spill.release()
        self._spills.clear()
        if self._client is not None and isinstance(self.scheduler, str):
            self._client.close()
        self._client = None
        if self._scratch is not None:  # open maps of its files stay valid (POSIX)
            shutil.rmtree(self._scratch, ignore_errors=True)
            self._scratch = None

    def keep(self, spill) -> None:
        """Release ``spill`` (a :class:`~pcsel.level.MeshSpill`) when the run ends."""
        self._spills.append(spill)

    def scratch(self) -> Path | None:
        """The run's private temporary folder (created on first use, removed on exit), or None.

        Holds the shared copy of the volume and the level meshes between
        stages; ``$TMPDIR`` chooses where. None where it cannot be created or
        open files cannot be removed while mapped (not POSIX): the run then
        keeps those in memory.
        """
        if self._scratch is None and os.name == "posix":
            try:
                parent = Path(tempfile.gettempdir())
                _clean_stale_scratch(parent)
                self._scratch = Path(tempfile.mkdtemp(prefix=f"{SCRATCH_PREFIX}{os.getpid()}-", dir=parent))
            except OSError:
                return None
        return self._scratch

    @property
    def on_dask(self) -> bool:
        return self._client is not None

    def remote(self, ncalls: int) -> bool:
        """True when ``ncalls`` calls run in other processes (see :meth:`_map`)."""
        return self.on_dask or (self.jobs > 1 and ncalls > 1)

    def share(self, obj, held: dict | None = None):
        """What to send workers instead of ``obj``: one copy shared by all calls that use it.

        A Dask cluster gets one scattered copy; local workers get a volume
        as a read-only map of a ``.npy`` in :meth:`scratch` (written once;
        joblib passes maps by file name) and anything else as it is. The
        shared copy lives as long as ``held`` (default: the run).
        """
        from .isosurface import Volume, file_backed

        held = self._shared if held is None else held
        got = held.get(id(obj))
        if got is not None:
            return got[1]
        shared = obj
        if self._client is not None:
            shared = self._client.scatter([obj], hash=False)[0]
        elif isinstance(obj, Volume) and self.scratch() is not None:
            try:
                shared = file_backed(obj, self._scratch / f"volume-{len(held)}.npy")
            except OSError:  # disk full: joblib copies it to its own temporary folder instead
                pass
        held[id(obj)] = (obj, shared)  # obj is kept so its id is not reused
        return shared

    def memo_map(self, stage: str, progress_stage: str, keys: list, args: list, done0: int = 0,
                 total: int | None = None, *, ship: Callable | None = None,
                 keep: Callable | None = None) -> list:
        """Results of ``stage`` for every argument tuple: cache hits read here, misses computed in parallel.

        ``keys[i]``: the cache key of call ``i`` (None: not cached);
        ``ship(i, args)``: the arguments to send when call ``i`` runs in
        another process (shared data by reference); ``keep(result)``: what to
        hold of each result, applied as each arrives (hits and computed alike).
        """
        total = len(args) if total is None else total
        decode = STAGES[stage].decode
        keep = keep or (lambda result: result)
        results: list = [None] * len(args)
        if self.cache is not None:
            for i, key in enumerate(keys):
                hit = decode(self.cache.load(stage, key)) if key is not None else None
                results[i] = None if hit is None else keep(hit)
        miss = [i for i, r in enumerate(results) if r is None]
        self.reuse.add(stage, reused=len(args) - len(miss), computed=len(miss))
        done = done0 + len(args) - len(miss)
        self.report(progress_stage, done, total)
        send = ship if ship is not None and self.remote(len(miss)) else (lambda i, a: a)
        calls = ((stage, self.cache, keys[i] if self.cache is not None else None, send(i, args[i])) for i in miss)
        todo = iter(miss)
        for res in self._map(calls, len(miss)):  # not zip: its reused tuple would hold the last raw result
            results[next(todo)] = keep(res)
            del res  # only what keep() holds outlives the next call
            done += 1
            self.report(progress_stage, done, total)
        return results

    def _map(self, calls, ncalls: int):
        """Results of ``calls`` (an iterable of ``ncalls`` calls, consumed as they are dispatched), in order."""
        if not ncalls:
            return iter(())
        if not self.remote(ncalls):
            return (_compute_and_store(*c) for c in calls)
        if self._client is not None:
            return _dask_generator(self._client, list(calls))
        from joblib import Parallel, delayed

        try:  # loky (the default) workers leave when this process is gone, even by SIGKILL
            from joblib._parallel_backends import LokyBackend
            from joblib.parallel import get_active_backend

            own = isinstance(get_active_backend()[0], LokyBackend)
        except (ImportError, AttributeError, TypeError):  # pragma: no cover - another joblib
            own = False
        return Parallel(n_jobs=min(self.jobs, ncalls), return_as="generator",
                        **(dict(initializer=_die_with_parent, initargs=(os.getpid(),)) if own else {}))(
            delayed(_compute_and_store)(*c) for c in calls)


def pid_alive(pid: int) -> bool:
    """True while process ``pid`` exists (also when it is another user's)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def dead_leftovers(parent: Path, prefix: str) -> list[Path]:
    """Entries ``<prefix><pid>-...`` of ``parent`` whose process ``pid`` is gone (a killed run's)."""
    try:
        entries = list(parent.glob(glob.escape(prefix) + "*"))
    except OSError:
        return []
    out = []
    for p in entries:
        pid = p.name[len(prefix):].split("-", 1)[0]
        if pid.isdigit() and int(pid) != os.getpid() and not pid_alive(int(pid)):
            out.append(p)
    return out


def _clean_stale_scratch(parent: Path) -> None:
    """Remove scratch folders of runs that were killed (their process is gone)."""
    for p in dead_leftovers(parent, SCRATCH_PREFIX):
        try:
            mine = p.is_dir() and p.stat().st_uid == os.getuid()
        except OSError:
            continue
        if mine:
            shutil.rmtree(p, ignore_errors=True)


def _dask_generator(client, calls: list):
    """Run the calls as tasks on ``client``'s cluster; yield their results in order.

    The tasks are submitted through the distributed client directly: joblib's
    dask backend runs everything in this process when the cluster has a
    single worker thread (its effective ``n_jobs`` is then 1).
    """
    futures = [client.submit(_compute_and_store, *c, pure=False) for c in calls]
    try:
        for fut in futures:
            yield fut.result()
    finally:
        client.cancel([f for f in futures if not f.done()])
