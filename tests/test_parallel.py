"""Parallel stages: joblib processes and a Dask cluster give the local, sequential result.

Correctness only (identical selections and the cache filled by the workers);
no timing. The Dask test starts ``dask scheduler`` and ``dask worker`` as
separate processes bound to 127.0.0.1 only, and always stops them.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import pcsel
from pcsel import cache as pcache
from pcsel.cache import Reuse
from pcsel.datasets import gauss_blob

REPO = Path(__file__).resolve().parents[1]
KW = dict(epsilon=1.0, levels=8, coarse_points=48, dense_points=256)


@pytest.fixture(scope="module")
def blob() -> np.ndarray:
    return np.asarray(gauss_blob(24).data)


@pytest.fixture(scope="module")
def local(blob) -> str:
    """The sequential, uncached selection (JSON)."""
    return as_json(pcsel.select(blob, jobs=1, **KW))


def as_json(sel) -> str:
    return json.dumps(sel.to_dict(), sort_keys=True)


def test_two_processes_give_the_sequential_result(blob, local, tmp_path):
    r = Reuse()
    sel = pcsel.select(blob, jobs=2, reuse=r, **KW)
    assert as_json(sel) == local
    assert r.computed["levels"] == 8 and r.computed["table"] == 7
    cached = pcsel.select(blob, jobs=2, cache=tmp_path / "c", **KW)  # workers publish to the cache
    assert as_json(cached) == local
    r = Reuse()
    again = pcsel.select(blob, jobs=1, cache=tmp_path / "c", reuse=r, **KW)
    assert as_json(again) == local and sum(r.computed.values()) == 0


def test_clouds_match_across_processes(blob):
    a = pcsel.select(blob, jobs=1, **KW)
    b = pcsel.select(blob, jobs=2, **KW)
    for n in a.dense:
        assert np.array_equal(a.dense[n], b.dense[n]) and np.array_equal(a.coarse[n], b.coarse[n])


# ----------------------------------------------------------------------------- dask

def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _dask_cli() -> list[str]:
    exe = Path(sys.executable).with_name("dask")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "dask"]


def _stop(proc: subprocess.Popen) -> None:
    """SIGTERM, then SIGKILL after a grace period; only this process (by its id)."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


@pytest.fixture
def dask_cluster(tmp_path):
    """A scheduler and one worker (two processes) on 127.0.0.1; yields the address."""
    pytest.importorskip("distributed")
    from distributed import Client

    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    logs = [open(tmp_path / name, "w") for name in ("scheduler.log", "worker.log")]
    procs = []
    try:
        procs.append(subprocess.Popen(_dask_cli() + ["scheduler", "--host", "127.0.0.1", "--port", str(port),
                                                     "--no-dashboard", "--no-show"],
                                      stdout=logs[0], stderr=subprocess.STDOUT, env=env, cwd=tmp_path))
        procs.append(subprocess.Popen(_dask_cli() + ["worker", address, "--host", "127.0.0.1", "--nthreads", "1",
                                                     "--nworkers", "1", "--no-nanny", "--no-dashboard",
                                                     "--death-timeout", "60"],
                                      stdout=logs[1], stderr=subprocess.STDOUT, env=env, cwd=tmp_path))
        deadline = time.monotonic() + 40
        client = None
        while client is None:
            try:
                client = Client(address, timeout=5)
            except OSError:
                if time.monotonic() > deadline or procs[0].poll() is not None:
                    raise
                time.sleep(0.5)
        try:
            client.wait_for_workers(1, timeout=40)
        finally:
            client.close()
        yield address
    finally:
        for p in reversed(procs):  # worker first, while its scheduler still answers
            _stop(p)
        for f in logs:
            f.close()


def test_dask_cluster_gives_the_local_result(blob, local, tmp_path, dask_cluster):
    before = pcache.COMPUTED.copy()
    r = Reuse()
    sel = pcsel.select(blob, scheduler=dask_cluster, cache=tmp_path / "shared", reuse=r, **KW)
    assert as_json(sel) == local
    assert r.computed["levels"] == 8 and r.computed["clouds"] == 16 and r.computed["table"] == 7
    # the stages ran in the worker process, not here
    for stage in ("levels", "clouds", "table", "refinement"):
        assert pcache.COMPUTED[stage] == before[stage], stage
    # and published to the shared cache: a local run now reuses all of it
    r = Reuse()
    again = pcsel.select(blob, jobs=1, cache=tmp_path / "shared", reuse=r, **KW)
    assert as_json(again) == local and sum(r.computed.values()) == 0


@pytest.mark.parametrize("deviation, starts", [("samples", ([0, 5, 10],)),
                                               ("surface", ([0, 4, 9], [0, 6]))])
def test_a_path_walked_in_chunks_gives_the_walk_from_0(deviation, starts, monkeypatch, tmp_path):
    """The greedy walk of one long path split over the workers (pipeline._chunks) joins into the
    sequential result, uncached and cached. On the surface measure (segments [0, 7], [7, 10],
    [10, 15]) a chunk's walk stops inside another's segment: the join walks on (resume)."""
    from pcsel import pipeline
    from pcsel.datasets import distorted_sphere

    vol = distorted_sphere(32)
    kw = dict(epsilon=0.5, levels=16, coarse_points=48, dense_points=256, deviation=deviation)
    whole = as_json(pcsel.select(vol, jobs=1, **kw))
    assert max(len(p) for p in json.loads(whole)["paths"]) == 16
    resumed = []
    run = pipeline._run_refinement

    def resume(*args):
        resumed.append(args[-2])
        return run(*args)
    monkeypatch.setattr(pipeline, "_run_refinement", resume)
    for k, st in enumerate(starts):
        monkeypatch.setattr(pipeline, "_chunks", lambda ex, paths, *a, s=st: [s if len(p) == 16 else [0]
                                                                               for p in paths])
        assert as_json(pcsel.select(vol, jobs=2, **kw)) == whole, st
        if k == 0:
            assert as_json(pcsel.select(vol, jobs=2, cache=tmp_path / "c", **kw)) == whole, st
    assert bool(resumed) == (deviation == "surface"), resumed
