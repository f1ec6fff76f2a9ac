"""Shared fixtures: small analytic volumes with known answers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def sphere_field(n: int = 32, center=None) -> np.ndarray:
    """Distance from the box centre, in cells: isosurface r is a sphere of radius r."""
    c = (n - 1) / 2.0 if center is None else center
    ax = np.arange(n, dtype=np.float64) - c
    x, y, z = np.meshgrid(ax, ax, ax, indexing="ij")
    return np.sqrt(x * x + y * y + z * z).astype(np.float32)


@pytest.fixture
def sphere_volume() -> np.ndarray:
    return sphere_field(32)


@pytest.fixture
def small_params() -> dict:
    """Sampling small enough for second-long end-to-end runs."""
    return dict(coarse_points=64, dense_points=512)


@pytest.fixture
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"{SHARED_DATA} not present")
    return SHARED_DATA


@pytest.fixture(autouse=True, scope="session")
def _no_repo_cache(tmp_path_factory):
    """CLI runs default to ./cache: point $PCSEL_CACHE at a temporary folder, never the repo's cache/."""
    import os

    old = os.environ.get("PCSEL_CACHE")
    os.environ["PCSEL_CACHE"] = str(tmp_path_factory.mktemp("pcsel-cache"))
    yield
    if old is None:
        os.environ.pop("PCSEL_CACHE", None)
    else:
        os.environ["PCSEL_CACHE"] = old


# ----------------------------------------------------------------------------- the README's commands, in the background

def _is_readme(item) -> bool:
    return item.path.name == "test_readme.py"


def pytest_collection_modifyitems(config, items):
    """tests/test_readme.py last: its commands run in the background while the other tests run
    (see :func:`_readme_in_background`), so by then most of them are done."""
    items[:] = [it for it in items if not _is_readme(it)] + [it for it in items if _is_readme(it)]


@pytest.fixture(autouse=True, scope="session")
def _readme_in_background(request, _no_repo_cache, tmp_path_factory):
    """Start the README's commands (tests/test_readme.py) when the session starts, one at a time
    next to the other tests: they are subprocesses in folders of their own, so they and the other
    tests share nothing but the session's stage cache (content-keyed, safe for concurrent runs).
    Their tests, run last, collect the outcomes."""
    wanted = [it.callspec.params["cmd"] for it in request.session.items
              if _is_readme(it) and hasattr(it, "callspec") and "cmd" in it.callspec.params]
    if not wanted:
        yield
        return
    from . import test_readme

    test_readme.start(tmp_path_factory, wanted)
    yield
    test_readme.stop()


# ----------------------------------------------------------------------------- CLI runs with the cache on

#: selection.json fields that may differ between a cold and a warm run: none (checked: a warm run's
#: selection.json is byte-for-byte the cold one's, notes included).
VOLATILE_SELECTION_FIELDS: tuple[str, ...] = ()

#: result files compared between the cold and the warm run, where a command writes them
_COMPARED_FILES = ("selection.json", "sweep.csv", "sweep.md")

#: output folders of commands run without --out
_DEFAULT_OUT = {"select": "pcsel-results", "demo": "pcsel-demo", "sweep": "pcsel-sweep"}


def _out_folder(args) -> "Path | None":
    args = [str(a) for a in args]
    for i, a in enumerate(args):
        if a == "--out" and i + 1 < len(args):
            return Path(args[i + 1])
        if a.startswith("--out="):
            return Path(a.split("=", 1)[1])
    command = next((a for a in args if not a.startswith("-")), None)
    return Path(_DEFAULT_OUT[command]) if command in _DEFAULT_OUT else None


def _comparable_lines(output: str) -> list[str]:
    """Output lines without the ones that differ between a cold and a warm run by design: the cache
    line (``cache DIR: reused levels 0/6, ...``) and progress bars (their elapsed time)."""
    import re

    keep = []
    for line in output.splitlines():
        if re.match(r"^cache \S.*: reused", line) or "━" in line:
            continue
        keep.append(line.rstrip())
    return keep


def _selection_doc(folder: Path) -> dict:
    import json

    doc = json.loads((folder / "selection.json").read_text())
    for key in VOLATILE_SELECTION_FIELDS:
        doc.pop(key, None)
    return doc


def _raise_unexpected(result, which: str, args) -> None:
    """A command that raised (not a clean exit) fails here with its traceback, not as a bare exit 1."""
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        import traceback

        tb = "".join(traceback.format_exception(*result.exc_info))[-3000:]
        raise AssertionError(f"{which} run of `pcsel {' '.join(map(str, args))}` raised "
                             f"{type(result.exception).__name__}: {result.exception}\n{result.output}\n{tb}")


def invoke_twice(runner, args, **kwargs):
    """Run a CLI command as a user does -- the stage cache on (the default) -- twice: cold, then warm.

    The cache is the command's ``--cache`` when it gives one, else a fresh empty folder set as
    ``$PCSEL_CACHE`` (the default location) for both runs and removed afterwards, so the first run
    is cold and the second reads what the first stored. The warm run starts from the same files as
    the cold one: the output folder is saved before the cold run and put back before the warm run
    (the cold run's result is kept aside for the comparison). Asserts that both runs exit with the
    same code and print the same lines (except the cache line and progress bars), that neither
    raised, and that they wrote the same ``selection.json`` / ``sweep.csv`` / ``sweep.md``.

    Returns the warm run's result, with the cold run's as its ``cold`` attribute.
    """
    import shutil
    import tempfile

    from pcsel.cli import app

    args = [str(a) for a in args]
    assert "--no-cache" not in args, "invoke_twice runs with the cache on; call runner.invoke for --no-cache"
    scratch = Path(tempfile.mkdtemp(prefix="pcsel-twice-"))
    try:
        env = dict(kwargs.pop("env", None) or {})
        if "--cache" not in args and not any(a.startswith("--cache=") for a in args):
            env["PCSEL_CACHE"] = str(scratch / "cache")
        out = _out_folder(args)
        before = None
        if out is not None and out.is_dir():
            before = scratch / "before"
            shutil.copytree(out, before, symlinks=True)
        cold = runner.invoke(app, args, env=env, **kwargs)
        _raise_unexpected(cold, "cold", args)
        cold_out = None
        if cold.exit_code == 0 and out is not None and out.exists():
            cold_out = scratch / "cold-out"
            shutil.move(str(out), cold_out)
            if before is not None:
                shutil.copytree(before, out, symlinks=True)
        warm = runner.invoke(app, args, env=env, **kwargs)
        _raise_unexpected(warm, "warm", args)
        cmd = " ".join(args)
        assert warm.exit_code == cold.exit_code, (
            f"`pcsel {cmd}`: cold exit {cold.exit_code}, warm exit {warm.exit_code}\n"
            f"--- cold\n{cold.output}\n--- warm\n{warm.output}")
        assert _comparable_lines(warm.output) == _comparable_lines(cold.output), (
            f"`pcsel {cmd}`: cold and warm output differ\n--- cold\n{cold.output}\n--- warm\n{warm.output}")
        if cold_out is not None:
            assert out.exists(), f"`pcsel {cmd}`: the warm run wrote no {out}"
            for name in _COMPARED_FILES:
                a, b = cold_out / name, out / name
                assert a.is_file() == b.is_file(), f"`pcsel {cmd}`: {name} written by one run only"
                if not a.is_file():
                    continue
                if name == "selection.json":
                    assert _selection_doc(out) == _selection_doc(cold_out), (
                        f"`pcsel {cmd}`: warm {name} differs from cold")
                else:
                    assert b.read_text() == a.read_text(), f"`pcsel {cmd}`: warm {name} differs from cold"
        warm.cold = cold
        return warm
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
