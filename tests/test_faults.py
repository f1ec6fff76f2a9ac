"""Faults: SIGINT, SIGKILL at random points, disk full / read-only output, solver failures (issue 6).

Invariants: the output folder is either the old one or the complete new
one, never half; the cache holds no torn entry (every manifest loads with
matching checksums); a failure is one line and exit code 1 (130 for SIGINT).
"""

from __future__ import annotations

import errno
import json
import os
import random
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import pcsel
from pcsel import SolverError
from pcsel.cli import app

from .conftest import invoke_twice, sphere_field

FAST = dict(coarse_points=32, dense_points=128, cache=None, jobs=1)
PCSEL = [sys.executable, "-m", "pcsel.cli"]
runner = CliRunner()
ROOT = Path(__file__).resolve().parents[1]


def env() -> dict:
    e = dict(os.environ)
    e["PYTHONPATH"] = str(ROOT) + os.pathsep + e.get("PYTHONPATH", "")
    return e


def assert_complete(folder: Path) -> dict:
    """A results folder that loads completely; returns its selection.json."""
    sel = pcsel.Selection.load(folder)
    for lvl, comp in sel.representatives:
        assert (folder / "representatives" / f"level{lvl:03d}_component{comp:03d}.ply").is_file()
    assert set(sel.dense) == {c.node for c in sel.components}
    return json.loads((folder / "selection.json").read_text())


def assert_cache_untorn(cache_dir: Path) -> int:
    """Every published cache entry loads back with matching checksums (no CacheWarning)."""
    from pcsel.cache import Cache, CacheWarning

    cache = Cache(str(cache_dir))
    n = 0
    with warnings.catch_warnings():
        warnings.simplefilter("error", CacheWarning)
        for stage, key, _, _ in list(cache.entries()):
            assert cache.load(stage, key) is not None, (stage, key)
            n += 1
    return n


def hidden_leftovers(parent: Path, name: str) -> list[str]:
    return [p.name for p in parent.iterdir() if p.name.startswith(f".{name}.")]


# ----------------------------------------------------------------------------- SIGINT

def test_sigint_stops_a_long_solve_promptly_and_keeps_everything_consistent(tmp_path):
    """Ctrl-C inside a multi-second transport solve (C code, no signal checks)."""
    np.save(tmp_path / "v.npy", sphere_field(32))
    out, cache = tmp_path / "res", tmp_path / "cache"
    args = PCSEL + ["select", str(tmp_path / "v.npy"), "--epsilon", "0.5", "--isovalues", "5,7,9,11",
                    "--coarse-points", "64", "--dense-points", "4096", "--jobs", "1", "-q",
                    "--cache", str(cache), "--out", str(out)]
    proc = subprocess.Popen(args, env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # wait until the run is inside refinement: level and cloud entries published
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if (cache / "table").is_dir():
            break
        time.sleep(0.05)
    assert proc.poll() is None, proc.communicate()
    time.sleep(0.3)
    sent = time.monotonic()
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    latency = time.monotonic() - sent
    print(f"SIGINT -> exit in {latency:.2f} s")
    assert proc.returncode == 130, (stdout, stderr)
    assert "interrupted" in stderr and "left as it was" in stderr and "resumes" in stderr
    assert "Traceback" not in stderr
    assert not out.exists() and hidden_leftovers(tmp_path, "res") == []
    kept = assert_cache_untorn(cache)
    assert kept > 0
    # the next run resumes: levels and clouds come from the cache
    r = subprocess.run(args[:-2] + ["--dense-points", "512", "--out", str(out)], env=env(),
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "reused" in r.stderr and assert_complete(out)


def test_keyboard_interrupt_in_process_is_exit_130_with_a_message(tmp_path, monkeypatch):
    import pcsel.pipeline as pipeline

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(pipeline, "select", boom)
    np.save(tmp_path / "v.npy", sphere_field(12))
    r = runner.invoke(app, ["select", str(tmp_path / "v.npy"), "--epsilon", "1", "--no-cache",
                            "--out", str(tmp_path / "o")])
    assert r.exit_code == 130 and "interrupted" in r.output and "no cache" in r.output
    assert not (tmp_path / "o").exists()
    # with the default cache on: the message says the next run resumes
    r = invoke_twice(runner, ["select", str(tmp_path / "v.npy"), "--epsilon", "1", "--out", str(tmp_path / "o")])
    assert r.exit_code == 130 and "interrupted" in r.output and "resumes" in r.output
    assert not (tmp_path / "o").exists()


# ----------------------------------------------------------------------------- SIGKILL

_SAVE_LOOP = """
import sys, pcsel
a, b = pcsel.Selection.load(sys.argv[1]), pcsel.Selection.load(sys.argv[2])
print("ready", flush=True)
while True:
    a.save(sys.argv[3], overwrite=True)
    b.save(sys.argv[3], overwrite=True)
"""


def test_sigkill_during_saves_leaves_old_or_complete_new_folder(tmp_path):
    """Kill a process that swaps two results into one folder, at random moments (5; more with PCSEL_KILLS)."""
    a = pcsel.select(sphere_field(16), levels=3, epsilon=2, **FAST)
    b = pcsel.select(sphere_field(16), levels=5, epsilon=2, **FAST)
    a.save(tmp_path / "a")
    b.save(tmp_path / "b")
    ja, jb = (json.loads((tmp_path / n / "selection.json").read_text()) for n in "ab")
    out = tmp_path / "out"
    a.save(out)
    rng = random.Random(6)
    for _ in range(int(os.environ.get("PCSEL_KILLS", "5"))):
        proc = subprocess.Popen([sys.executable, "-c", _SAVE_LOOP, str(tmp_path / "a"), str(tmp_path / "b"),
                                 str(out)], env=env(), stdout=subprocess.PIPE, text=True)
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(rng.uniform(0.0, 0.4))
        proc.kill()
        proc.wait()
        got = assert_complete(out)
        assert got in (ja, jb)
    # leftovers of killed saves are hidden and removed by the next save
    a.save(out, overwrite=True)
    assert hidden_leftovers(tmp_path, "out") == []


@pytest.mark.slow
def test_sigkill_during_cli_runs_keeps_output_and_cache_consistent(tmp_path):
    """Kill `pcsel select --overwrite` at random points of the run (several), then resume."""
    np.save(tmp_path / "v.npy", sphere_field(20))
    out, cache = tmp_path / "res", tmp_path / "cache"
    base = PCSEL + ["select", str(tmp_path / "v.npy"), "--epsilon", "1", "--levels", "6", "--coarse-points",
                    "32", "--dense-points", "256", "--jobs", "1", "-q", "--cache", str(cache), "--out",
                    str(out), "--overwrite"]
    r = subprocess.run(base + ["--seed", "1"], env=env(), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    old = assert_complete(out)
    t0 = time.monotonic()
    r = subprocess.run(base + ["--seed", "2"], env=env(), capture_output=True, text=True, timeout=300)
    full = time.monotonic() - t0
    new = assert_complete(out)
    rng = random.Random(66)
    for seed in range(3, 8):  # new seeds: nothing cached, every stage runs
        proc = subprocess.Popen(base + ["--seed", str(seed)], env=env(), stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        time.sleep(rng.uniform(0.2, full))
        proc.kill()
        proc.wait()
        got = assert_complete(out)
        assert got["parameters"]["seed"] in (new["parameters"]["seed"], seed)
        new = got
        assert_cache_untorn(cache)
    assert old["parameters"]["seed"] == 1
    r = subprocess.run(base + ["--seed", "7"], env=env(), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and assert_complete(out)["parameters"]["seed"] == 7
    assert hidden_leftovers(tmp_path, "res") == []


# ----------------------------------------------------------------------------- disk full / read-only

def _selection():
    return pcsel.select(sphere_field(16), levels=3, epsilon=2, **FAST)


@pytest.mark.parametrize("where", ["selection.json", "ply", "zarr"])
def test_disk_full_while_writing_leaves_old_folder(tmp_path, monkeypatch, where):
    sel = _selection()
    out = tmp_path / "res"
    sel.save(out)
    before = (out / "selection.json").read_bytes()

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    import pcsel.io as pio
    import pcsel.selection as psel

    if where == "selection.json":
        monkeypatch.setattr(psel.json, "dump", full)
    elif where == "ply":
        monkeypatch.setattr(pio, "write_ply", full)
    else:
        monkeypatch.setattr(psel, "_write_ragged", full)
    with pytest.raises(pcsel.InputError) as err:
        sel.save(out, overwrite=True)
    msg = str(err.value)
    assert "\n" not in msg and "No space left on device" in msg and "old folder is unchanged" in msg
    assert (out / "selection.json").read_bytes() == before
    assert hidden_leftovers(tmp_path, "res") == []


def test_disk_full_for_real_on_a_tiny_tmpfs(tmp_path):
    mnt = tmp_path / "tiny"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=600k", "tmpfs", str(mnt)],
                      capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here (needs root)")
    try:
        vol = pcsel.datasets.distorted_sphere(24)
        small = pcsel.select(vol, levels=4, epsilon=1, coarse_points=32, dense_points=200, cache=None, jobs=1)
        small.save(mnt / "res")
        before = (mnt / "res" / "selection.json").read_bytes()
        big = pcsel.select(vol, levels=8, epsilon=1, coarse_points=32, dense_points=6000, cache=None, jobs=1)
        with pytest.raises(pcsel.InputError, match="No space left on device"):
            big.save(mnt / "res", overwrite=True)
        assert (mnt / "res" / "selection.json").read_bytes() == before
        assert os.listdir(mnt) == ["res"]
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)


def test_read_only_output_folder_is_a_clear_error(tmp_path, monkeypatch):
    sel = _selection()
    parent = tmp_path / "ro"
    parent.mkdir()
    real_mkdir = Path.mkdir

    def ro(self, *a, **k):  # root ignores chmod: simulate EROFS
        if self.parent == parent:
            raise OSError(errno.EROFS, "Read-only file system", str(self))
        return real_mkdir(self, *a, **k)

    monkeypatch.setattr(Path, "mkdir", ro)
    with pytest.raises(pcsel.InputError, match=r"ro/res: cannot write results \(Read-only file system\)"):
        sel.save(parent / "res")
    assert list(parent.iterdir()) == []
    with pytest.raises(pcsel.InputError, match="cannot create its parent folder"):
        sel.save(parent / "sub" / "res")


def test_cli_reports_write_failure_in_one_line(tmp_path, monkeypatch):
    import pcsel.selection as psel

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(psel, "_write_ragged", full)
    np.save(tmp_path / "v.npy", sphere_field(12))
    r = invoke_twice(runner, ["select", str(tmp_path / "v.npy"), "--epsilon", "2", "--levels", "2",
                              "-q", "--coarse-points", "32", "--dense-points", "64", "--jobs", "1",
                              "--out", str(tmp_path / "o")])
    assert r.exit_code == 1 and r.output.startswith("error:") and "No space left" in r.output
    assert "Traceback" not in r.output and not (tmp_path / "o").exists()


# ----------------------------------------------------------------------------- solver failures

def test_solver_iteration_limit_is_an_error_never_a_warning(tmp_path, monkeypatch):
    import ot

    real = ot.emd

    def capped(a, b, M, **kw):
        G, log = real(a, b, M, **kw)
        log["result_code"], log["warning"] = 3, "numItermax reached before optimality. Try to increase numItermax."
        return G, log

    monkeypatch.setattr(ot, "emd", capped)
    with pytest.raises(SolverError) as err:
        pcsel.select(sphere_field(14), levels=3, epsilon=2, **FAST)
    assert "\n" not in str(err.value) and "result code 3" in str(err.value)
    np.save(tmp_path / "v.npy", sphere_field(14))
    r = invoke_twice(runner, ["select", str(tmp_path / "v.npy"), "--epsilon", "2", "--levels", "3",
                              "-q", "--coarse-points", "32", "--dense-points", "64", "--jobs", "1",
                              "--out", str(tmp_path / "o")])
    assert r.exit_code == 1 and "error:" in r.output and "numItermax" in r.output
    assert "Traceback" not in r.output and not (tmp_path / "o").exists()


@pytest.fixture
def uncertified_sparse(monkeypatch):
    """The sparse solver's plans come back uncertified (its real plans, flag cleared)."""
    from dataclasses import replace

    from pcsel import _sparse_mcf

    if not _sparse_mcf.available():
        pytest.skip("POT without the sparse network simplex")
    real = _sparse_mcf.solve_sparse
    monkeypatch.setattr(_sparse_mcf, "solve_sparse", lambda *a, **k: replace(real(*a, **k), certified=False))
    return monkeypatch


def test_uncertified_sparse_plan_is_retried_dense_and_marked(uncertified_sparse):
    from pcsel import transport

    rng = np.random.default_rng(0)
    A, B = rng.random((300, 3)), rng.random((300, 3)) + 0.2
    with pytest.warns(transport.TransportWarning):
        plan = transport.transport_plan(A, B, method="sparse")
    exact = transport.transport_plan(A, B, method="dense")
    assert plan.method == "dense-fallback" and plan.certified
    assert plan.cost == pytest.approx(exact.cost, rel=1e-12)


def test_solver_fallback_during_a_run_is_reported_in_the_results(uncertified_sparse):
    from pcsel import transport

    monkeypatch = uncertified_sparse
    monkeypatch.setattr(transport, "AUTO_DENSE_MAX_SIDE", 0)  # every plan goes to the sparse solver
    with pytest.warns(transport.TransportWarning):
        sel = pcsel.select(sphere_field(16), isovalues=[3, 4, 5, 6], epsilon=3, **FAST)
    note = [n for n in sel.notes if "dense-fallback" in n]
    assert note and "re-solved exactly" in note[0]
    assert check_epsilon_guarantee_cheap(sel)
    monkeypatch.undo()
    clean = pcsel.select(sphere_field(16), isovalues=[3, 4, 5, 6], epsilon=3, **FAST)
    assert not any("dense-fallback" in n for n in clean.notes)
    assert clean.representatives == sel.representatives  # the fallback is exact


def check_epsilon_guarantee_cheap(sel) -> bool:
    eps = sel.parameters["epsilon_world"]
    return all(d <= eps for s in sel.segments for d in s.deviations)
