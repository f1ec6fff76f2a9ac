"""Nothing lost, nothing deleted, nothing silently wrong: the command line, the run and its outputs (issue 14).

- F17: ``--cache '::::'`` (and a URL without fsspec) is one line naming ``--cache``; a ``::`` in an
  output or cache folder's path never makes zarr read it as an fsspec URL (which deleted a sibling);
- F18: ``view --screenshot`` with an unknown or no extension, or an existing folder: one line
  naming ``--screenshot``, checked before anything is rendered;
- F20: SIGTERM stops a run like Ctrl-C (exit 143), and the joblib workers of a run die with it,
  also when the run is killed by SIGKILL;
- F21: ``--overwrite`` through a symbolic link writes into the link's target; the link stays;
- F25: ``figure --out FOLDER`` writes ``FOLDER/figure.png`` and says so;
- F26: a bad parameter is reported as itself, also when the output folder exists;
- a ``progress`` callback that raises stops the run with a ParameterError naming the stage.

CLI cases run ``pcsel.cli.app`` in-process with the default cache on ($PCSEL_CACHE, pointed at a
copy of this module's cache), signals a ``pcsel`` subprocess. One small run (``gauss-blob``,
8 levels) is made once per module and copied per test.
"""

from __future__ import annotations

import importlib
import json
import os
import shutil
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
from pcsel.cli import app
from pcsel.errors import ParameterError

DATA = ["gauss-blob", "--levels", "8", "--dense-points", "512", "--coarse-points", "64", "--jobs", "1", "-q"]
API = dict(levels=8, dense_points=512, coarse_points=64, jobs=1)
EPS_A, EPS_B = "1.5", "5"
ROOT = Path(__file__).resolve().parents[1]
PCSEL = ROOT / ".venv" / "bin" / "pcsel"

runner = CliRunner()


def invoke(args, cache: Path | None = None, **kw):
    """``pcsel ARGS`` in-process; ``cache``: the default cache location ($PCSEL_CACHE) for this run."""
    env = {"PCSEL_CACHE": str(cache)} if cache is not None else None
    r = runner.invoke(app, [str(a) for a in args], env=env, **kw)
    if r.exception is not None and not isinstance(r.exception, SystemExit):
        import traceback

        raise AssertionError("pcsel " + " ".join(map(str, args)) + " raised:\n"
                             + "".join(traceback.format_exception(*r.exc_info))[-3000:])
    return r


def one_error_line(r, *names: str) -> str:
    """Exit code 1 and exactly one output line, ``error: ...`` naming every one of ``names``."""
    out = r.output.strip()
    assert r.exit_code == 1, r.output
    assert "\n" not in out and out.startswith("error:") and "Traceback" not in out, out
    for name in names:
        assert name in out, (name, out)
    return out


def doc(folder: Path) -> dict:
    return json.loads((folder / "selection.json").read_text(encoding="utf-8"))


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """S at EPS_A, run cold once: its cache (``cache``) and results folder (``res``)."""
    root = tmp_path_factory.mktemp("hostile-cli")
    r = invoke(["select", *DATA, "--epsilon", EPS_A, "--out", root / "res"], cache=root / "cache")
    assert r.exit_code == 0, r.output
    return root


@pytest.fixture
def S(base, tmp_path) -> Path:
    """A copy of S's results folder."""
    shutil.copytree(base / "res", tmp_path / "S")
    return tmp_path / "S"


@pytest.fixture
def cache(base, tmp_path) -> Path:
    """A copy of S's cache (runs on it are warm)."""
    shutil.copytree(base / "cache", tmp_path / "cache")
    return tmp_path / "cache"


def hidden(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


# ----------------------------------------------------------------------------- F17: --cache

@pytest.mark.parametrize("fsspec", ["installed", "missing"])
def test_f17_cache_double_colon_or_url_without_fsspec_is_one_line(tmp_path, monkeypatch, S, fsspec):
    """`--cache '::::'` (fsspec installed or not), a chained URL, and a URL without fsspec: one line
    naming --cache, before the output folder is looked at; nothing is created or deleted."""
    if fsspec == "missing":
        monkeypatch.setitem(sys.modules, "fsspec", None)  # import fsspec raises ImportError
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    urls = ["::::", "simplecache::s3://bucket/pcsel"] + (["s3://bucket/pcsel"] if fsspec == "missing" else [])
    for url in urls:
        r = invoke(["select", *DATA, "--epsilon", "1", "--cache", url, "--out", "res"])
        one_error_line(r, "--cache", url)
        r = invoke(["select", *DATA, "--epsilon", "1", "--cache", url, "--out", S])  # S exists: not "exists"
        assert "exists" not in one_error_line(r, "--cache")
        one_error_line(invoke(["cache", "info", "--cache", url]), "--cache")
        one_error_line(invoke(["report", S, "--cache", url, "-q"]), "--cache")
    assert os.listdir(work) == []
    if fsspec == "missing":
        assert "fsspec" in one_error_line(invoke(["cache", "info", "--cache", "s3://bucket/pcsel"]), "--cache")


def test_double_colon_in_output_and_cache_paths_deletes_nothing(S, cache, tmp_path, monkeypatch):
    """zarr reads a path string with '::' as a chained fsspec URL: saving to `x::y` used to open
    `.x` with mode "w" -- deleting that folder -- and a cache under `a::b/` its parent `a`. The
    results and the cache now go exactly where named, and the neighbours are untouched."""
    for name in (".x", "x", "a"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "keep.txt").write_text("mine")
    r = invoke(["select", *DATA, "--epsilon", EPS_A, "--out", tmp_path / "x::y"], cache=cache)
    assert r.exit_code == 0, r.output
    assert doc(tmp_path / "x::y") == doc(S) and pcsel.Selection.load(tmp_path / "x::y").dense
    from pcsel.cache import Cache

    (tmp_path / "a::b").mkdir()
    monkeypatch.chdir(tmp_path / "a::b")  # a cache given as "cache" whose absolute path holds '::'
    c = Cache("cache")
    c.store("plan", "0" * 40, arrays={"p": np.arange(6.0)}, values={"n": 1})
    assert np.array_equal(c.load("plan", "0" * 40).arrays["p"], np.arange(6.0))
    for name in (".x", "x", "a"):
        assert (tmp_path / name / "keep.txt").read_text() == "mine", name


# ----------------------------------------------------------------------------- F18: --screenshot

class _NoRender:
    def __init__(self, *a, **k):
        raise AssertionError("rendered before the screenshot name was checked")


def test_f18_screenshot_name_is_checked_before_rendering(S, tmp_path, monkeypatch):
    """`view S --screenshot s7.txt`, a name without extension, an existing folder: one line naming
    --screenshot with the accepted extensions, before anything is rendered or written."""
    pview = importlib.import_module("pcsel.viz.view")  # pcsel.viz.view is also the function

    monkeypatch.setattr(pview, "get_renderer", _NoRender)
    (tmp_path / "shots").mkdir()
    (tmp_path / "afile").write_text("x")
    for shot in ("s7.txt", "s7", "shots", "afile/s.png"):
        r = invoke(["view", S, "--screenshot", tmp_path / shot])
        one_error_line(r, "--screenshot", ".png", ".jpg")
    assert sorted(os.listdir(tmp_path)) == ["S", "afile", "shots"] and os.listdir(tmp_path / "shots") == []
    with pytest.raises(ParameterError, match="'screenshot' parameter of view"):
        pcsel.viz.view(pcsel.Selection.load(S), screenshot=tmp_path / "s7.txt")


# ----------------------------------------------------------------------------- F25: figure --out

class _WhiteRenderer:
    """Stands in for Open3D's renderer: these tests are about where files go, not what they show."""

    def __init__(self, width, height=None):
        self.width, self.height = int(width), int(height or width)

    def render(self, shapes, **kw):
        return np.full((self.height, self.width, 3), 255, np.uint8)


@pytest.fixture
def fake_renders(monkeypatch):
    for name in ("render", "figure", "view"):  # pcsel.viz.view and .figure are also functions' names
        monkeypatch.setattr(importlib.import_module(f"pcsel.viz.{name}"), "get_renderer", _WhiteRenderer)


def test_f25_figure_out_existing_folder_writes_figure_png_inside(S, tmp_path, fake_renders):
    """`pcsel figure S --out existingdir` writes existingdir/figure.png and reports that path (it
    wrote existingdir.png and reported existingdir); a name without extension is one line."""
    figs = tmp_path / "figs"
    figs.mkdir()
    r = invoke(["figure", S, "--out", figs, "-q", "--dpi", "20"])
    assert r.exit_code == 0, r.output
    assert os.listdir(figs) == ["figure.png"] and not (tmp_path / "figs.png").exists()
    assert f"figure written to {figs / 'figure.png'}" in " ".join(r.output.split())
    r = invoke(["figure", S, "--out", tmp_path / "fig", "-q"])
    one_error_line(r, "--out", ".png", ".pdf", ".svg")
    assert not (tmp_path / "fig").exists() and not (tmp_path / "fig.png").exists()
    one_error_line(invoke(["figure", S, "--out", tmp_path / "f.png", "--dpi", "0", "-q"]), "--dpi")
    # the API writes (and returns) the same file: write_figure goes through figure_path first
    from pcsel.viz.figure import figure_path

    assert figure_path(figs) == figs / "figure.png"
    with pytest.raises(ParameterError, match="'path' parameter of write_figure"):
        pcsel.viz.write_figure(pcsel.Selection.load(S), tmp_path / "fig")


# ----------------------------------------------------------------------------- F26: parameters first

@pytest.mark.parametrize("bad, name", [
    (["--epsilon", "-1"], "'epsilon'"),
    (["--epsilon", "1", "--sampling", "random"], "'sampling'"),
    (["--epsilon", "1", "--isovalues", "0.2,0.2"], "'isovalues'"),
    (["--epsilon", "1", "--isovalues", "0.2,0.3", "--levels", "4"], "'isovalues'"),
    (["--epsilon", "1", "--range", "0.9,0.1"], "'value_range'"),
    (["--epsilon", "1", "--max-memory", "lots"], "--max-memory"),
    (["--epsilon", "1", "--spacing", "1,0,1"], "--spacing"),
    (["--epsilon", "1", "--dense-points", "0"], "'dense_points'"),
    (["--epsilon", "1", "--scheduler", "localhost"], "'scheduler'"),
])
def test_f26_bad_parameter_with_existing_out_is_reported_as_itself(S, bad, name):
    """With an existing --out, a bad parameter used to be reported as "output folder exists"."""
    before = doc(S)
    args = [a for a in DATA if a not in ("--levels", "8")] if "--isovalues" in bad else DATA
    out = one_error_line(invoke(["select", *args, *bad, "--out", S]), name)
    assert "exists" not in out
    assert doc(S) == before


def test_f26_every_command_with_out_checks_its_parameters_first(S, tmp_path):
    a_file = tmp_path / "a-file"
    a_file.write_text("x")
    assert "exists" not in one_error_line(invoke(["demo", "--epsilon", "0", "--out", S]), "'epsilon'")
    one_error_line(invoke(["demo", "--epsilon", "1", "--jobs", "0", "--out", S]), "'jobs'")
    one_error_line(invoke(["sweep", "gauss-blob", "--epsilon", "0:1:0", "--out", a_file]), "'epsilon'")
    one_error_line(invoke(["sweep", "gauss-blob", "--epsilon", "1", "--dense-points", "0", "--out", S]),
                   "'dense_points'")
    one_error_line(invoke(["sweep", S, "--epsilon", "1,2", "--out", a_file, "-q"]), "a-file", "not a folder")
    one_error_line(invoke(["report", S, "--size", "2", "--out", tmp_path / "r.html"]), "--size")
    one_error_line(invoke(["report", S, "--detail-size", "0"]), "--detail-size")
    one_error_line(invoke(["view", S, "--width", "0", "--screenshot", tmp_path / "v.png"]), "--width")
    assert a_file.read_text() == "x" and not (tmp_path / "r.html").exists() and not (S / "report.html").exists()


# ----------------------------------------------------------------------------- F21: symlinked --out

def test_f21_overwrite_through_a_symlinked_out_writes_the_target(S, cache, tmp_path):
    """`--overwrite` on a symlinked --out replaced the link by a folder and left `.linkout.tmp-*`
    behind: the results now go into the link's target, the link stays, nothing is left over."""
    link = tmp_path / "linkout"
    link.symlink_to("S")  # relative, as `ln -s S linkout` makes it
    r = invoke(["select", *DATA, "--epsilon", EPS_B, "--out", link], cache=cache)
    assert "exists" in one_error_line(r, "linkout")
    r = invoke(["select", *DATA, "--epsilon", EPS_B, "--out", link, "--overwrite"], cache=cache)
    assert r.exit_code == 0, r.output
    assert link.is_symlink() and os.readlink(link) == "S"
    assert doc(S)["parameters"]["epsilon"] == float(EPS_B) and pcsel.Selection.load(link).dense
    assert hidden(tmp_path) == [] and sorted(os.listdir(tmp_path)) == ["S", "cache", "linkout"]
    # a dangling link: the results are written where it points
    dangling = tmp_path / "dangling"
    dangling.symlink_to(tmp_path / "new" / "res")
    r = invoke(["select", *DATA, "--epsilon", EPS_B, "--out", dangling], cache=cache)
    assert r.exit_code == 0, r.output
    assert dangling.is_symlink() and doc(tmp_path / "new" / "res") == doc(S)
    assert hidden(tmp_path) == [] and hidden(tmp_path / "new") == []


# ----------------------------------------------------------------------------- progress callback

def test_progress_callback_that_raises_names_the_stage_and_leaves_the_cache_intact(cache, tmp_path):
    """A progress callback raising ValueError('x') in the middle of the refinement (one path done):
    ParameterError naming the stage, chained from the ValueError; the cache holds no torn entry and
    the next run gives the result of a run that was never stopped."""
    from pcsel.cache import Cache, CacheWarning

    calls = []

    def bad(stage, done, total):
        calls.append((stage, done, total))
        if stage == "refinement" and done >= 1:
            raise ValueError("x")

    clean = tmp_path / "clean"
    shutil.copytree(cache, clean)
    with pytest.raises(ParameterError) as err:
        pcsel.select("gauss-blob", epsilon=float(EPS_B), cache=str(cache), progress=bad, **API)
    msg = str(err.value)
    assert "progress" in msg and "ValueError('x')" in msg and "'refinement'" in msg and "\n" not in msg
    assert isinstance(err.value.__cause__, ValueError)
    with warnings.catch_warnings():
        warnings.simplefilter("error", CacheWarning)  # every entry published complete
        c = Cache(str(cache))
        assert all(c.load(stage, key) is not None for stage, key, _, _ in list(c.entries()))
        again = pcsel.select("gauss-blob", epsilon=float(EPS_B), cache=str(cache), **API)
    ref = pcsel.select("gauss-blob", epsilon=float(EPS_B), cache=str(clean), **API)
    assert again.to_dict() == ref.to_dict()
    with pytest.raises(ParameterError, match="'progress' parameter of select must be a callable"):
        pcsel.select("gauss-blob", epsilon=1.0, progress=5, **API)


# ----------------------------------------------------------------------------- F20: SIGTERM, SIGKILL

def _children(pid: int) -> list[int]:
    """Processes whose parent is ``pid`` (from /proc)."""
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                stat = Path(f"/proc/{d}/stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(d))
    return out


def _running(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except OSError:
        return False


def _workers(pid: int) -> list[int]:
    return [c for c in _children(pid) if b"loky" in Path(f"/proc/{c}/cmdline").read_bytes()]


@pytest.mark.skipif(not Path("/proc/self/stat").exists() or not PCSEL.exists(), reason="needs Linux /proc")
def test_f20_sigterm_and_sigkill_leave_no_worker_running(tmp_path):
    """`pcsel select --jobs 2`, stopped once by SIGTERM and once by SIGKILL while its workers run
    (both runs at once, to keep the test short): SIGTERM is reported like Ctrl-C (exit 143, the
    output untouched), and in both cases no process the run started survives it by more than a
    few seconds (they held ~0.9 GB each and ran on forever)."""
    runs = {}
    t0 = time.monotonic()
    for sig in (signal.SIGTERM, signal.SIGKILL):
        out = tmp_path / f"res-{sig.name}"
        args = [str(PCSEL), "select", *DATA[:-3], "--jobs", "2", "-q", "--epsilon", "1", "--cache",
                str(tmp_path / f"cache-{sig.name}"), "--out", str(out)]
        err = open(tmp_path / f"{sig.name}.err", "w")
        runs[sig] = (subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=err, cwd=tmp_path), out, err)
    deadline = time.monotonic() + 90
    kids: dict = {}
    pending = dict(runs)
    while pending and time.monotonic() < deadline:
        for sig, (proc, out, err) in list(pending.items()):
            assert proc.poll() is None, (tmp_path / f"{sig.name}.err").read_text()
            if len(_workers(proc.pid)) >= 2:  # the workers run: send the signal
                kids[sig] = _children(proc.pid)
                proc.send_signal(sig)
                del pending[sig]
        time.sleep(0.05)
    assert not pending, "the workers never started"
    sent = time.monotonic()
    for sig, (proc, out, err) in runs.items():
        proc.wait(timeout=30)
        err.close()
        print(f"{sig.name}: workers after {sent - t0:.2f} s, exit {time.monotonic() - sent:.2f} s after the signal")
    term = (tmp_path / "SIGTERM.err").read_text()
    assert runs[signal.SIGTERM][0].returncode == 143, term
    assert term.startswith("terminated:") and "left as it was" in term and "resumes" in term, term
    assert "Traceback" not in term and not runs[signal.SIGTERM][1].exists()
    assert runs[signal.SIGKILL][0].returncode == -signal.SIGKILL
    left = [k for ks in kids.values() for k in ks]
    while left and time.monotonic() - sent < 10:
        time.sleep(0.1)
        left = [k for k in left if _running(k)]
    assert not left, f"still running {time.monotonic() - sent:.1f} s after the signal: {left}"
    print(f"all workers gone {time.monotonic() - sent:.2f} s after the signals")
    assert hidden(tmp_path) == []
