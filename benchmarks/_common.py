"""Shared helpers of the benchmarks: synthetic volumes, timing, result files.

Benchmarks are never part of the test suite: run them by hand
(``.venv/bin/python benchmarks/<name>.py [--quick]``); each writes
``benchmarks/results/<name>.json`` and a Markdown table next to it.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"


def machine() -> dict:
    """What the numbers were measured on."""
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        cpu = platform.processor()
    mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    return {"cpu": cpu, "cores": os.cpu_count(), "memory_gib": round(mem, 1), "python": platform.python_version()}


def smooth_field(shape: tuple[int, int, int], seed: int = 0, blobs: int = 6) -> np.ndarray:
    """A smooth synthetic scalar field: large Gaussian blobs plus band-limited noise.

    Gives nested, merging and splitting isosurfaces over its range, like the
    paper's data sets, at any size (array ``[z, y, x]``, float32).
    """
    from scipy.ndimage import gaussian_filter

    rng = np.random.default_rng(seed)
    axes = [np.linspace(0.0, 1.0, n, dtype=np.float32) for n in shape]
    z, y, x = np.meshgrid(*axes, indexing="ij", sparse=True)
    f = np.zeros(shape, np.float32)
    for _ in range(blobs):
        c = rng.uniform(0.2, 0.8, 3)
        s = rng.uniform(0.08, 0.18)
        f += rng.uniform(0.5, 1.0) * np.exp(-((z - c[0]) ** 2 + (y - c[1]) ** 2 + (x - c[2]) ** 2) / (2 * s * s))
    coarse = rng.normal(size=tuple(max(4, n // 16) for n in shape)).astype(np.float32)
    from scipy.ndimage import zoom
    noise = zoom(gaussian_filter(coarse, 1.0), [n / m for n, m in zip(shape, coarse.shape)], order=1)
    f += 0.15 * noise[: shape[0], : shape[1], : shape[2]] / (np.abs(noise).max() + 1e-12)
    return f


def median_time(fn, repeats: int = 3) -> tuple[float, object]:
    """Median wall time of ``fn()`` over ``repeats`` runs, and its last result."""
    times, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), out


def run_isolated(code: str, timeout: float = 3600, guard_gib: float | None = None) -> dict:
    """Run ``code`` in a fresh interpreter; it must print one JSON line last.

    The child's peak resident memory (``ru_maxrss``, the larger of the child
    itself and its largest worker process) is added as ``peak_rss_mib``.
    ``guard_gib`` caps the child's address space (``RLIMIT_AS``, inherited by
    its workers) so a run that outgrows it fails with ``MemoryError``
    instead of driving a shared machine into the kernel's OOM killer (a
    512^3 / 32-level run reached 21.7 GB RSS and was killed that way).
    """
    wrapper = code + ("\nimport resource, json as _j\n"
                      "print(_j.dumps({'__rss': max(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, "
                      "resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)}))\n")

    def limit():  # runs in the child before exec
        if guard_gib:
            import resource
            cap = int(guard_gib * 2**30)
            resource.setrlimit(resource.RLIMIT_AS, (cap, cap))

    proc = subprocess.run([sys.executable, "-c", wrapper], capture_output=True, text=True, timeout=timeout,
                          preexec_fn=limit if guard_gib else None)
    if proc.returncode != 0:
        err = proc.stderr.strip().splitlines()
        memory = any("MemoryError" in ln or "bad_alloc" in ln or "Cannot allocate" in ln for ln in err)
        raise RuntimeError(("out of memory under the %.0f GiB guard: " % guard_gib if memory and guard_gib else "")
                           + (err[-1] if err else f"child failed (code {proc.returncode})"))
    lines = [ln for ln in proc.stdout.strip().splitlines() if ln.startswith("{")]
    result = json.loads(lines[-2])
    result["peak_rss_mib"] = round(json.loads(lines[-1])["__rss"] / 1024, 1)
    return result


def _children(pid: int) -> list[int]:
    out = []
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{tid}/children") as fh:
                out += [int(x) for x in fh.read().split()]
    except OSError:
        pass
    return out


def _rss_bytes(pid: int) -> int:
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


class StageClock:
    """Progress callback of a timed ``pcsel.select``: when each stage first and last reported.

    :meth:`spans` gives seconds per stage, plus ``input`` (before the first
    report) and ``baselines+result`` (after the last); ``start``: seconds from
    this clock's creation to the run's start, ``wall``: the run's wall time.
    """

    def __init__(self) -> None:
        self.t0 = time.perf_counter()
        self.stages: dict = {}

    def __call__(self, stage: str, done: int, total: int) -> None:
        now = time.perf_counter() - self.t0
        s = self.stages.setdefault(stage, [now, now])
        s[1] = now

    def spans(self, wall: float, start: float = 0.0) -> dict:
        out = {k: round(v[1] - v[0], 2) for k, v in self.stages.items()}
        if self.stages:
            out["input"] = round(min(v[0] for v in self.stages.values()) - start, 2)
            out["baselines+result"] = round(wall + start - max(v[1] for v in self.stages.values()), 2)
        return out


class TreeMemory:
    """Peak resident memory of this process plus all its descendants, summed.

    A thread samples ``VmRSS`` of the process tree every ``interval``
    seconds while the ``with`` block runs (joblib/Dask workers included, which
    ``ru_maxrss`` reports only one at a time). Shared pages (a file-backed
    volume mapped by every worker) count once per process, so this is an
    upper bound of the machine's use.
    """

    def __init__(self, interval: float = 0.1):
        self.interval, self.peak = interval, 0
        self._stop = None

    def sample(self) -> int:
        todo, total, seen = [os.getpid()], 0, set()
        while todo:
            pid = todo.pop()
            if pid in seen:
                continue
            seen.add(pid)
            total += _rss_bytes(pid)
            todo += _children(pid)
        self.peak = max(self.peak, total)
        return total

    def __enter__(self):
        import threading
        self._stop = threading.Event()

        def loop():
            while not self._stop.wait(self.interval):
                self.sample()

        self.sample()
        self._thread = threading.Thread(target=loop, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.sample()


def write_results(name: str, payload: dict, table: str) -> Path:
    """Write ``results/<name>.json`` and ``results/<name>.md``; return the JSON path."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    payload = {"machine": machine(), "date": time.strftime("%Y-%m-%d %H:%M"), **payload}
    path = RESULTS / f"{name}.json"
    path.write_text(json.dumps(payload, indent=1))
    (RESULTS / f"{name}.md").write_text(table + "\n")
    print(table)
    print(f"\nwritten: {path}")
    return path


def fit_exponent(xs, ys) -> float:
    """Slope of log(y) against log(x): y ~ x^k."""
    lx, ly = np.log(np.asarray(xs, float)), np.log(np.asarray(ys, float))
    return float(np.polyfit(lx, ly, 1)[0])
