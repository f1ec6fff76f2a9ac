"""The stage cache: hits and misses per stage, invalidation, crash safety, concurrency.

Every test uses a ``tmp_path`` cache (never the repo's ``cache/``) and counts
computations (:class:`pcsel.cache.Reuse` and ``cache.COMPUTED``); none times.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

import pcsel
from pcsel import cache as pcache
from pcsel.cache import Cache, CacheWarning, Reuse, check_cache, parse_age, stage_key
from pcsel.datasets import gauss_blob
from pcsel.errors import ParameterError

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def blob() -> np.ndarray:
    """Three Gaussians: levels with one to three components, so level pairs have real tables."""
    return np.asarray(gauss_blob(24).data)


KW = dict(levels=8, coarse_points=48, dense_points=256, jobs=1)


def run(source, cache, **kw):
    reuse = Reuse()
    sel = pcsel.select(source, cache=cache, reuse=reuse, **{**KW, "epsilon": 1.0, **kw})
    return sel, reuse


def as_json(sel) -> str:
    return json.dumps(sel.to_dict(), sort_keys=True)


def assert_same(a, b) -> None:
    """Bit-identical selections: the JSON and every cloud array."""
    assert as_json(a) == as_json(b)
    assert a.coarse.keys() == b.coarse.keys() and a.dense.keys() == b.dense.keys()
    for n in a.coarse:
        assert np.array_equal(a.coarse[n], b.coarse[n]) and np.array_equal(a.dense[n], b.dense[n])
    for n in a.surfaces:
        assert np.array_equal(a.surfaces[n].vertices, b.surfaces[n].vertices)
        assert np.array_equal(a.surfaces[n].triangles, b.surfaces[n].triangles)


def test_cold_then_warm_reuses_every_stage_and_is_bit_identical(blob, tmp_path):
    plain = pcsel.select(blob, epsilon=1.0, **KW)
    cold, r1 = run(blob, tmp_path / "c")
    assert_same(plain, cold)
    assert r1.reused == {} or sum(r1.reused.values()) == 0
    assert r1.computed["levels"] == 8 and r1.computed["clouds"] == 16 and r1.computed["table"] == 7
    before = pcache.COMPUTED.copy()
    warm, r2 = run(blob, tmp_path / "c")
    assert_same(plain, warm)
    assert sum(r2.computed.values()) == 0
    assert r2.reused["levels"] == 8 and r2.reused["clouds"] == 16 and r2.reused["table"] == 7
    assert r2.reused["refinement"] == r1.computed["refinement"] >= 1
    assert pcache.COMPUTED == before  # nothing computed in this process either


def test_new_epsilon_reruns_only_refinement(blob, tmp_path):
    run(blob, tmp_path / "c", epsilon=1.0)
    sel, r = run(blob, tmp_path / "c", epsilon=0.4)
    for stage in ("levels", "clouds", "table"):
        assert r.computed[stage] == 0 and r.reused[stage] > 0, stage
    assert r.computed["refinement"] >= 1
    # windows seen before are not solved again: at least the first window of every long path keeps
    # its deviations (the surface deviation needs a window's plan only for what it has not seen)
    assert r.reused["surface-deviation"] >= 1
    assert r.computed["plan"] < r.total("surface-deviation")
    assert_same(sel, pcsel.select(blob, epsilon=0.4, **KW))


def test_new_epsilon_reuses_plans_with_the_samples_deviation(blob, tmp_path):
    run(blob, tmp_path / "c", epsilon=1.0, deviation="samples")
    sel, r = run(blob, tmp_path / "c", epsilon=0.4, deviation="samples")
    assert r.computed["refinement"] >= 1 and r.reused["plan"] >= 1 and r.reused["deviation"] >= 1
    assert r.total("motion") == 0
    assert_same(sel, pcsel.select(blob, epsilon=0.4, deviation="samples", **KW))


def test_coarse_density_does_not_rerun_marching_cubes(blob, tmp_path):
    run(blob, tmp_path / "c")
    sel, r = run(blob, tmp_path / "c", coarse_points=40)
    assert r.computed["levels"] == 0 and r.reused["levels"] == 8
    # dense clouds all reused; coarse clouds recomputed where a component's count changed (levels
    # whose components all sit at the 16-point floor keep their key, and their clouds)
    assert 1 <= r.computed["clouds"] <= 8 and r.reused["clouds"] == 16 - r.computed["clouds"]
    assert r.computed["table"] >= 1
    assert_same(sel, pcsel.select(blob, epsilon=1.0, **{**KW, "coarse_points": 40}))


def test_added_isovalues_compute_only_new_levels_and_pairs(blob, tmp_path):
    lo, hi = float(blob.min()), float(blob.max())
    base = [lo + (hi - lo) * f for f in (0.1, 0.2, 0.3, 0.4, 0.5)]
    more = sorted(base + [lo + (hi - lo) * f for f in (0.15, 0.25)])
    kw = {k: v for k, v in KW.items() if k != "levels"}
    first = pcsel.select(blob, epsilon=1.0, isovalues=base, cache=tmp_path / "c", **kw)
    r = Reuse()
    sel = pcsel.select(blob, epsilon=1.0, isovalues=more, cache=tmp_path / "c", reuse=r, **kw)
    assert r.computed["levels"] == 2 and r.reused["levels"] == 5
    # the largest component (lowest isovalue) is unchanged, so the density is too: old clouds reused
    assert first.components[0].area == sel.components[0].area
    assert r.computed["clouds"] == 4 and r.reused["clouds"] == 10
    # pairs (0.1, 0.15), (0.15, 0.2), (0.2, 0.25), (0.25, 0.3) are new; (0.3, 0.4), (0.4, 0.5) reused
    assert r.computed["table"] == 4 and r.reused["table"] == 2
    assert_same(sel, pcsel.select(blob, epsilon=1.0, isovalues=more, **kw))


def test_stage_version_and_parameters_invalidate(blob, tmp_path, monkeypatch):
    run(blob, tmp_path / "c")
    monkeypatch.setitem(pcache.STAGE_VERSIONS, "table", pcache.STAGE_VERSIONS["table"] + 1)
    _, r = run(blob, tmp_path / "c")
    assert r.computed["table"] == 7 and r.reused["levels"] == 8 and r.reused["clouds"] == 16
    _, r = run(blob, tmp_path / "c", seed=3)  # the seed changes the clouds, not the surfaces
    assert r.reused["levels"] == 8 and r.computed["clouds"] == 16
    _, r = run(blob, tmp_path / "c", min_area=2.0)  # min_area is a parameter of the level stage
    assert r.computed["levels"] == 8


def test_key_is_content_based(blob, tmp_path):
    run(blob, tmp_path / "c")
    _, r = run(blob.copy(), tmp_path / "c")  # another array object, same content
    assert r.computed["levels"] == 0
    changed = blob.copy()
    changed[0, 0, 0] += 1e-3
    _, r = run(changed, tmp_path / "c")
    assert r.computed["levels"] == 8
    _, r = run(blob, tmp_path / "c", spacing=(1.0, 1.0, 2.0))
    assert r.computed["levels"] == 8


def test_in_memory_levels_and_files_are_cached(tmp_path, blob):
    rng = np.random.default_rng(0)
    levels = [rng.normal(size=(60, 3)) + [i * 0.1, 0, 0] for i in range(5)]
    a, r1 = run(levels, tmp_path / "c", levels=None, epsilon=0.5)
    b, r2 = run(levels, tmp_path / "c", levels=None, epsilon=0.5)
    assert r1.computed["levels"] == 5 and r2.reused["levels"] == 5
    assert_same(a, b)
    path = tmp_path / "vol.npy"
    np.save(path, blob)
    c, r3 = run(str(path), tmp_path / "c")
    d, r4 = run(str(path), tmp_path / "c")
    assert r3.computed["levels"] == 8 and r4.reused["levels"] == 8
    assert_same(c, d)


def _entries(root: Path, stage: str) -> list[Path]:
    return sorted((root / stage).glob("*/*.json"))


@pytest.mark.parametrize("damage", ["truncate-array", "flip-array", "garbage-manifest", "missing-array"])
def test_damaged_entry_is_dropped_and_recomputed_with_a_warning(blob, tmp_path, damage):
    root = tmp_path / "c"
    ref, _ = run(blob, root)
    manifest = _entries(root, "levels")[0]
    chunks = sorted(p for p in manifest.with_suffix(".zarr").rglob("*") if p.is_file() and p.name != "zarr.json")
    if damage == "truncate-array":
        target = max(chunks, key=lambda p: p.stat().st_size)
        target.write_bytes(target.read_bytes()[: target.stat().st_size // 2])
    elif damage == "flip-array":
        target = max(chunks, key=lambda p: p.stat().st_size)
        raw = bytearray(target.read_bytes())
        raw[len(raw) // 2] ^= 0xFF
        target.write_bytes(bytes(raw))
    elif damage == "garbage-manifest":
        manifest.write_bytes(manifest.read_bytes()[:20])
    else:
        import shutil

        shutil.rmtree(manifest.with_suffix(".zarr"))
    with pytest.warns(CacheWarning, match="damaged levels entry"):
        sel, r = run(blob, root)
    assert r.computed["levels"] == 1 and r.reused["levels"] == 7
    assert_same(ref, sel)
    with warnings_as_errors():
        again, r = run(blob, root)  # repaired: no warning, all reused
    assert r.computed["levels"] == 0
    assert_same(ref, again)


class warnings_as_errors:
    def __enter__(self):
        import warnings

        self._ctx = warnings.catch_warnings()
        self._ctx.__enter__()
        warnings.simplefilter("error", CacheWarning)

    def __exit__(self, *exc):
        return self._ctx.__exit__(*exc)


def test_unpublished_leftovers_are_ignored(blob, tmp_path):
    """A writer killed after its arrays but before its manifest leaves a miss, not a wrong hit."""
    root = tmp_path / "c"
    ref, _ = run(blob, root)
    for m in _entries(root, "clouds")[:3]:
        m.unlink()
    (root / ".tmp" / "junk.zarr").mkdir(parents=True)
    sel, r = run(blob, root)
    assert r.computed["clouds"] == 3
    assert_same(ref, sel)


def test_cache_api(tmp_path, monkeypatch):
    assert check_cache(None) is None and check_cache(False) is None
    monkeypatch.setenv("PCSEL_CACHE", str(tmp_path / "env"))
    assert check_cache(True).location == str(tmp_path / "env")
    c = check_cache(tmp_path / "x")
    assert check_cache(c) is c
    with pytest.raises(ParameterError, match="'cache' parameter of select"):
        check_cache(3)
    k = stage_key("plan", a="x", b="y", measure="uniform", seed=0)
    assert k == stage_key("plan", b="y", a="x", measure="uniform", seed=0)
    assert k != stage_key("plan", a="y", b="x", measure="uniform", seed=0)
    assert c.load("plan", k) is None
    c.store("plan", k, arrays={"rows": np.arange(5), "empty": np.zeros((0, 3))}, values={"cost": 0.1})
    e = c.load("plan", k)
    assert e.values["cost"] == 0.1 and np.array_equal(e.arrays["rows"], np.arange(5))
    assert e.arrays["empty"].shape == (0, 3)
    c.store("plan", k, arrays={"rows": np.arange(5), "empty": np.zeros((0, 3))}, values={"cost": 0.1})
    info = c.info()
    assert info["entries"]["plan"] == 1 and info["total_bytes"] > 0
    assert c.clear(older_than=3600) == 0
    assert c.clear() == 1 and c.load("plan", k) is None
    assert parse_age("7d") == 7 * 86400 and parse_age("90") == 90 and parse_age("1.5h") == 5400
    with pytest.raises(ParameterError, match="older_than"):
        parse_age("soon")


def test_fsspec_url_cache(blob, tmp_path):
    pytest.importorskip("fsspec")
    url = (tmp_path / "remote").as_uri()  # file:///...: goes through fsspec, manifest written last
    a, r1 = run(blob, url)
    b, r2 = run(blob, url)
    assert r1.computed["levels"] == 8 and r2.reused["levels"] == 8 and sum(r2.computed.values()) == 0
    assert_same(a, b)
    assert Cache(url).info()["entries"]["levels"] == 8


def test_jobs_and_scheduler_validation(blob):
    with pytest.raises(ParameterError, match="'jobs' parameter of select must be an integer >= 1"):
        pcsel.select(blob, epsilon=1.0, levels=3, jobs=0)
    with pytest.raises(ParameterError, match="'scheduler' parameter"):
        pcsel.select(blob, epsilon=1.0, levels=3, scheduler="localhost")


# ----------------------------------------------------------------------------- processes

SCRIPT = textwrap.dedent("""
    import json, sys
    import numpy as np
    import pcsel
    from pcsel.datasets import gauss_blob
    vol = np.asarray(gauss_blob(28).data)
    sel = pcsel.select(vol, epsilon=0.5, levels=int(sys.argv[2]), coarse_points=48, dense_points=512,
                       jobs=1, cache=sys.argv[1])
    print(json.dumps(sel.to_dict(), sort_keys=True))
""")


def _script(tmp_path) -> Path:
    p = tmp_path / "run_select.py"
    p.write_text(SCRIPT)
    return p


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _reference(levels: int) -> str:
    vol = np.asarray(gauss_blob(28).data)
    sel = pcsel.select(vol, epsilon=0.5, levels=levels, coarse_points=48, dense_points=512, jobs=1)
    return json.dumps(sel.to_dict(), sort_keys=True) + "\n"


def test_sigkill_and_resume(tmp_path):
    """A run killed by SIGKILL mid-way, started again, gives the uninterrupted result and reuses work."""
    script, root = _script(tmp_path), tmp_path / "c"
    proc = subprocess.Popen([sys.executable, str(script), str(root), "14"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=_env())
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and proc.poll() is None:
            if _entries(root, "clouds"):  # levels done, sampling under way
                break
            time.sleep(0.005)
        assert proc.poll() is None, "the run finished before it could be killed"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    done = {s: len(_entries(root, s)) for s in ("levels", "clouds", "table", "refinement")}
    assert done["levels"] == 14 and done["clouds"] >= 1 and done["refinement"] == 0
    resumed = subprocess.run([sys.executable, str(script), str(root), "14"], capture_output=True, text=True,
                             env=_env(), timeout=300, check=True).stdout
    assert resumed == _reference(14)
    _, r = run(np.asarray(gauss_blob(28).data), root, epsilon=0.5, levels=14, dense_points=512)
    assert sum(r.computed.values()) == 0  # the resumed run finished the cache


def test_concurrent_runs_share_one_cache(tmp_path):
    script, root = _script(tmp_path), tmp_path / "c"
    procs = [subprocess.Popen([sys.executable, str(script), str(root), "10"], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, env=_env()) for _ in range(2)]
    outs = []
    try:
        for p in procs:
            o, e = p.communicate(timeout=300)
            assert p.returncode == 0, e
            outs.append(o)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    ref = _reference(10)
    assert outs[0] == ref and outs[1] == ref


# ----------------------------------------------------------------------------- CLI

def test_cli_cache_options_and_commands(tmp_path, blob):
    from typer.testing import CliRunner

    from pcsel.cli import app

    from .conftest import invoke_twice

    runner = CliRunner()
    np.save(tmp_path / "blob.npy", blob)
    root = tmp_path / "c"
    args = ["select", str(tmp_path / "blob.npy"), "--epsilon", "1", "--levels", "6", "--coarse-points", "48",
            "--dense-points", "256", "--jobs", "1", "-q", "--overwrite", "--cache", str(root)]
    r = invoke_twice(runner, args + ["--out", str(tmp_path / "r1")])  # cold, then warm from root
    assert r.exit_code == 0, r.output
    assert f"cache {root}: reused levels 0/6" in r.cold.output
    assert f"cache {root}: reused levels 6/6, clouds 12/12, table 5/5" in r.output
    r = invoke_twice(runner, args + ["--out", str(tmp_path / "r2"), "--epsilon", "0.5"])
    assert r.exit_code == 0, r.output
    assert "reused levels 6/6, clouds 12/12, table 5/5" in r.cold.output
    assert "reused levels 6/6, clouds 12/12, table 5/5" in r.output
    r = runner.invoke(app, ["cache", "info", "--cache", str(root)])
    assert r.exit_code == 0 and "levels" in r.output and " 6 entries" in r.output
    r = runner.invoke(app, args[:-2] + ["--no-cache", "--out", str(tmp_path / "r3")])
    assert r.exit_code == 0 and "cache: off" in r.output
    r = invoke_twice(runner, args + ["--jobs", "0", "--out", str(tmp_path / "r4")])
    assert r.exit_code == 1 and "'jobs' parameter of select must be an integer >= 1" in r.output
    r = runner.invoke(app, ["cache", "clear", "--cache", str(root), "--older-than", "1h"])
    assert r.exit_code == 0 and "removed 0 entries" in r.output
    r = runner.invoke(app, ["cache", "clear", "--cache", str(root), "--older-than", "soon"])
    assert r.exit_code == 1 and "older_than" in r.output
    r = runner.invoke(app, ["cache", "clear", "--cache", str(root)])
    assert r.exit_code == 0 and "removed" in r.output
    assert Cache(str(root)).info()["total_bytes"] == 0


def test_default_location_follows_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("PCSEL_CACHE", str(tmp_path / "env-cache"))
    assert pcache.default_location() == str(tmp_path / "env-cache")
    monkeypatch.delenv("PCSEL_CACHE")
    assert pcache.default_location() == "cache"


@pytest.mark.skipif(os.geteuid() == 0 if hasattr(os, "geteuid") else True, reason="root ignores permissions")
def test_read_only_cache_warns_and_still_selects(blob, tmp_path):
    root = tmp_path / "ro"
    root.mkdir()
    root.chmod(0o500)
    try:
        with pytest.warns(CacheWarning, match="could not write"):
            sel, _ = run(blob, root)
    finally:
        root.chmod(0o700)
    assert as_json(sel) == as_json(pcsel.select(blob, epsilon=1.0, **KW))


def test_unwritable_cache_warns_and_still_selects(blob, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.warns(CacheWarning, match="could not write"):
        sel, _ = run(blob, blocker / "c")  # a cache "folder" below a file cannot be created
    assert as_json(sel) == as_json(pcsel.select(blob, epsilon=1.0, **KW))


@pytest.mark.parametrize("method", ["pcsel", "contour-tree", "similarity-map"])
def test_baselines_are_cached_and_identical(blob, tmp_path, method):
    plain = pcsel.select(blob, epsilon=1.0, method=method, **KW)
    a, r1 = run(blob, tmp_path / "c", method=method)
    b, r2 = run(blob, tmp_path / "c", method=method)
    assert r1.computed["baselines"] == 1 and r2.reused["baselines"] == 1
    assert_same(plain, a)
    assert_same(plain, b)
    assert b.baselines == plain.baselines and b.representatives == plain.representatives


def test_notes_of_file_levels_survive_cache_and_processes(tmp_path):
    """A level's notes (NaN points dropped from a file) are kept with its entry and come back."""
    rng = np.random.default_rng(0)
    pts = rng.random((40, 3))
    bad = pts.copy()
    bad[[3, 7]] = np.nan
    folder = tmp_path / "clouds"
    folder.mkdir()
    np.savetxt(folder / "a.xyz", pts)
    np.savetxt(folder / "b.xyz", bad)
    kw = dict(epsilon=5, coarse_points=32, dense_points=128)
    plain = pcsel.select(folder, jobs=1, **kw)
    assert any("b.xyz" in n for n in plain.notes)
    cold = pcsel.select(folder, jobs=1, cache=tmp_path / "c", **kw)
    warm = pcsel.select(folder, jobs=1, cache=tmp_path / "c", **kw)
    two = pcsel.select(folder, jobs=2, **kw)
    assert plain.notes == cold.notes == warm.notes == two.notes


def test_cached_sparse_plan_keeps_its_certificate(tmp_path):
    """A plan read back from the cache carries the solver, the certificate and the gap bound."""
    from pcsel.stages import plan_decode as _plan_decode, plan_encode as _plan_encode
    from pcsel.transport import transport_plan

    rng = np.random.default_rng(3)
    A = rng.normal(size=(1500, 3))
    B = rng.normal(size=(1400, 3)) + 0.2
    plan = transport_plan(A, B, method="sparse")
    assert plan.method == "sparse" and plan.gap > 0.0
    cache = check_cache(str(tmp_path / "c"))
    arrays, values = _plan_encode(plan)
    cache.store("plan", "k", arrays=arrays, values=values)
    back = _plan_decode(cache.load("plan", "k"))
    assert (back.method, back.certified, back.gap, back.cost) == (plan.method, True, plan.gap, plan.cost)
    assert np.array_equal(back.rows, plan.rows) and np.array_equal(back.mass, plan.mass)
