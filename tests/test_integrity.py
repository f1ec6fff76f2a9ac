"""Nothing lost, nothing deleted, nothing silently wrong: damaged cache entries and results folders.

- the stage cache (F5, F14): a manifest whose values or metadata were changed fails its own
  checksum, and one holding ``null`` values or a NaN is refused even when re-signed: the entry is
  dropped with a :class:`CacheWarning` and recomputed, and the result is identical to an
  uncorrupted run's;
- results folders (F6, F15): every array of ``clouds.zarr`` / ``surfaces.zarr`` is checked
  against the BLAKE2 checksum ``selection.json`` records for it; a flipped byte, a truncated or
  deleted chunk, a broken ``zarr.json`` is one ``InputError`` line naming the file in ``report``,
  ``view``, ``figure`` and ``sweep``;
- hand-edited ``selection.json`` (F7, F16): validated against schema 1 before anything uses it,
  one line naming the file -- plus a property test of random edits;
- file names that are not UTF-8 (F19) are written as escaped text and never crash a command.

CLI cases run ``pcsel.cli.app`` in-process with the default cache on (``$PCSEL_CACHE``; the
conftest points it at a temporary folder, a test corrupting a cache points it at its own copy).
One small run (``gauss-blob``, 8 levels) is made once per module and copied per test.
"""

from __future__ import annotations

import copy
import json
import math
import os
import re
import shutil
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

import pcsel
from pcsel.cache import CacheWarning, manifest_checksum
from pcsel.cli import app
from pcsel.errors import InputError

settings.register_profile("pcsel-ci", max_examples=8, deadline=None, derandomize=True,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
settings.register_profile("long", max_examples=300, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
PROFILE = settings.get_profile(os.environ.get("HYPOTHESIS_PROFILE", "pcsel-ci"))

#: S: a small built-in data set with two paths (a merge), baselines and interior nodes
DATA = ["gauss-blob", "--levels", "8", "--dense-points", "512", "--coarse-points", "64", "--jobs", "1", "-q"]
EPS_A, EPS_B = "1.5", "5"

runner = CliRunner()


def invoke(args, cache: Path | None = None):
    """``pcsel ARGS`` in-process; ``cache``: the default cache location ($PCSEL_CACHE) for this run."""
    env = {"PCSEL_CACHE": str(cache)} if cache is not None else None
    r = runner.invoke(app, [str(a) for a in args], env=env)
    if r.exception is not None and not isinstance(r.exception, SystemExit):
        import traceback

        raise AssertionError("pcsel " + " ".join(map(str, args)) + " raised:\n"
                             + "".join(traceback.format_exception(*r.exc_info))[-3000:])
    return r


def one_error_line(r, name: str) -> str:
    """Exit code 1 and exactly one output line, ``error: ...`` naming ``name``."""
    out = r.output.strip()
    assert r.exit_code == 1, r.output
    assert "\n" not in out and out.startswith("error:") and name in out, out
    return out


def doc(folder: Path) -> dict:
    return json.loads((folder / "selection.json").read_text(encoding="utf-8"))


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """S at EPS_A run cold once: its cache (``cache``) and results folder (``res``), and S at EPS_B
    on a copy of that cache (``res_b``), the uncorrupted references."""
    root = tmp_path_factory.mktemp("integrity")
    r = invoke(["select", *DATA, "--epsilon", EPS_A, "--out", root / "res"], cache=root / "cache")
    assert r.exit_code == 0, r.output
    shutil.copytree(root / "cache", root / "cache-b")
    r = invoke(["select", *DATA, "--epsilon", EPS_B, "--out", root / "res_b"], cache=root / "cache-b")
    assert r.exit_code == 0, r.output
    shutil.rmtree(root / "cache-b")
    return root


def cache_copy(base: Path, tmp_path: Path) -> Path:
    shutil.copytree(base / "cache", tmp_path / "cache")
    return tmp_path / "cache"


def manifests(cache: Path, stage: str | None = None) -> list[Path]:
    return sorted(p for p in cache.glob(f"{stage or '*'}/*/*.json"))


def with_d(cache: Path) -> list[Path]:
    """Manifests of deviation entries (whichever deviation stage ran): values ``{"d": ...}``."""
    return [p for p in manifests(cache) if "d" in json.loads(p.read_text())["values"]]


def rerun(tmp_path: Path, cache: Path, eps: str, *, damaged: str | None) -> dict:
    """S at ``eps`` on ``cache``: exits 0, and every CacheWarning is about a damaged entry of a stage
    matching the regex ``damaged`` (or ``damaged`` is None and nothing is warned)."""
    out = tmp_path / f"out-{eps}"
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        r = invoke(["select", *DATA, "--epsilon", eps, "--out", out, "--overwrite"], cache=cache)
    assert r.exit_code == 0, r.output
    msgs = [str(w.message) for w in seen if issubclass(w.category, CacheWarning)]
    if damaged is None:
        assert not msgs, msgs
    else:
        assert msgs and all(re.search(rf"dropping (damaged {damaged} entry|entries without a manifest checksum)", m)
                            for m in msgs), msgs
        assert all("\n" not in m for m in msgs)
    return doc(out)


def unchecked(tmp_path: Path, cache: Path, eps: str) -> dict:
    """S at ``eps`` on ``cache`` with the manifest check switched off (what pcsel did before it)."""
    from pcsel import cache as pcache

    real = pcache.check_manifest
    pcache.check_manifest = lambda *args: None
    try:
        out = tmp_path / f"unchecked-{eps}"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", CacheWarning)
            r = invoke(["select", *DATA, "--epsilon", eps, "--out", out, "--overwrite"], cache=cache)
    finally:
        pcache.check_manifest = real
    assert r.exit_code == 0, r.output
    return doc(out)


# ----------------------------------------------------------------------------- F5, F14: the stage cache

def test_f5_flipped_digit_in_a_refinement_entry_is_dropped_and_recomputed(base, tmp_path):
    """Flip one digit of a refinement entry's segments: it fails the manifest checksum, is dropped
    with a CacheWarning and recomputed -- the same selection.json as the uncorrupted run."""
    cache = cache_copy(base, tmp_path)
    flipped = 0
    for m in manifests(cache, "refinement"):
        text = m.read_text()
        head, values = text.split('"values"', 1)
        i = next(k for k, ch in enumerate(values) if ch.isdigit() and values[k - 1] in " [")
        values = values[:i] + str((int(values[i]) + 1) % 10) + values[i + 1:]
        m.write_text(head + '"values"' + values)
        flipped += 1
    assert flipped == 2  # one per path
    control = cache_copy(base, tmp_path / "control")
    for src, dst in zip(manifests(cache, "refinement"), manifests(control, "refinement")):
        shutil.copy(src, dst)
    assert unchecked(tmp_path, control, EPS_A) != doc(base / "res")  # the case is real: trusted, it is wrong
    assert rerun(tmp_path, cache, EPS_A, damaged="refinement") == doc(base / "res")
    assert rerun(tmp_path, cache, EPS_A, damaged=None) == doc(base / "res")  # repaired


def test_f5_deviation_set_to_zero_is_dropped_and_recomputed(base, tmp_path):
    """Set every cached deviation to 0.0 and select at another epsilon (the deviations are reused
    there, the refinement is not): each entry fails its checksum, is recomputed, and the selection
    is the uncorrupted run's."""
    cache = cache_copy(base, tmp_path)
    targets = with_d(cache)
    assert targets
    for m in targets:
        m.write_text(re.sub(r'"d": [-0-9.e+]+', '"d": 0.0', m.read_text()))
    control = tmp_path / "control"
    shutil.copytree(cache, control)
    assert unchecked(tmp_path, control, EPS_B) != doc(base / "res_b")  # the case is real: trusted, it is wrong
    assert rerun(tmp_path, cache, EPS_B, damaged=r"\S*deviation") == doc(base / "res_b")


def test_f5_manifest_metadata_is_checksummed(base, tmp_path):
    """The checksum covers the manifest's own metadata too: a changed array spec or version is damage."""
    cache = cache_copy(base, tmp_path)
    m = manifests(cache, "clouds")[0]
    man = json.loads(m.read_text())
    spec = next(iter(man["arrays"].values()))
    spec["shape"] = [spec["shape"][0] - 1] + spec["shape"][1:]
    m.write_text(json.dumps(man))
    m = manifests(cache, "table")[0]
    man = json.loads(m.read_text())
    man["version"] += 1
    m.write_text(json.dumps(man))
    assert rerun(tmp_path, cache, EPS_A, damaged=r"(clouds|table)") == doc(base / "res")


@pytest.mark.parametrize("damage", ["values-null", "deviation-nan", "values-null-resigned", "deviation-nan-resigned",
                                    "no-checksum"])
def test_f14_null_values_and_nan_deviations_are_dropped_and_recomputed(base, tmp_path, damage):
    """``"values": null`` and a NaN deviation: dropped and recomputed, never a traceback -- also when
    the manifest's checksum was recomputed to match (the values must be an object of finite numbers)."""
    cache = cache_copy(base, tmp_path)
    stage = "refinement" if damage.startswith("values") else r"\S*deviation"
    targets = manifests(cache, "refinement") if stage == "refinement" else with_d(cache)
    for m in targets:
        man = json.loads(m.read_text())
        if damage.startswith("values"):
            man["values"] = None
        elif damage.startswith("deviation"):
            man["values"]["d"] = math.nan
        else:
            del man["checksum"]  # an older pcsel's manifest: one warning for the cache, recomputed
        if damage.endswith("resigned"):
            man["checksum"] = manifest_checksum(man)
        m.write_text(json.dumps(man))
    eps, ref = (EPS_A, "res") if stage == "refinement" else (EPS_B, "res_b")
    assert rerun(tmp_path, cache, eps, damaged=stage) == doc(base / ref)


# ----------------------------------------------------------------------------- F6, F15: results arrays

def results_copy(base: Path, tmp_path: Path) -> Path:
    shutil.copytree(base / "res", tmp_path / "res")
    return tmp_path / "res"


def chunk_of(res: Path, array: str) -> Path:
    return sorted(p for p in (res / array).rglob("*") if p.is_file() and p.name != "zarr.json")[0]


def test_f6_flipped_byte_in_clouds_zarr_fails_sweep_in_one_line(base, tmp_path):
    res = results_copy(base, tmp_path)
    ok = invoke(["sweep", res, "--epsilon", "1.5,5", "--out", tmp_path / "sw0", "-q"])
    assert ok.exit_code == 0, ok.output
    chunk = chunk_of(res, "clouds.zarr/dense/data")
    raw = bytearray(chunk.read_bytes())
    raw[len(raw) // 2] ^= 0x01
    chunk.write_bytes(bytes(raw))
    r = invoke(["sweep", res, "--epsilon", "1.5,5", "--out", tmp_path / "sw", "-q"])
    one_error_line(r, "clouds.zarr")
    assert not (tmp_path / "sw").exists()


def _command(cmd: str, res: Path, tmp_path: Path) -> list:
    return {"report": ["report", res, "-q"],
            "view": ["view", res, "--screenshot", tmp_path / "v.png"],
            "figure": ["figure", res, "-q", "--out", tmp_path / "f.png"],
            "sweep": ["sweep", res, "--epsilon", "2", "--out", tmp_path / "sw", "-q"]}[cmd]


COMMANDS = ("report", "view", "figure", "sweep")


@pytest.mark.parametrize("array", ["clouds.zarr/dense/data", "clouds.zarr/coarse/offsets", "clouds.zarr/nodes",
                                   "surfaces.zarr/vertices/data", "surfaces.zarr/triangles/data"])
@pytest.mark.parametrize("damage", ["flip", "truncate", "delete-chunk", "zarr-json", "delete-array"])
def test_f15_damaged_results_arrays_are_one_line_in_every_command(base, tmp_path, array, damage):
    res = results_copy(base, tmp_path)
    if damage == "flip":
        chunk = chunk_of(res, array)
        raw = bytearray(chunk.read_bytes())
        raw[len(raw) // 2] ^= 0x10
        chunk.write_bytes(bytes(raw))
    elif damage == "truncate":
        chunk = chunk_of(res, array)
        chunk.write_bytes(chunk.read_bytes()[: chunk.stat().st_size // 2])
    elif damage == "delete-chunk":  # zarr reads a missing chunk as fill values: only the checksum sees it
        chunk_of(res, array).unlink()
    elif damage == "zarr-json":
        meta = res / array / "zarr.json"
        meta.write_text(meta.read_text().replace('"shape": [', '"shape": [1000000000, ', 1))
    else:
        shutil.rmtree(res / array)
    store = array.split("/")[0]
    for cmd in COMMANDS:
        one_error_line(invoke(_command(cmd, res, tmp_path)), store)


def test_f15_results_arrays_without_checksums_are_refused(base, tmp_path):
    """A folder whose selection.json records no checksums (an older pcsel's, or edited) cannot be
    trusted: one line naming the store."""
    res = results_copy(base, tmp_path)
    d = doc(res)
    del d["checksums"]["clouds.zarr"]
    (res / "selection.json").write_text(json.dumps(d))
    one_error_line(invoke(_command("sweep", res, tmp_path)), "clouds.zarr")
    d.pop("checksums")
    (res / "selection.json").write_text(json.dumps(d))
    one_error_line(invoke(_command("report", res, tmp_path)), "clouds.zarr")


# ----------------------------------------------------------------------------- F7, F16: selection.json edits

def _deep(n: int):
    x: list = []
    for _ in range(n):
        x = [x]
    return x


EDITS = {
    "negative representative": lambda d: d["representatives"].__setitem__(0, [-1, 0]),
    "schema 99": lambda d: d.__setitem__("schema", 99),
    "level value inf": lambda d: d["levels"][3].__setitem__("value", math.inf),
    "level value string": lambda d: d["levels"][3].__setitem__("value", "0.5"),
    "area NaN": lambda d: d["components"][2].__setitem__("area", math.nan),
    "epsilon NaN": lambda d: d["parameters"].__setitem__("epsilon", math.nan),
    "epsilon inf": lambda d: d["parameters"].__setitem__("epsilon", math.inf),
    "epsilon string": lambda d: d["parameters"].__setitem__("epsilon", "1.5"),
    "baselines null": lambda d: d.__setitem__("baselines", None),
    "deep nesting": lambda d: d["notes"].append(_deep(5000)),
    "nesting in parameters": lambda d: d["parameters"].__setitem__("extra", _deep(60)),
    "nesting in a level": lambda d: d["levels"][0].__setitem__("value", _deep(60)),
    "segment path out of range": lambda d: d["segments"][0].__setitem__("path", 7),
    "segment off its path": lambda d: d["segments"][0]["nodes"].__setitem__(-1, d["paths"][-1][-1]),
    "path node out of range": lambda d: d["paths"][0].append([99, 0]),
    "representative out of range": lambda d: d["representatives"].append([3, 9]),
    "baseline node out of range": lambda d: d["baselines"]["contour-tree"].append([0, 5]),
    "edge out of range": lambda d: d["edges"][0].__setitem__("to", [1, -1]),
    "deviation missing": lambda d: d["segments"][next(i for i, s in enumerate(d["segments"])
                                                      if s["deviations"])]["deviations"].pop(),
    "points mismatch": lambda d: d["components"][0]["points"].__setitem__("dense", 3),
}


def _write_doc(res: Path, d) -> None:
    try:
        text = json.dumps(d, allow_nan=True)
    except RecursionError:  # json cannot write it: write the nesting by hand
        text = json.dumps({**d, "notes": ["@"]}).replace('["@"]', "[" * 5000 + "]" * 5000)
    (res / "selection.json").write_text(text, encoding="utf-8")


@pytest.mark.parametrize("edit", sorted(EDITS))
def test_f7_hand_edited_selection_json_is_one_line_in_every_command(base, tmp_path, edit):
    res = results_copy(base, tmp_path)
    d = doc(res)
    EDITS[edit](d)
    _write_doc(res, d)
    for cmd in COMMANDS:
        msg = one_error_line(invoke(_command(cmd, res, tmp_path)), "selection.json")
        assert " must be " in msg and "; got " in msg, msg  # the one template
    with pytest.raises(InputError):
        pcsel.Selection.load(res)


def test_f7_messages_name_the_field_and_the_value(base, tmp_path):
    res = results_copy(base, tmp_path)
    d = doc(res)
    EDITS["negative representative"](d)
    _write_doc(res, d)
    with pytest.raises(InputError) as err:
        pcsel.Selection.load(res)
    assert str(err.value) == (f"{res / 'selection.json'}: representatives[0] must be a node [level, component] "
                              "listed in components; got [-1, 0].")


# ----------------------------------------------------------------------------- F19: non-UTF-8 file names

def test_f19_non_utf8_file_names_are_written_as_escaped_text(tmp_path):
    """A surface folder whose files' names are not UTF-8: select (cache on), report, sweep and
    figure all work; selection.json holds the names as escaped text (valid UTF-8)."""
    from pcsel.io import write_ply

    folder = tmp_path / "in"
    folder.mkdir()
    ax = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    for i, r in enumerate((3.0, 3.5, 4.0, 5.0), start=1):
        u, v = np.meshgrid(ax, np.linspace(0.2, np.pi - 0.2, 8))
        verts = np.stack([r * np.sin(v) * np.cos(u), r * np.sin(v) * np.sin(u), r * np.cos(v)], -1).reshape(-1, 3)
        tris = [[a, a + 1, a + 12] for a in range(verts.shape[0] - 13) if (a + 1) % 12]
        write_ply(os.fsdecode(os.fsencode(str(folder)) + b"/lev\xff_%d.ply" % i), verts, np.asarray(tris, np.int32))
    res = tmp_path / "res"
    r = invoke(["select", folder, "--epsilon", "0.5", "--out", res, "--jobs", "1", "-q", "--dense-points", "128",
                "--coarse-points", "32"])
    assert r.exit_code == 0, r.output
    text = (res / "selection.json").read_bytes().decode("utf-8")  # valid UTF-8
    sources = [lv["source"] for lv in json.loads(text)["levels"]]
    assert all(s.endswith(f"lev\\xff_{i}.ply") for i, s in enumerate(sources, start=1)), sources
    for cmd in ("report", "sweep", "figure"):
        r = invoke(_command(cmd, res, tmp_path))
        assert r.exit_code == 0, r.output
    # a selection.json holding lone surrogates (as an older pcsel wrote them) reads as escaped text too
    d = json.loads(text)
    d["parameters"]["source"] = "/data/\udcffvolume.raw"
    d["notes"].append("skipped /data/\udcfe.ply")
    (res / "selection.json").write_text(json.dumps(d), encoding="utf-8")
    assert pcsel.Selection.load(res).parameters["source"] == "/data/\\xffvolume.raw"
    for cmd in ("report", "sweep", "figure"):
        r = invoke(_command(cmd, res, tmp_path))
        assert r.exit_code == 0, r.output


# ----------------------------------------------------------------------------- property: random edits

@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """A small results folder (made once) and a thumbnail folder shared by every example."""
    root = tmp_path_factory.mktemp("integrity-small")
    sel = pcsel.select("gauss-blob", levels=5, epsilon=1.5, dense_points=96, coarse_points=24, jobs=1, cache=None)
    sel.save(root / "res")
    return root


POOL = [None, True, False, 0, 1, 2, -1, 7, 10**6, 2**64, -0.5, 0.25, 1e308, math.nan, math.inf, -math.inf,
        "", "x", "1.5", [], {}, [0, 0], [-1, 0], [99, 0], [0, 1, 2], {"a": 1}, [[0, 0]], "deep"]


@st.composite
def edits(draw, d):
    """1-3 random edits of the document ``d`` (in place), each at the end of a random walk down it
    (usually to a leaf): a number perturbed (often still valid), a string changed (to a non-UTF-8
    file name's escapes too), a value replaced (from POOL, by a node-like pair or by nesting), a key
    or item removed, an item repeated, two items swapped."""
    for _ in range(draw(st.integers(1, 3))):
        parent, key, node = None, None, d
        while isinstance(node, (dict, list)) and node and (parent is None or draw(st.integers(0, 5)) > 0):
            keys = list(node) if isinstance(node, dict) else list(range(len(node)))
            parent, key = node, draw(st.sampled_from(keys))
            node = parent[key]
        if parent is None:
            continue
        action = draw(st.sampled_from(["number", "number", "number", "string", "pool", "node", "remove",
                                       "repeat", "swap"]))
        if action == "number" and type(node) in (int, float):
            parent[key] = draw(st.sampled_from([node + 1, node - 1, -node, node * 1e6, node / 3, node * 0.5,
                                                float(node), 0]))
        elif action == "string" and isinstance(node, str):
            parent[key] = draw(st.sampled_from(["edited", "", "lev\udcff_1.ply", "<b>&</b>\n", node * 2]))
        elif action == "pool":
            v = draw(st.sampled_from(POOL))
            parent[key] = _deep(draw(st.integers(30, 80))) if v == "deep" else copy.deepcopy(v)
        elif action == "node":
            parent[key] = [draw(st.integers(-1, 8)), draw(st.integers(-1, 3))]
        elif action == "remove":
            del parent[key]
        elif action == "repeat" and isinstance(parent, list):
            parent.append(copy.deepcopy(node))
        elif action == "swap" and isinstance(parent, list) and len(parent) > 1:
            other = draw(st.integers(0, len(parent) - 1))
            parent[key], parent[other] = parent[other], parent[key]
    return d


def test_random_edits_of_selection_json_are_one_line_or_work(small):
    good = doc(small / "res")
    thumbs = small / "thumbnails"
    outcomes = {"refused": 0, "worked": 0}

    @settings(PROFILE, max_examples=PROFILE.max_examples * 2)
    @given(data=st.data())
    def target(data):
        from pcsel.sweep import sweep
        from pcsel.viz import write_figure, write_report

        d = data.draw(edits(copy.deepcopy(good)))
        with tempfile.TemporaryDirectory() as tmp:
            res = Path(tmp) / "res"
            shutil.copytree(small / "res", res)
            _write_doc(res, d)
            try:
                sel = pcsel.Selection.load(res)
            except InputError as exc:
                msg = str(exc)
                assert "\n" not in msg and msg.startswith(str(res / "selection.json")), msg
                outcomes["refused"] += 1
                return
            write_report(sel, Path(tmp) / "report.html", cache_dir=thumbs)
            assert len(sweep(sel, "1,3").points) == 2
            write_figure(sel, Path(tmp) / "figure.png", cache_dir=thumbs)
            outcomes["worked"] += 1

    target()
    print(outcomes)
    assert outcomes["refused"] and outcomes["worked"], outcomes  # the edits reach both ways


def test_damaged_thumbnail_is_rendered_again_not_a_crash(small, tmp_path):
    """A flipped byte in a cached render (RESULTS/thumbnails/*.png): figure and report re-render that node."""
    res = tmp_path / "res"
    shutil.copytree(small / "res", res)
    r = invoke(["report", res])
    assert r.exit_code == 0, r.output
    pngs = sorted((res / "thumbnails").glob("*_thumb.png"))
    assert pngs
    data = bytearray(pngs[0].read_bytes())
    data[len(data) // 2] ^= 0xFF
    pngs[0].write_bytes(bytes(data))
    r = invoke(["figure", res, "--out", tmp_path / "fig.png"])
    assert r.exit_code == 0 and "Traceback" not in r.output, r.output
    from PIL import Image

    with Image.open(pngs[0]) as img:  # rewritten whole
        img.load()


# ----------------------------------------------------------------------------- F3, F4: nothing deleted

def test_f3_demo_never_replaces_a_folder_that_is_not_its_results(tmp_path, monkeypatch):
    """`mkdir -p sb/keep; echo x > sb/keep/thesis.txt; pcsel demo --out sb` keeps thesis.txt."""
    (tmp_path / "sb" / "keep").mkdir(parents=True)
    (tmp_path / "sb" / "keep" / "thesis.txt").write_text("x")
    r = invoke(["demo", "--out", tmp_path / "sb", "-q"])
    assert r.exit_code == 1 and "not a pcsel results folder" in one_error_line(r, "sb")
    assert (tmp_path / "sb" / "keep" / "thesis.txt").read_text() == "x"
    # an ancestor of the working directory, and --overwrite on a folder that is not a results folder
    work = tmp_path / "a" / "b"
    work.mkdir(parents=True)
    monkeypatch.chdir(work)
    r = invoke(["demo", "--out", tmp_path / "a", "-q"])
    assert r.exit_code == 1 and work.is_dir()
    np.save(tmp_path / "v.npy", np.zeros((4, 4, 4)))
    r = invoke(["select", tmp_path / "v.npy", "--epsilon", "1", "--out", tmp_path / "sb", "--overwrite"])
    assert r.exit_code == 1 and (tmp_path / "sb" / "keep" / "thesis.txt").is_file()


def test_f3_demo_replaces_its_own_results_folder(tmp_path):
    res = tmp_path / "demo"
    res.mkdir()
    (res / "selection.json").write_text("{}")  # a results folder (its content is replaced whole)
    from pcsel.selection import check_output

    check_output(res, "distorted-sphere", True)
    check_output(tmp_path / "empty-or-new", "distorted-sphere", True)


def test_f4_out_equal_to_or_containing_the_cache_is_refused(tmp_path):
    cache = tmp_path / "res" / "cache"
    cache.mkdir(parents=True)
    (tmp_path / "res" / "selection.json").write_text("{}")
    np.save(tmp_path / "v.npy", np.zeros((4, 4, 4)))
    for out in (tmp_path / "res", cache):
        r = invoke(["select", tmp_path / "v.npy", "--epsilon", "1", "--out", out, "--overwrite", "--cache", cache])
        assert r.exit_code == 1 and "cache" in one_error_line(r, out.name), r.output
        assert cache.is_dir()
