"""The ``pcsel`` command line: each command parses, calls one API function, prints a summary.

Start-up is kept cheap: at module level only the standard library, typer, rich
and :mod:`pcsel.errors` are imported; each command imports the stages it runs
(NumPy, SciPy, POT, Open3D, VTK, ...) in its body, so ``pcsel --help``,
``pcsel --version`` and ``pcsel COMMAND --help`` load none of them
(tests/test_startup.py checks this).
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Console

from . import __version__
from .errors import PcselError

app = typer.Typer(add_completion=False, no_args_is_help=True, rich_markup_mode="rich",
                  help="Pick the few representative surfaces out of a large set of surfaces.")
datasets_app = typer.Typer(no_args_is_help=True, help="Built-in data sets (the paper's, rebuilt).")
app.add_typer(datasets_app, name="datasets")
cache_app = typer.Typer(no_args_is_help=True, help="The stage cache (default ./cache or $PCSEL_CACHE).")
app.add_typer(cache_app, name="cache")

out = Console()
err = Console(stderr=True)


def _version(value: bool) -> None:
    if value:
        out.print(f"pcsel {__version__}")
        raise typer.Exit()


@app.callback()
def _main(
    version: Annotated[Optional[bool], typer.Option("--version", callback=_version, is_eager=True,
                                                    help="Show the version and exit.")] = None,
) -> None:
    """Pick the few representative surfaces out of a large set of surfaces."""


#: How the API names what the command line calls a flag (its messages name Python parameters).
_FLAGS = {"'shape'": "--shape", "'dtype'": "--dtype", "'spacing'": "--spacing", "'byteorder'": "--byteorder",
          "'max_memory'": "--max-memory", "overwrite=True": "--overwrite", "'cache' parameter": "--cache parameter",
          "'size' parameter": "--size parameter", "'detail_size' parameter": "--detail-size parameter",
          "'dpi' parameter": "--dpi parameter", "'width' parameter": "--width parameter",
          "'height' parameter": "--height parameter"}


def fail(message: str) -> None:
    """Print one red line (API parameter names given as the flags) and exit with code 1."""
    from rich.markup import escape

    for api, flag in _FLAGS.items():
        message = message.replace(api, flag)
    err.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)
    raise typer.Exit(1)


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C's KeyboardInterrupt: the run stops the same way (exit code 143)."""


#: How a stopped run is reported: the word, and the exit code (128 + the signal number).
_STOPPED = {signal.SIGINT: ("interrupted", 130), signal.SIGTERM: ("terminated", 143)}


def _raise_terminated(signum, frame):
    raise Terminated()


def _stopped(exc: BaseException) -> tuple[str, int]:
    """The word and exit code of a KeyboardInterrupt (Ctrl-C) or :class:`Terminated` (SIGTERM)."""
    return _STOPPED[signal.SIGTERM if isinstance(exc, Terminated) else signal.SIGINT]


class _InterruptGuard:
    """Ctrl-C or SIGTERM stops a run within a second, even inside a long C call.

    SIGINT raises KeyboardInterrupt in the main thread as usual, SIGTERM its
    subclass :class:`Terminated`; joblib then stops its worker processes. A
    watcher thread woken through :func:`signal.set_wakeup_fd` (written by the
    C-level handler, so it needs no Python code in the main thread) waits
    :attr:`GRACE` seconds and, when the run has not stopped by then (a
    transport solve that releases the GIL but does not check signals),
    prints the same message and leaves with ``os._exit(130)`` (143 for
    SIGTERM); the workers notice their parent is gone and leave too
    (:func:`pcsel.executor._die_with_parent`). Results are only ever swapped
    in complete and cache entries are published atomically, so leaving at
    any point is safe.
    """

    GRACE = 0.7

    def __init__(self, message: str):
        self.message = message
        self.done = threading.Event()
        self.active = False

    def __enter__(self):
        if threading.current_thread() is not threading.main_thread():
            return self
        self.r, self.w = os.pipe()
        os.set_blocking(self.w, False)
        try:
            self.old_fd = signal.set_wakeup_fd(self.w, warn_on_full_buffer=False)
        except ValueError:  # pragma: no cover - not the main interpreter
            os.close(self.r), os.close(self.w)
            return self
        self.old_handlers = {signal.SIGINT: signal.signal(signal.SIGINT, signal.default_int_handler),
                             signal.SIGTERM: signal.signal(signal.SIGTERM, _raise_terminated)}
        self.active = True
        threading.Thread(target=self._watch, daemon=True, name="pcsel-sigint").start()
        return self

    def _watch(self) -> None:
        try:
            while not self.done.is_set():
                data = os.read(self.r, 64)
                if not data or self.done.is_set():
                    return
                got = [sig for sig in _STOPPED if sig in data]
                if got:
                    break
        finally:
            os.close(self.r)
        if self.done.wait(self.GRACE):
            return
        word, code = _STOPPED[got[-1]]
        os.write(2, f"{word}: {self.message}\n".encode(errors="replace"))
        os._exit(code)

    def __exit__(self, *exc):
        self.done.set()
        if self.active:
            signal.set_wakeup_fd(self.old_fd)
            for sig, handler in self.old_handlers.items():
                signal.signal(sig, signal.SIG_DFL if handler is None else handler)
            try:
                os.write(self.w, b"\0")  # wake the watcher so it sees done
            except OSError:
                pass
            os.close(self.w)
            self.active = False
        return False


def _interrupt_message(out_dir: Path, run: dict) -> str:
    kept = (f"stages finished so far are kept in the cache {run['cache']}; the next run resumes from them"
            if run.get("cache") is not None else "no cache (--no-cache): the next run starts over")
    return f"{out_dir} was left as it was (nothing half-written); {kept}."


def _floats(text: Optional[str], name: str, count: Optional[int] = None) -> Optional[list[float]]:
    if text is None:
        return None
    items = text.split(",")
    if text.strip() and any(not v.strip() for v in items):
        raise typer.BadParameter(f"expected comma-separated numbers, got {text!r} (an empty item)", param_hint=name)
    try:
        vals = [float(v) for v in items if v.strip()]
    except ValueError:
        raise typer.BadParameter(f"expected comma-separated numbers, got {text!r}", param_hint=name) from None
    if count is not None and len(vals) != count:
        raise typer.BadParameter(f"expected {count} comma-separated numbers, got {text!r}", param_hint=name)
    return vals


class _StageProgress:
    """A rich progress bar per pipeline stage."""

    def __init__(self, enabled: bool):
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        self.bar = Progress(TextColumn("{task.description:<11}"), BarColumn(), MofNCompleteColumn(),
                            TimeElapsedColumn(), console=err, transient=False, disable=not enabled)
        self.tasks: dict[str, int] = {}

    def __enter__(self):
        self.bar.__enter__()
        return self

    def __exit__(self, *exc):
        return self.bar.__exit__(*exc)

    def __call__(self, stage: str, done: int, total: int) -> None:
        if stage not in self.tasks:
            self.tasks[stage] = self.bar.add_task(stage, total=max(total, 1))
        self.bar.update(self.tasks[stage], completed=done if total else 1, total=max(total, 1))


def _levels(text: Optional[str]):
    """``--levels``: a number of levels, or ``auto``."""
    if text is None or text.strip().lower() == "auto":
        return None if text is None else "auto"
    try:
        return int(text)
    except ValueError:
        raise typer.BadParameter(f"expected an integer or 'auto', got {text!r}", param_hint="--levels") from None


def _auto_levels(max_levels, grid_levels, event_tolerance) -> dict:
    """The ``--levels auto`` options given (select refuses them without ``--levels auto``)."""
    return {k: v for k, v in dict(max_levels=max_levels, grid_levels=grid_levels,
                                  event_tolerance=event_tolerance).items() if v is not None}


MaxLevelsOpt = Annotated[Optional[int], typer.Option(help="--levels auto: levels in all, the grid's included. "
                                                     "Default 128.")]
GridLevelsOpt = Annotated[Optional[int], typer.Option(help="--levels auto: the uniform grid it starts from. "
                                                      "Default 16.")]
EventToleranceOpt = Annotated[Optional[float], typer.Option(help="--levels auto: width to which a change in the "
                                                            "component count is bracketed, as a fraction of the "
                                                            "value range. Default 0.005.")]
CacheOpt = Annotated[Optional[str], typer.Option("--cache", help="Stage cache folder or fsspec URL (shared by all "
                                                "Dask workers). Default: $PCSEL_CACHE, else ./cache.")]
NoCacheOpt = Annotated[bool, typer.Option("--no-cache", help="Compute everything; read and write no cache.")]
JobsOpt = Annotated[Optional[int], typer.Option("--jobs", "-j", help="Worker processes for levels, level pairs "
                                               "and paths. Default: all cores.")]
SchedulerOpt = Annotated[Optional[str], typer.Option("--scheduler", help="Run the stages on a Dask cluster: "
                                                    "its scheduler address, e.g. tcp://host:8786.")]


def _run_options(cache: Optional[str], no_cache: bool, jobs: Optional[int], scheduler: Optional[str]) -> dict:
    """The cache/jobs/scheduler keywords of pcsel.select from the CLI options."""
    from .cache import Reuse, default_location
    from .options import check_jobs

    try:
        check_jobs(jobs)  # the one check select makes, before anything else runs
    except PcselError as exc:
        fail(str(exc))
    if no_cache and cache is not None:
        fail("give either --cache DIR or --no-cache, not both.")
    return dict(cache=None if no_cache else (cache or default_location()), jobs=jobs, scheduler=scheduler,
                reuse=Reuse())


def _check_parameters(run: dict, **params) -> None:
    """Every parameter of a run, checked before anything else looks at the output folder or the input.

    ``params``: :func:`pcsel.select`'s option keywords (``epsilon`` required);
    ``run``: from :func:`_run_options`. A bad parameter is then reported as
    itself, never as "output folder exists" or after a long run.
    """
    from .options import Options, RunOptions

    Options.from_kwargs(**params)
    RunOptions(cache=run.get("cache"), jobs=run.get("jobs"), scheduler=run.get("scheduler"))
    _check_level_choice(params.get("levels"), params.get("isovalues"), params.get("value_range"),
                        params.get("isovalue"))


def _check_level_choice(levels, isovalues, value_range, isovalue) -> None:
    """The rules of pcsel.inputs on which levels to take that need no input (same messages)."""
    import math

    from .errors import ParameterError

    if isovalues is not None and (levels is not None or value_range is not None):
        raise ParameterError("Give either 'isovalues' or 'levels'/'value_range' to select, not both.")
    if isovalue is not None and (isovalues is not None or levels is not None):
        raise ParameterError("Give 'isovalue' (one level) or 'levels'/'isovalues' to select, not both.")
    if isovalues is not None:
        if not isovalues or not all(math.isfinite(v) for v in isovalues):
            raise ParameterError(f"The 'isovalues' parameter of select must be finite numbers. Got {isovalues!r} "
                             f"instead.")
        if len(set(isovalues)) != len(isovalues):
            raise ParameterError(f"The 'isovalues' parameter of select must not repeat values. Got {isovalues!r} "
                             f"instead.")
    if value_range is not None and not (all(math.isfinite(v) for v in value_range)
                                        and value_range[0] < value_range[1]):
        raise ParameterError(f"The 'value_range' parameter of select must be lo < hi. Got {value_range!r} instead.")
    if isovalue is not None and not math.isfinite(isovalue):
        raise ParameterError(f"The 'isovalue' parameter of select must be finite. Got {isovalue!r} instead.")


def _stop(exc: BaseException, message: str) -> None:
    """Report a run stopped by Ctrl-C or SIGTERM in one line and exit 130 / 143."""
    word, code = _stopped(exc)
    err.print(f"[bold red]{word}:[/] {message}", highlight=False, soft_wrap=True)
    raise typer.Exit(code) from None


def _print_reuse(run: dict) -> None:
    if run["cache"] is None:
        err.print("cache: off", highlight=False, soft_wrap=True)
    else:
        from .cache import check_cache

        err.print(f"cache {check_cache(run['cache']).root}: {run['reuse'].summary()}", highlight=False,
                  soft_wrap=True)


def _print_result(sel, out_dir: Path) -> None:
    for line in sel.summary().splitlines():
        out.print(line, highlight=False)
    reps = ", ".join(f"L{lv}:{c} ({sel.levels[lv]['value']:.4g})" for lv, c in sel.representatives[:40])
    more = f" ... (+{len(sel.representatives) - 40})" if len(sel.representatives) > 40 else ""
    out.print(f"representatives: {reps}{more}", highlight=False)
    for note in sel.notes:
        err.print(f"[yellow]note:[/] {note}", highlight=False)
    out.print(f"results written to [bold]{out_dir}[/]", highlight=False)


@app.command()
def select(
    input: Annotated[str, typer.Argument(help="Volume file (.npy .npz .raw .nrrd .vti .nii[.gz] .zarr), folder of "
                                              "volumes (time series), folder of meshes/point clouds, or a built-in "
                                              "data set name (see 'pcsel datasets list').")],
    epsilon: Annotated[float, typer.Option(help="Hausdorff tolerance: in cells (smallest voxel spacing) for "
                                                "volumes, world units for surfaces.")],
    out_dir: Annotated[Path, typer.Option("--out", help="Results folder to write.")] = Path("pcsel-results"),
    levels: Annotated[Optional[str], typer.Option(help="Number of isovalues evenly spaced strictly inside the data "
                                                       "range (or --range), or 'auto': a grid refined where "
                                                       "surfaces change and around topology events. Default "
                                                       "32.")] = None,
    max_levels: MaxLevelsOpt = None,
    grid_levels: GridLevelsOpt = None,
    event_tolerance: EventToleranceOpt = None,
    isovalues: Annotated[Optional[str], typer.Option(help="Explicit isovalues, comma-separated.")] = None,
    value_range: Annotated[Optional[str], typer.Option("--range", help="Sub-range lo,hi swept by --levels.")] = None,
    isovalue: Annotated[Optional[float], typer.Option(help="The one isovalue of a time series of volumes.")] = None,
    shape: Annotated[Optional[str], typer.Option(help=".raw only: X,Y,Z (x varies fastest in the file).")] = None,
    dtype: Annotated[Optional[str], typer.Option(help=".raw only: numpy dtype (uint8, uint16, float32, ...).")] = None,
    byteorder: Annotated[str, typer.Option(help=".raw only: little or big.")] = "little",
    spacing: Annotated[Optional[str], typer.Option(help="Voxel size sx,sy,sz (x first for files; per array axis "
                                                        "for .npy/.npz/.zarr). Overrides the header.")] = None,
    coarse_points: Annotated[int, typer.Option(help="Points on the largest component for matching (Sec. 5).")] = 256,
    dense_points: Annotated[int, typer.Option(help="Points on the largest component for refinement (Sec. 6).")] = 4096,
    sampling: Annotated[str, typer.Option(help="poisson (Poisson-disk by area) or vertices (use the mesh "
                                               "vertices / cloud points as they are).")] = "poisson",
    min_area: Annotated[Optional[float], typer.Option(help="Drop (and report) smaller components, world units. "
                                                           "Default: 4 cell areas for volumes, 0 for surfaces.")] = None,
    measure: Annotated[str, typer.Option(help="MCF masses: uniform (1/n per point) or integer (the paper's "
                                              "1 per point, surplus spread at random).")] = "uniform",
    refinement: Annotated[str, typer.Option(help="greedy (the paper's growing windows), split (split at the "
                                                 "worst node, recurse) or optimal (the fewest representatives: "
                                                 "a shortest path over the feasible windows).")] = "greedy",
    deviation: Annotated[str, typer.Option(help="surface (the surfaces' own deviation from the interpolation: "
                                                "advected meshes, exact point-to-triangle distances) or samples "
                                                "(Hausdorff of the dense clouds, the paper's literal reading; its "
                                                "floor is the sample spacing).")] = "surface",
    method: Annotated[str, typer.Option(help="Whose representatives to write: pcsel, or a baseline on the same "
                                             "levels: contour-tree, similarity-map (both are recorded "
                                             "in selection.json either way).")] = "pcsel",
    seed: Annotated[int, typer.Option(help="Seed of all sampling; same seed, same result.")] = 0,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing results folder.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress display.")] = False,
    cache: CacheOpt = None,
    no_cache: NoCacheOpt = False,
    jobs: JobsOpt = None,
    scheduler: SchedulerOpt = None,
    max_memory: Annotated[Optional[str], typer.Option(help="Refuse volumes whose estimated peak memory is "
                                                           "larger, before reading them: e.g. 8G, 512M, "
                                                           "'unlimited'. Default: 80% of available memory.")] = None,
) -> None:
    """Select representative surfaces and write a results folder."""
    from .pipeline import select as run_select

    from .selection import check_output

    run = _run_options(cache, no_cache, jobs, scheduler)
    message = _interrupt_message(out_dir, run)
    params = dict(epsilon=epsilon, levels=_levels(levels), **_auto_levels(max_levels, grid_levels, event_tolerance),
                  isovalues=_floats(isovalues, "--isovalues"),
                  value_range=_floats(value_range, "--range", 2), isovalue=isovalue, spacing=spacing,
                  shape=shape, dtype=dtype, byteorder=byteorder, max_memory=max_memory,
                  coarse_points=coarse_points, dense_points=dense_points, sampling=sampling, min_area=min_area,
                  measure=measure, refinement=refinement, deviation=deviation, seed=seed, method=method)
    try:
        _check_parameters(run, **params)  # the parameters first, then the output folder, then the run
        check_output(out_dir, input, overwrite, keep=[run["cache"]])  # before the run, not after it
        with _InterruptGuard(message), _StageProgress(not quiet) as prog:
            sel = run_select(input, **params, progress=prog, **run)
            sel.save(out_dir, overwrite=overwrite)
    except PcselError as exc:
        fail(str(exc))
    except KeyboardInterrupt as exc:
        _stop(exc, message)
    _print_reuse(run)
    _print_result(sel, out_dir)


@app.command()
def demo(
    out_dir: Annotated[Path, typer.Option("--out", help="Results folder to write.")] = Path("pcsel-demo"),
    epsilon: Annotated[float, typer.Option(help="Hausdorff tolerance in cells.")] = 2.0,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress display.")] = False,
    cache: CacheOpt = None,
    no_cache: NoCacheOpt = False,
    jobs: JobsOpt = None,
    scheduler: SchedulerOpt = None,
) -> None:
    """Run the whole method on the built-in distorted sphere (64^3, 32 levels)."""
    from .pipeline import select as run_select

    from .selection import check_output

    run = _run_options(cache, no_cache, jobs, scheduler)
    message = _interrupt_message(out_dir, run)
    try:
        _check_parameters(run, epsilon=epsilon, levels=32)
        # the demo replaces its own earlier results folder, never anything else (checked before the run)
        check_output(out_dir, "distorted-sphere", True, keep=[run["cache"]])
        with _InterruptGuard(message), _StageProgress(not quiet) as prog:
            sel = run_select("distorted-sphere", epsilon=epsilon, levels=32, progress=prog, **run)
            sel.save(out_dir, overwrite=True)
    except PcselError as exc:
        fail(str(exc))
    except KeyboardInterrupt as exc:
        _stop(exc, message)
    _print_reuse(run)
    _print_result(sel, out_dir)


def _human(n: int) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB"):
        if n < 1000 or unit == "TB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return str(n)


@cache_app.command("info")
def cache_info(cache: CacheOpt = None) -> None:
    """Size of the cache and its entries per stage."""
    from .cache import Cache, default_location

    try:
        info = Cache(cache or default_location()).info()
    except PcselError as exc:
        fail(str(exc))
    out.print(f"cache {info['location']}: {_human(info['total_bytes'])}, "
              f"{sum(info['entries'].values())} entries", highlight=False)
    for stage, count in info["entries"].items():
        out.print(f"  {stage:<11} {count:>7} entries  {_human(info['bytes'][stage]):>9}", highlight=False)


@cache_app.command("clear")
def cache_clear(
    cache: CacheOpt = None,
    older_than: Annotated[Optional[str], typer.Option("--older-than", help="Only entries created more than this "
                                                      "long ago: 90s, 30m, 12h, 7d, 2w.")] = None,
) -> None:
    """Remove the cache's entries (all, or those older than --older-than)."""
    from .cache import Cache, default_location, parse_age

    try:
        age = None if older_than is None else parse_age(older_than)
        c = Cache(cache or default_location())
        removed = c.clear(older_than=age)
    except PcselError as exc:
        fail(str(exc))
    out.print(f"removed {removed} entries from {c.root}", highlight=False)


@datasets_app.command("list")
def datasets_list() -> None:
    """List the built-in data sets."""
    from .datasets import DATASETS, defaults

    for name, (_, desc) in DATASETS.items():
        extra = ", ".join(f"{k}={v}" for k, v in defaults(name).items())
        out.print(f"[bold]{name:<18}[/] {desc}" + (f" (default {extra})" if extra else ""), highlight=False)


@app.command()
def sweep(
    input: Annotated[str, typer.Argument(help="A results folder (its refinement is re-run as it is) or any input "
                                              "of 'pcsel select' (run once).")],
    epsilon: Annotated[str, typer.Option(help="Epsilons: start:stop:count (inclusive), a,b,c, or one number; "
                                              "in cells for volumes.")] = "0.5:4:8",
    out_dir: Annotated[Path, typer.Option("--out", help="Folder for sweep.csv, sweep.md and sweep.png.")] = Path(
        "pcsel-sweep"),
    levels: Annotated[Optional[str], typer.Option(help="Isovalues of a volume input, or 'auto' (see 'pcsel "
                                                       "select').")] = None,
    max_levels: MaxLevelsOpt = None,
    grid_levels: GridLevelsOpt = None,
    event_tolerance: EventToleranceOpt = None,
    refinement: Annotated[Optional[str], typer.Option(help="greedy, split or optimal (see 'pcsel select').")] = None,
    value_range: Annotated[Optional[str], typer.Option("--range", help="Sub-range lo,hi swept by --levels.")] = None,
    isovalue: Annotated[Optional[float], typer.Option(help="The one isovalue of a time series.")] = None,
    dense_points: Annotated[Optional[int], typer.Option(help="Points on the largest component for "
                                                             "refinement.")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress display.")] = False,
    cache: CacheOpt = None,
    no_cache: NoCacheOpt = False,
    jobs: JobsOpt = None,
) -> None:
    """Representatives per epsilon (the paper's Fig. 3 b-d), re-running only the refinement."""
    from .sweep import parse_epsilons, sweep as run_sweep, write_sweep

    folder = (Path(input) / "selection.json").is_file()
    given = {k: v for k, v in dict(levels=_levels(levels), value_range=_floats(value_range, "--range", 2),
                                   isovalue=isovalue, dense_points=dense_points, refinement=refinement,
                                   **_auto_levels(max_levels, grid_levels, event_tolerance)).items()
             if v is not None}
    if folder and given:
        fail(f"{input}: a results folder is swept as it is; drop {', '.join('--' + k.replace('_', '-') for k in given)}.")
    run = {} if folder else _run_options(cache, no_cache, jobs, None)
    kept = (f"stages finished so far are kept in the cache {run['cache']}; the next run resumes from them"
            if run.get("cache") is not None else "nothing was kept")
    message = f"nothing was written to {out_dir}; {kept}."
    try:
        eps = parse_epsilons(epsilon)
        if not folder:
            _check_parameters(run, epsilon=min(eps), **given)
        if out_dir.exists() and not out_dir.is_dir():
            fail(f"{out_dir}: exists and is not a folder (the sweep writes sweep.csv, sweep.md and sweep.png "
                 f"into a folder).")
        with _InterruptGuard(message), _StageProgress(not quiet) as prog:
            sw = run_sweep(input, epsilon, progress=prog, **given, **run)
        paths = write_sweep(sw, out_dir)
    except PcselError as exc:
        fail(str(exc))
    except KeyboardInterrupt as exc:
        _stop(exc, message)
    out.print(sw.markdown(), highlight=False)
    out.print(f"sweep written to [bold]{paths['csv']}[/], {paths['markdown'].name}, {paths['plot'].name}",
              highlight=False)


def _load_results(results: Path):
    from .selection import Selection

    if not results.exists():
        fail(f"{results}: no such results folder.")
    return Selection.load(results)


_RenderCacheOpt = Annotated[Optional[str], typer.Option("--cache", help="Also keep renders in this stage cache "
                                                       "(folder or URL). Default: $PCSEL_CACHE if set.")]
_RenderNoCacheOpt = Annotated[bool, typer.Option("--no-cache", help="Render everything; read and write neither "
                                                 "RESULTS/thumbnails/ nor a stage cache.")]


def _render_cache(cache: Optional[str], no_cache: bool):
    """The stage cache renders are kept in (None: none), checked before the results are read."""
    import os

    from .cache import ENV_VAR, check_cache

    if no_cache and cache is not None:
        fail("give either --cache DIR or --no-cache, not both.")
    return None if no_cache else check_cache(cache or os.environ.get(ENV_VAR) or None)


def _thumbnails(sel, results: Path, stage_cache, no_cache: bool, quiet: bool, **kw) -> dict:
    """Renders of every component, from RESULTS/thumbnails/ (and a stage cache) when there."""
    from .viz.render import render_thumbnails

    with _StageProgress(not quiet) as prog:
        return render_thumbnails(sel, cache_dir=None if no_cache else results / "thumbnails", cache=stage_cache,
                                 progress=prog, **kw)


@app.command()
def report(
    results: Annotated[Path, typer.Argument(help="Results folder written by 'pcsel select'.")],
    out_file: Annotated[Optional[Path], typer.Option("--out", help="HTML file to write. Default "
                                                                   "RESULTS/report.html.")] = None,
    size: Annotated[int, typer.Option(help="Thumbnail size in pixels.")] = 96,
    detail_size: Annotated[int, typer.Option(help="Detail render size in pixels.")] = 384,
    cache: _RenderCacheOpt = None,
    no_cache: _RenderNoCacheOpt = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress display.")] = False,
) -> None:
    """Write the interactive graph view: one self-contained HTML file."""
    from .errors import check_int
    from .viz import write_report

    try:
        check_int("size", size, "report", 8), check_int("detail_size", detail_size, "report", 8)
        stage_cache = _render_cache(cache, no_cache)
        sel = _load_results(results)
        thumbs = _thumbnails(sel, results, stage_cache, no_cache, quiet, size=size, detail_size=detail_size)
        path = write_report(sel, out_file or results / "report.html", thumbnails=thumbs)
    except PcselError as exc:
        fail(str(exc))
    rendered = [t.seconds for t in thumbs.values() if not t.cached]
    timing = f", {sum(rendered) / len(rendered):.2f} s each" if rendered else ""
    out.print(f"{len(thumbs)} components: {len(rendered)} rendered{timing}, {len(thumbs) - len(rendered)} "
              f"from the cache", highlight=False)
    out.print(f"report written to [bold]{path}[/] ({path.stat().st_size / 1e6:.1f} MB)", highlight=False)


@app.command()
def view(
    results: Annotated[Path, typer.Argument(help="Results folder written by 'pcsel select'.")],
    level: Annotated[Optional[int], typer.Option(help="Only this level (index): all its components.")] = None,
    all_components: Annotated[bool, typer.Option("--all", help="All components, not only the "
                                                               "representatives.")] = False,
    clip: Annotated[bool, typer.Option(help="Cut away the half facing the camera (nested surfaces).")] = True,
    screenshot: Annotated[Optional[Path], typer.Option(help="Render the view off-screen to this image, "
                                                            ".png (or .jpg .bmp .tif .webp); no window, "
                                                            "works headless.")] = None,
    width: Annotated[int, typer.Option(help="Window / screenshot width in pixels.")] = 1280,
    height: Annotated[int, typer.Option(help="Window / screenshot height in pixels.")] = 800,
) -> None:
    """Show the representatives (or all components) in Open3D's viewer, coloured by path."""
    from .errors import check_int
    from .viz import view as run_view
    from .viz.view import screenshot_path

    try:
        if screenshot is not None:  # checked before the results are read or anything is rendered
            screenshot_path(screenshot, "--screenshot")
        check_int("width", width, "view", 8), check_int("height", height, "view", 8)
        sel = _load_results(results)
        scene = run_view(sel, level=level, all=all_components, clip=clip, screenshot=screenshot,
                         width=width, height=height)
    except PcselError as exc:
        fail(str(exc))
    out.print(f"drawn ({len(scene.items)}): " + ", ".join(scene.names), highlight=False)
    if scene.screenshot is not None:
        out.print(f"screenshot written to [bold]{scene.screenshot}[/]", highlight=False)


@app.command()
def figure(
    results: Annotated[Path, typer.Argument(help="Results folder written by 'pcsel select'.")],
    out_file: Annotated[Path, typer.Option("--out", help="Image to write (.png, .pdf, .svg); a folder gets "
                                                         "figure.png inside it.")] = Path("figure.png"),
    dpi: Annotated[int, typer.Option(help="Resolution in dots per inch.")] = 150,
    clip: Annotated[bool, typer.Option(help="Clip the render of the representatives.")] = True,
    cache: _RenderCacheOpt = None,
    no_cache: _RenderNoCacheOpt = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress display.")] = False,
) -> None:
    """Write a static figure like the paper's Fig. 4: representatives above the graph."""
    from .errors import check_int
    from .viz import write_figure
    from .viz.figure import figure_path

    try:
        target = figure_path(out_file, "--out", "figure")  # checked before the results are read
        check_int("dpi", dpi, "figure")
        stage_cache = _render_cache(cache, no_cache)
        sel = _load_results(results)
        thumbs = _thumbnails(sel, results, stage_cache, no_cache, quiet)
        path = write_figure(sel, target, thumbnails=thumbs, clip=clip, dpi=dpi)
    except PcselError as exc:
        fail(str(exc))
    out.print(f"figure written to [bold]{path}[/]", highlight=False)


@app.command()
def export(
    results: Annotated[Path, typer.Argument(help="Results folder written by 'pcsel select'.")],
    fmt: Annotated[str, typer.Option("--format", help="vtk: the representatives as one .vtm multiblock of .vtp "
                                                      "surfaces and the graph as a .vtp of lines (ParaView).")] = "vtk",
    out_dir: Annotated[Optional[Path], typer.Option("--out", help="Folder to write. Default "
                                                                  "RESULTS/vtk.")] = None,
    all_components: Annotated[bool, typer.Option("--all", help="Every component in the multiblock, not only the "
                                                               "representatives.")] = False,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing export folder (never any other "
                                                 "folder).")] = False,
) -> None:
    """Export a results folder for other tools (ParaView / VTK files)."""
    from .errors import check_choice
    from .export import FORMATS, check_export_folder, export as run_export

    target = out_dir if out_dir is not None else results / fmt
    try:
        check_choice("format", fmt, "export", FORMATS)  # checked before the results are read
        check_export_folder(target, overwrite, results)
        sel = _load_results(results)
        done = run_export(sel, target, fmt, all=all_components, overwrite=overwrite, results=results)
    except PcselError as exc:
        fail(str(exc))
    out.print(f"{len(done.nodes)} surfaces written to [bold]{done.surfaces}[/], the graph "
              f"({len(sel.components)} nodes, {len(sel.edges)} edges, {len(sel.segments)} segments) to "
              f"[bold]{done.graph}[/]", highlight=False)


def main() -> None:
    """Console-script entry point."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _raise_terminated)  # SIGTERM stops any command like Ctrl-C
    try:
        app()
    except KeyboardInterrupt as exc:
        word, code = _stopped(exc)
        err.print(f"[bold red]{word}[/]")
        sys.exit(code)
    except PcselError as exc:  # a command that did not catch its own
        from rich.markup import escape

        err.print(f"[bold red]error:[/] {escape(str(exc))}", highlight=False, soft_wrap=True)
        sys.exit(1)
    except MemoryError:
        err.print("[bold red]error:[/] out of memory; lower --dense-points / --levels or use a smaller "
                  "volume.", highlight=False)
        sys.exit(1)


if __name__ == "__main__":
    main()
