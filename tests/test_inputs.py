"""Bad inputs, bad parameters, degenerate geometry and files built to hurt (issue 6).

Every case asserts the documented behaviour: a one-line PcselError naming the
file or parameter (exit code 1 through the CLI, 2 for usage), or -- where
the input is odd but usable -- a result with a note saying what was done.
"""

from __future__ import annotations

import struct
from pathlib import Path
import zipfile

import numpy as np
import pytest
from typer.testing import CliRunner

import pcsel
from pcsel import InputError, ParameterError, PcselError
from pcsel.cli import app
from pcsel.io import check_surface_header, read_surface_file, read_volume, volume_memory

from .conftest import invoke_twice, sphere_field

FAST = dict(coarse_points=32, dense_points=128, cache=None, jobs=1)
runner = CliRunner()


def one_line(exc: BaseException) -> str:
    msg = str(exc)
    assert "\n" not in msg and msg, msg
    return msg


def cli(*args: str):
    """`pcsel select ARGS` as a user runs it: the default cache on, cold then warm (same result)."""
    return invoke_twice(runner, ["select", "-q", "--coarse-points", "32", "--dense-points", "128", *args])


def cli_error(result) -> str:
    """The CLI failed with exit code 1 and one 'error:' line, no traceback."""
    assert result.exit_code == 1, (result.exit_code, result.output)
    text = result.output.strip()
    assert text.startswith("error:") and "Traceback" not in text, text
    return " ".join(text.split())


def ply(path, header_lines, body=b""):
    path.write_bytes(("\n".join(["ply", *header_lines, "end_header"]) + "\n").encode() + body)
    return path


# ----------------------------------------------------------------------------- missing / broken files

@pytest.mark.parametrize("name,content,needle", [
    ("missing.npy", None, "no such file"),
    ("empty.npy", b"", "file is empty"),
    ("garbage.npy", b"not an npy file at all", "not a valid .npy"),
    ("empty.raw", b"", "file is empty"),
    ("garbage.npz", b"PK\x03\x04 this is no zip", "cannot read .npz"),
    ("garbage.nrrd", b"NRRD0004\nsizes: 4 4\n\n", "NRRD header gives sizes [4, 4]"),
    ("garbage2.nrrd", b"NRRD0004\ntype: what\n", "NRRD header gives sizes []"),
    ("garbage.nii", b"\x00" * 400, "cannot read .nii"),
    ("garbage.vti", b"<VTKFile nonsense", ".vti"),
])
def test_broken_volume_files_name_the_file(tmp_path, name, content, needle):
    path = tmp_path / name
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(InputError) as err:
        read_volume(path)
    msg = one_line(err.value)
    assert str(path) in msg and needle in msg


def test_truncated_npy_is_refused_from_its_header(tmp_path):
    path = tmp_path / "v.npy"
    np.save(path, sphere_field(12))
    path.write_bytes(path.read_bytes()[:-100])
    with pytest.raises(InputError, match="truncated .npy"):
        read_volume(path)


def test_directory_with_a_volume_suffix(tmp_path):
    (tmp_path / "v.npy").mkdir()
    with pytest.raises(InputError, match="is a folder"):
        read_volume(tmp_path / "v.npy")


def test_unknown_extension_and_folder_without_usable_files(tmp_path):
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(InputError, match="unknown volume format"):
        read_volume(tmp_path / "notes.txt")
    with pytest.raises(InputError, match="no usable files"):
        pcsel.select(tmp_path, epsilon=1, **FAST)
    assert "no usable files" in cli_error(cli(str(tmp_path), "--epsilon", "1", "--out", str(tmp_path.parent / "o")))


def test_single_surface_file_says_to_give_a_folder(tmp_path):
    path = tmp_path / "one.xyz"
    path.write_text("0 0 0\n1 0 0\n")
    with pytest.raises(InputError, match="one surface file is one level"):
        pcsel.select(path, epsilon=1, **FAST)


def test_unreadable_file(tmp_path, monkeypatch):
    # tests may run as root, where chmod 000 does not stop reading: fail open() instead
    path = tmp_path / "cloud.xyz"
    path.write_text("0 0 0\n")
    real_open = open

    def deny(file, *a, **k):
        if str(file) == str(path):
            raise PermissionError(13, "Permission denied", str(file))
        return real_open(file, *a, **k)

    monkeypatch.setattr("builtins.open", deny)
    with pytest.raises(InputError, match="Permission denied"):
        read_surface_file(path)


def test_raw_size_must_match_shape_and_dtype(tmp_path):
    path = tmp_path / "v.raw"
    sphere_field(12).tofile(path)
    with pytest.raises(InputError, match=r"6912 bytes but 'shape' 12,12,13 x float32 needs 7488"):
        read_volume(path, shape="12,12,13", dtype="float32")
    with pytest.raises(InputError, match="needs 'shape'"):
        read_volume(path)
    with pytest.raises(InputError, match="not a numpy dtype"):
        read_volume(path, shape="12,12,12", dtype="flaot32")
    with pytest.raises(InputError, match="real numeric type"):
        read_volume(path, shape="12,12,12", dtype="complex64")
    msg = cli_error(cli(str(path), "--shape", "12,12,13", "--dtype", "float32", "--epsilon", "1",
                        "--out", str(tmp_path / "o")))
    assert "v.raw" in msg and "needs 7488" in msg


def test_time_series_with_mismatched_shapes_or_spacing(tmp_path):
    np.save(tmp_path / "t0.npy", sphere_field(16))
    np.save(tmp_path / "t1.npy", sphere_field(18))
    with pytest.raises(InputError, match=r"t1.npy: shape \(18, 18, 18\).*differ from the series' first"):
        pcsel.select(tmp_path, isovalue=4, epsilon=1, **FAST)
    with pytest.raises(InputError, match="differ from the series' first"):
        pcsel.select([pcsel.Volume(sphere_field(12)), pcsel.Volume(sphere_field(12), spacing=(2, 2, 2))],
                     isovalue=3, epsilon=1, **FAST)


# ----------------------------------------------------------------------------- odd volumes

def test_constant_all_nan_and_thin_volumes(tmp_path):
    with pytest.raises(InputError, match="constant"):
        pcsel.select(np.ones((8, 8, 8)), epsilon=1, **FAST)
    with pytest.raises(InputError, match="no finite values"):
        pcsel.select(np.full((8, 8, 8), np.nan), epsilon=1, **FAST)
    with pytest.raises(InputError, match="1 voxel thick along array axis 2"):
        pcsel.select(np.random.default_rng(0).random((8, 8, 1)), epsilon=1, **FAST)


def test_nan_and_inf_voxels_are_masked_and_reported():
    f = sphere_field(20).astype(np.float64)
    f[0, 0, :4] = np.nan
    f[19, 19, 19] = np.inf
    sel = pcsel.select(f, isovalues=[4, 6], epsilon=2, **FAST)
    note = [n for n in sel.notes if "NaN/inf" in n]
    assert note and "5 of 8000 voxels" in note[0] and "masked" in note[0]
    clean = pcsel.select(sphere_field(20), isovalues=[4, 6], epsilon=2, **FAST)
    # the spheres are far from the masked corner: same areas as the clean field
    assert [c.area for c in sel.components] == pytest.approx([c.area for c in clean.components], rel=1e-9)
    assert not any("NaN" in n for n in clean.notes)


def test_nan_cells_carry_no_surface():
    f = sphere_field(20).astype(np.float64)
    f[:, :, 10:] = np.nan  # half the box
    sel = pcsel.select(f, isovalues=[5], epsilon=2, **FAST)
    for comp in sel.surfaces.values():
        assert comp.vertices[:, 2].max() <= 9.0 + 1e-9  # nothing crosses into a NaN cell


def test_isovalues_outside_range_equal_to_extremes_unsorted_and_duplicates():
    f = sphere_field(16)
    lo, hi = float(f.min()), float(f.max())
    sel = pcsel.select(f, isovalues=[6, hi, 3, lo, 100], epsilon=2, **FAST)
    assert [lv["value"] for lv in sel.levels] == sorted([6, hi, 3, lo, 100])  # sorted for you
    empty = [lv["value"] for lv in sel.levels if lv["components"] == 0]
    assert empty == sorted([lo, hi, 100])  # empty levels are data, not errors
    assert any("not strictly inside the data range" in n for n in sel.notes)
    assert "empty levels" in sel.summary()
    with pytest.raises(ParameterError, match="'isovalues' parameter of select must not repeat"):
        pcsel.select(f, isovalues=[3, 3], epsilon=2, **FAST)
    with pytest.raises(InputError, match="no level has a surface"):
        pcsel.select(f, isovalues=[100, 200], epsilon=2, **FAST)


def test_empty_level_in_the_middle_breaks_paths():
    levels = [np.random.default_rng(1).random((20, 3)), np.zeros((0, 3)),
              np.random.default_rng(2).random((20, 3))]
    sel = pcsel.select(levels, epsilon=5, **FAST)
    assert [lv["components"] for lv in sel.levels] == [1, 0, 1]
    assert len(sel.paths) == 2 and not sel.edges


# ----------------------------------------------------------------------------- huge volumes

def test_huge_volume_refused_before_allocating(tmp_path):
    # a .raw of 2048^3 float32 would be 32 GiB: only the header-level facts are used
    path = tmp_path / "big.npy"
    with open(path, "wb") as fh:
        np.lib.format.write_array_header_1_0(fh, {"descr": "<f4", "fortran_order": False,
                                                  "shape": (2048, 2048, 2048)})
        fh.truncate(fh.tell() + 2048**3 * 4)  # sparse file: no disk used
    with pytest.raises(InputError) as err:
        read_volume(path, max_memory="4G")
    msg = one_line(err.value)
    assert "2048x2048x2048 float32" in msg and "GiB" in msg and "'max_memory'" in msg and "--" not in msg
    assert volume_memory((2048,) * 3, 4) > 2**35


def test_memory_limit_is_overridable(tmp_path):
    f = sphere_field(16)
    with pytest.raises(InputError, match="over the max_memory limit"):
        pcsel.select(f, levels=2, epsilon=2, max_memory="10K", **FAST)
    sel = pcsel.select(f, levels=2, epsilon=2, max_memory="unlimited", **FAST)
    assert sel.representatives
    np.save(tmp_path / "v.npy", f)
    assert "over the max_memory limit" in cli_error(cli(str(tmp_path / "v.npy"), "--epsilon", "2",
                                                        "--max-memory", "10K", "--out", str(tmp_path / "o")))
    r = cli(str(tmp_path / "v.npy"), "--epsilon", "2", "--levels", "2", "--max-memory", "1G",
            "--out", str(tmp_path / "o"))
    assert r.exit_code == 0, r.output


# ----------------------------------------------------------------------------- bad parameters

@pytest.mark.parametrize("kw,needle", [
    (dict(epsilon=0), "'epsilon' parameter of select must be a finite number > 0. Got 0 instead."),
    (dict(epsilon=-1), "'epsilon' parameter of select must be a finite number > 0. Got -1 instead."),
    (dict(epsilon=float("nan")), "'epsilon' parameter of select must be a finite number > 0. Got nan"),
    (dict(epsilon="big"), "'epsilon' parameter of select must be a number > 0. Got 'big'"),
    (dict(levels=0), "'levels' parameter of select must be an integer >= 1. Got 0"),
    (dict(levels=2.5), "'levels' parameter of select must be an integer >= 1. Got 2.5"),
    (dict(coarse_points=0), "'coarse_points' parameter of select must be an integer >= 1. Got 0"),
    (dict(dense_points=-5), "'dense_points' parameter of select must be an integer >= 1. Got -5"),
    (dict(jobs=0), "'jobs' parameter of select must be an integer >= 1"),
    (dict(measure="wasserstein"), "'measure' parameter of select must be one of 'uniform', 'integer'"),
    (dict(refinement="best"), "'refinement' parameter of select must be one of 'greedy', 'split'"),
    (dict(sampling="random"), "'sampling' parameter of select must be one of"),
    (dict(seed=-1), "'seed' parameter of select must be an integer >= 0"),
    (dict(min_area=-1.0), "'min_area' parameter of select must be a finite number >= 0"),
    (dict(max_memory="lots"), "'max_memory' parameter of select must be a size > 0"),
    (dict(max_memory=0), "'max_memory' parameter of select must be a size > 0"),
    (dict(spacing=(1, 0, 1)), "'spacing' parameter of select must be three numbers > 0"),
    (dict(isovalues=[1, float("inf")]), "'isovalues' parameter of select must be finite numbers"),
    (dict(value_range=(5, 1)), "'value_range' parameter of select must be lo < hi"),
])
def test_bad_parameters_name_parameter_rule_and_value(kw, needle):
    args = dict(epsilon=1.0, levels=2, **FAST)
    args.update(kw)
    if "isovalues" in kw or "value_range" in kw:
        args.pop("levels") if "isovalues" in kw else None
    with pytest.raises(ParameterError) as err:
        pcsel.select(sphere_field(12), **args)
    assert needle in one_line(err.value)


@pytest.mark.parametrize("args,code,needle", [
    (["--epsilon", "0"], 1, "'epsilon' parameter of select must be a finite number > 0. Got 0.0"),
    (["--epsilon", "nan"], 1, "'epsilon' parameter"),
    (["--epsilon", "1", "--levels", "0"], 1, "'levels' parameter"),
    (["--epsilon", "1", "--dense-points", "0"], 1, "'dense_points' parameter"),
    (["--epsilon", "1", "--jobs", "0"], 1, "'jobs' parameter of select must be an integer >= 1"),
    (["--epsilon", "1", "--measure", "nope"], 1, "'measure' parameter"),
    (["--epsilon", "abc"], 2, "Invalid value"),          # usage: not a number
    (["--levels", "3"], 2, "Missing option"),            # usage: --epsilon is required
    (["--epsilon", "1", "--colour", "red"], 2, "No such option"),
])
def test_cli_exit_codes_bad_parameters_1_usage_2(tmp_path, args, code, needle):
    np.save(tmp_path / "v.npy", sphere_field(12))
    r = cli(str(tmp_path / "v.npy"), *args, "--out", str(tmp_path / "o"))
    assert r.exit_code == code, r.output
    assert needle in " ".join(r.output.split())
    assert "Traceback" not in r.output
    assert not (tmp_path / "o").exists()


# ----------------------------------------------------------------------------- degenerate geometry

def test_zero_area_sliver_and_non_manifold_triangles():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0], [0, 0, 1], [0, 0, -1],
                  [5, 5, 5], [6, 5, 5], [7, 5, 5]], float)
    t = np.array([[0, 1, 2], [0, 1, 3],          # normal + zero-area (collinear) triangle
                  [0, 1, 4], [0, 1, 5],          # four triangles on one edge: non-manifold
                  [6, 7, 8]])                    # a separate, degenerate (zero-area) component
    sliver = (np.array([[0, 0, 0], [1, 0, 0], [0.5, 1e-9, 0]]), np.array([[0, 1, 2]]))
    sel = pcsel.select([(v, t), (v + 0.1, t), sliver], epsilon=10, **FAST)
    assert [lv["components"] for lv in sel.levels] == [2, 2, 1]
    assert all(np.isfinite(e.distance) for e in sel.edges)
    assert all(np.isfinite(d) for s in sel.segments for d in s.deviations)


def test_single_points_duplicates_and_coincident_clouds():
    single = np.array([[1.0, 2.0, 3.0]])
    dup = np.repeat(np.array([[0.0, 0, 0], [1, 0, 0]]), 50, axis=0)  # 100 points, 2 distinct
    sel = pcsel.select([single, single, single], epsilon=0.1, **FAST)
    assert [e.distance for e in sel.edges] == [0.0, 0.0]  # coincident clouds: distance 0
    assert sel.representatives == [(0, 0), (2, 0)]
    assert sel.segments[0].deviations == (0.0,)
    sel = pcsel.select([single, single + 0.25, single + 0.5], epsilon=1e-9, **FAST)
    assert sel.representatives == [(0, 0), (2, 0)]  # the middle one is exactly interpolated
    sel = pcsel.select([dup, dup, dup, dup + 1e-3], epsilon=1e-2, **FAST)
    assert [e.distance for e in sel.edges[:2]] == [0.0, 0.0]
    assert max(s.max_deviation for s in sel.segments) <= 1e-2


def test_component_smaller_than_the_sample_count():
    tri = (np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float), np.array([[0, 1, 2]]))
    big = (np.array([[0, 0, 0], [30, 0, 0], [0, 30, 0]], float), np.array([[0, 1, 2]]))
    sel = pcsel.select([[big, tri], [big, tri]], epsilon=5, coarse_points=32, dense_points=4096, cache=None)
    tiny = [c for c in sel.components if c.area < 1]
    assert tiny and all(c.dense_points >= 1 for c in tiny)
    three = np.random.default_rng(0).random((3, 3))
    sel = pcsel.select([three, three + 0.01], epsilon=1, coarse_points=256, dense_points=4096, cache=None)
    assert [c.dense_points for c in sel.components] == [3, 3]  # a cloud keeps what it has


def test_point_clouds_with_nan_points_are_dropped_and_reported(tmp_path):
    rng = np.random.default_rng(0)
    pts = rng.random((40, 3))
    bad = pts.copy()
    bad[[3, 7]] = np.nan
    sel = pcsel.select([pts, bad], epsilon=5, **FAST)
    assert sel.components[1].dense_points == 38
    assert any("2 of 40 points with NaN/inf coordinates dropped" in n for n in sel.notes)
    with pytest.raises(InputError, match="every point has NaN"):
        pcsel.select([pts, np.full((5, 3), np.nan)], epsilon=5, **FAST)
    np.savetxt(tmp_path / "a.xyz", pts)
    np.savetxt(tmp_path / "b.xyz", bad)
    sel = pcsel.select(tmp_path, epsilon=5, **FAST)  # file notes: reported by in-process builders (jobs=1)
    assert any("b.xyz" in n and "dropped" in n for n in sel.notes)


def test_mesh_with_nan_vertices_and_bad_indices(tmp_path):
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [np.nan, 0, 0]], float)
    t = np.array([[0, 1, 2], [1, 2, 3]])
    sel = pcsel.select([(v, t), (v, t)], epsilon=1, **FAST)
    assert [c.area for c in sel.components] == pytest.approx([0.5, 0.5])
    assert any("1 of 4 vertices (and the triangles using them) with NaN/inf" in n for n in sel.notes)
    with pytest.raises(InputError, match="refers to vertex 9"):
        pcsel.select([(v, np.array([[0, 1, 9]]))], epsilon=1, **FAST)
    # the same through a PLY file Open3D reads
    p = tmp_path / "lvl" / "m.ply"
    p.parent.mkdir()
    ply(p, ["format ascii 1.0", "element vertex 3", "property float x", "property float y",
            "property float z", "element face 1", "property list uchar int vertex_indices"],
        b"0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n")
    with pytest.raises(InputError):
        read_surface_file(p)


# ----------------------------------------------------------------------------- files built to hurt

def test_ply_header_claiming_a_trillion_vertices(tmp_path):
    for fmt in ("binary_little_endian", "ascii"):
        p = ply(tmp_path / f"huge_{fmt}.ply", [f"format {fmt} 1.0", "element vertex 1000000000000",
                                               "property float x", "property float y", "property float z"],
                b"\0" * 12)
        with pytest.raises(InputError) as err:
            read_surface_file(p)
        assert "1000000000000 'vertex' elements" in one_line(err.value)
    # within int32 but far beyond the file: refused before Open3D allocates 12 GB
    p = ply(tmp_path / "big.ply", ["format binary_little_endian 1.0", "element vertex 500000000",
                                   "property float x", "property float y", "property float z"], b"\0" * 12)
    with pytest.raises(InputError, match="truncated or corrupt"):
        read_surface_file(p)


@pytest.mark.parametrize("name,content,needle", [
    ("h.pcd", b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 500000000\n"
              b"HEIGHT 1\nPOINTS 500000000\nDATA binary\n" + b"\0" * 12, "PCD header claims 500000000"),
    ("h.off", b"OFF\n500000000 1 0\n0 0 0\n", "OFF header claims 500000000"),
    ("h.stl", b"\0" * 80 + struct.pack("<I", 10**9) + b"\0" * 50, "binary STL header claims 1000000000"),
    ("nohdr.ply", b"ply\nformat ascii 1.0\nelement vertex 3\n", "no end_header"),
    ("notply.ply", b"PK\x03\x04", "not a PLY file"),
    ("badfmt.ply", b"ply\nformat utf16 1.0\nelement vertex 0\nend_header\n", "PLY format must be"),
])
def test_hostile_surface_headers(tmp_path, name, content, needle):
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(InputError) as err:
        check_surface_header(path)
    assert needle in one_line(err.value)


def test_npz_zip_bomb_refused_from_declared_sizes(tmp_path):
    # 1 GiB of zeros deflates to ~1 MiB; the member is refused without inflating it
    path = tmp_path / "bomb.npz"
    shape = (1024, 1024, 1024)
    header = {"descr": "|u1", "fortran_order": False, "shape": shape}
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
        with zf.open("arr_0.npy", "w", force_zip64=True) as fh:
            np.lib.format.write_array_header_1_0(fh, header)
            chunk = bytes(2**24)
            for _ in range(64):
                fh.write(chunk)
    assert path.stat().st_size < 8 * 2**20
    with pytest.raises(InputError) as err:
        read_volume(path, max_memory="1G")
    assert "1024x1024x1024 uint8" in one_line(err.value)
    import pcsel.io as pio

    old = pio.MAX_NPZ_BYTES
    try:
        pio.MAX_NPZ_BYTES = 2**20
        with pytest.raises(InputError, match="expands to 1.0 GiB, over the 1.0 MiB limit"):
            read_volume(path)
    finally:
        pio.MAX_NPZ_BYTES = old


def test_npz_with_several_arrays_or_a_lying_header(tmp_path):
    np.savez(tmp_path / "two.npz", a=np.zeros((2, 2, 2)), b=np.ones((2, 2, 2)))
    with pytest.raises(InputError, match="exactly one array, found 2"):
        read_volume(tmp_path / "two.npz")
    path = tmp_path / "liar.npz"
    with zipfile.ZipFile(path, "w") as zf:
        with zf.open("arr_0.npy", "w") as fh:
            np.lib.format.write_array_header_1_0(fh, {"descr": "<f8", "fortran_order": False,
                                                      "shape": (100, 100, 100)})
            fh.write(b"\0" * 64)
    with pytest.raises(InputError, match="truncated .npy"):
        read_volume(path)


def test_pickled_npy_is_never_loaded(tmp_path, monkeypatch):
    import pickle

    calls = []
    monkeypatch.setattr(pickle, "loads", lambda *a, **k: calls.append(a))
    monkeypatch.setattr(pickle, "load", lambda *a, **k: calls.append(a))
    path = tmp_path / "evil.npy"
    np.save(path, np.array([{"x": 1}, None], dtype=object), allow_pickle=True)
    with pytest.raises(InputError, match="pickled Python objects.*never unpickles"):
        read_volume(path)
    (tmp_path / "lvl").mkdir()
    np.save(tmp_path / "lvl" / "evil.npy", np.array([[1, 2, 3]], dtype=object), allow_pickle=True)
    with pytest.raises(InputError, match="pickled"):
        pcsel.select(tmp_path / "lvl", epsilon=1, **FAST)
    np.savez(tmp_path / "evil.npz", np.array([None] * 8, dtype=object).reshape(2, 2, 2))
    with pytest.raises(InputError, match="pickled"):
        read_volume(tmp_path / "evil.npz")
    assert calls == []


def test_paths_with_spaces_and_unicode(tmp_path):
    folder = tmp_path / "my data ü 体積"
    folder.mkdir()
    np.save(folder / "volume ñ 1.npy", sphere_field(14))
    out = tmp_path / "résultats 1"
    r = cli(str(folder / "volume ñ 1.npy"), "--epsilon", "2", "--levels", "3", "--out", str(out))
    assert r.exit_code == 0, r.output
    assert pcsel.Selection.load(out).representatives
    surf = tmp_path / "surfaces ö"
    surf.mkdir()
    for k in range(3):
        np.savetxt(surf / f"wolke {k} é.xyz", np.random.default_rng(k).random((20, 3)))
    sel = pcsel.select(surf, epsilon=5, **FAST)
    assert len(sel.levels) == 3


def test_output_folder_exists_refused_unless_overwrite(tmp_path):
    np.save(tmp_path / "v.npy", sphere_field(12))
    out = tmp_path / "res"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    msg = cli_error(cli(str(tmp_path / "v.npy"), "--epsilon", "2", "--levels", "2", "--out", str(out)))
    assert "output folder exists" in msg and "--overwrite" in msg
    assert (out / "keep.txt").read_text() == "mine"
    # --overwrite replaces a results folder, never a folder of someone else's files
    msg = cli_error(cli(str(tmp_path / "v.npy"), "--epsilon", "2", "--levels", "2", "--out", str(out), "--overwrite"))
    assert "not a pcsel results folder" in msg and (out / "keep.txt").read_text() == "mine"
    (out / "keep.txt").unlink()
    r = cli(str(tmp_path / "v.npy"), "--epsilon", "2", "--levels", "2", "--out", str(out), "--overwrite")  # empty
    assert r.exit_code == 0 and (out / "selection.json").is_file()
    (out / "stale.txt").write_text("old result")
    r = cli(str(tmp_path / "v.npy"), "--epsilon", "2", "--levels", "2", "--out", str(out), "--overwrite")
    assert r.exit_code == 0 and not (out / "stale.txt").exists() and (out / "selection.json").is_file()
    (tmp_path / "file").write_text("x")
    assert "not a folder" in cli_error(cli(str(tmp_path / "v.npy"), "--epsilon", "2", "--out",
                                           str(tmp_path / "file"), "--overwrite"))


def test_output_folder_inside_or_around_the_input_folder(tmp_path):
    data = tmp_path / "frames"
    data.mkdir()
    for t in range(3):
        np.save(data / f"f{t}.npy", sphere_field(14, center=6.0 + t))
    msg = cli_error(cli(str(data), "--isovalue", "3", "--epsilon", "2", "--out", str(data / "res")))
    assert "inside the input folder" in msg
    msg = cli_error(cli(str(data), "--isovalue", "3", "--epsilon", "2", "--out", str(tmp_path), "--overwrite"))
    assert "contains the input" in msg
    assert sorted(p.name for p in data.iterdir()) == ["f0.npy", "f1.npy", "f2.npy"]
    sel = pcsel.select(data, isovalue=3, epsilon=2, **FAST)
    with pytest.raises(InputError, match="inside the input folder"):
        sel.save(data / "res")


def test_every_error_is_a_pcsel_error_and_a_value_error():
    assert issubclass(PcselError, ValueError)
    for cls in (InputError, ParameterError, pcsel.SolverError):
        assert issubclass(cls, PcselError)


def test_isovalue_whose_only_crossings_are_in_nan_cells_is_an_empty_level():
    # found by tests/test_properties.py: scikit-image raised "No surface found"
    from pcsel.isosurface import Volume, extract_isosurface

    g = np.zeros((6, 6, 6))
    g[2, 2, 2] = 1.0
    g[1:4, 1:4, 1:4][g[1:4, 1:4, 1:4] == 0] = np.nan  # the peak is surrounded by NaN
    verts, tris = extract_isosurface(Volume(g), 0.5)
    assert verts.shape == (0, 3) and tris.shape == (0, 3)


CRASHERS = Path(__file__).parent / "fuzz" / "crashers"


def test_files_that_crash_open3d_are_one_line_errors():
    """Files on which Open3D 0.19's PLY/OFF/PCD readers segfault (found by fuzzing) -- read in a
    subprocess, so a regression fails this test instead of killing the suite."""
    import subprocess
    import sys

    files = sorted(CRASHERS.iterdir())
    assert len(files) >= 9
    code = ("import sys\nfrom pcsel.io import read_surface_file\nfrom pcsel import PcselError\n"
            "for f in sys.argv[1:]:\n    try:\n        read_surface_file(f)\n        print('ok', f)\n"
            "    except PcselError as e:\n        print('error', str(e).count(chr(10)))\n")
    r = subprocess.run([sys.executable, "-c", code, *map(str, files)], capture_output=True, text=True,
                       timeout=300, cwd=Path(__file__).parents[1])
    assert r.returncode == 0, (r.returncode, r.stderr[-2000:])
    assert len(r.stdout.splitlines()) == len(files)
    assert all(line in ("error 0",) or line.startswith("ok") for line in r.stdout.splitlines())


def test_ply_off_pcd_readers_match_open3d_on_valid_files(tmp_path):
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh.create_sphere(1.0, 8)
    mesh.compute_vertex_normals()
    mesh.paint_uniform_color([0.2, 0.4, 0.6])
    for name, kw in (("a.ply", dict(write_ascii=True)), ("b.ply", dict(write_ascii=False)), ("c.off", {})):
        o3d.io.write_triangle_mesh(str(tmp_path / name), mesh, **kw)
        comps, _ = read_surface_file(tmp_path / name)
        assert len(comps) == 1
        assert comps[0].area == pytest.approx(
            float(mesh.get_surface_area()), rel=1e-5), name
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.random.default_rng(0).random((50, 3))))
    pcd.normals = o3d.utility.Vector3dVector(np.ones((50, 3)))
    for name, ascii in (("a.pcd", True), ("b.pcd", False), ("c.ply", False)):
        o3d.io.write_point_cloud(str(tmp_path / name), pcd, write_ascii=ascii)
        comps, _ = read_surface_file(tmp_path / name)
        assert np.allclose(comps[0].vertices, np.asarray(pcd.points), atol=1e-6), name
    # quads and a big-endian binary PLY
    quad = ply(tmp_path / "q.ply", ["format binary_big_endian 1.0", "element vertex 4", "property double x",
                                    "property double y", "property double z", "element face 1",
                                    "property list uchar int vertex_indices"],
               np.array([[0, 0, 0], [2, 0, 0], [2, 3, 0], [0, 3, 0]], ">f8").tobytes()
               + b"\x04" + np.array([0, 1, 2, 3], ">i4").tobytes())
    comps, _ = read_surface_file(quad)
    assert comps[0].triangles.shape == (2, 3) and comps[0].area == pytest.approx(6.0)


# ----------------------------------------------------------------------------- mesh readers (trimesh)

def _binary_ply(path, verts, faces, endian="<"):
    """A minimal binary PLY writer: float32 vertices, faces as uchar-counted int32 lists."""
    fmt = "binary_little_endian" if endian == "<" else "binary_big_endian"
    head = (f"ply\nformat {fmt} 1.0\nelement vertex {len(verts)}\nproperty float x\nproperty float y\n"
            f"property float z\nelement face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n")
    with open(path, "wb") as fh:
        fh.write(head.encode())
        fh.write(np.asarray(verts, endian + "f4").tobytes())
        if all(len(f) == len(faces[0]) for f in faces):  # one record array
            rec = np.empty(len(faces), [("n", "u1"), ("v", endian + "i4", (len(faces[0]),))])
            rec["n"], rec["v"] = len(faces[0]), faces
            fh.write(rec.tobytes())
        else:
            for f in faces:
                fh.write(bytes([len(f)]) + np.asarray(f, endian + "i4").tobytes())
    return path


def test_binary_ply_of_135k_faces_is_read_exactly_and_fast(tmp_path):
    """The issue's case: a marching-cubes sphere of ~135k faces; trimesh reads it in
    milliseconds (the per-face loop took 0.9 s) and the arrays are the file's, bit for bit."""
    import time

    from skimage.measure import marching_cubes

    from pcsel.components import split_components
    from pcsel.io import _read_mesh

    ax = np.linspace(-1, 1, 152)
    x, y, z = np.meshgrid(ax, ax, ax, indexing="ij")
    verts, faces, _, _ = marching_cubes(np.sqrt(x * x + y * y + z * z), 0.8)
    assert 130_000 < len(faces) < 140_000
    path = _binary_ply(tmp_path / "sphere.ply", verts, faces)
    _read_mesh(_binary_ply(tmp_path / "warm.ply", verts[:3], faces[:1] * 0), ".ply")  # imports trimesh
    t0 = time.perf_counter()
    got_v, got_t = _read_mesh(path, ".ply")
    took = time.perf_counter() - t0
    want_v = verts.astype(np.float32).astype(np.float64)
    assert got_v.dtype == np.float64 and np.array_equal(got_v, want_v)
    assert got_t.dtype == np.int64 and np.array_equal(got_t, faces.astype(np.int64))
    assert took < 0.5, took  # ~5 ms; the per-face loop it replaces took 0.9-3 s
    comps, dropped = read_surface_file(path)
    want, _ = split_components(want_v, faces)
    assert len(comps) == len(want) == 1 and not dropped
    assert np.array_equal(comps[0].vertices, want[0].vertices)
    assert np.array_equal(comps[0].triangles, want[0].triangles)


_V12 = np.random.default_rng(3).standard_normal((12, 3))
#: tri, quad, pentagon, 2-gon (skipped), hexagon, quad
_POLYS = [[0, 1, 2], [0, 1, 2, 3], [4, 5, 6, 7, 8], [9, 10], [0, 2, 4, 6, 8, 10], [11, 0, 1, 2]]
_FAN = [[0, 1, 2], [0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7], [4, 7, 8],
        [0, 2, 4], [0, 4, 6], [0, 6, 8], [0, 8, 10], [11, 0, 1], [11, 1, 2]]


def test_polygons_are_fan_triangulated_in_file_order(tmp_path):
    """As pcsel's own parsers did: (p0 p1 p2), (p0 p2 p3), ... face after face, for binary
    PLY (lists of mixed lengths, which trimesh alone cannot read), ASCII PLY and OFF."""
    from pcsel.io import _read_mesh

    ascii_v = "".join(f"{a!r} {b!r} {c!r}\n" for a, b, c in _V12.tolist())
    ascii_f = "".join(f"{len(p)} {' '.join(map(str, p))}\n" for p in _POLYS)
    files = {
        "le.ply": _binary_ply(tmp_path / "le.ply", _V12, _POLYS),
        "be.ply": _binary_ply(tmp_path / "be.ply", _V12, _POLYS, ">"),
        "a.ply": ply(tmp_path / "a.ply", ["format ascii 1.0", "comment by hand", "element vertex 12",
                                         "property double x", "property double y", "property double z",
                                         "element face 6", "property list uchar int vertex_indices"],
                     (ascii_v + ascii_f).encode()),
        "c.off": tmp_path / "c.off",
    }
    (tmp_path / "c.off").write_text("OFF\n# a comment\n12 6 0\n" + ascii_v.replace("\n", "  # v\n", 2)
                                    + "\n" + ascii_f.replace("\n", " 255 0 0\n"))
    for name, path in files.items():
        verts, tris = _read_mesh(path, path.suffix)
        want_v = _V12.astype(np.float32) if name.endswith("e.ply") else _V12
        assert np.array_equal(verts, want_v.astype(np.float64)), name
        assert tris.tolist() == _FAN, name
    # one size of polygon: quads as two triangles each, in order
    quads = _binary_ply(tmp_path / "q.ply", _V12, [[0, 1, 2, 3], [4, 5, 6, 7], [8, 9, 10, 11]])
    assert _read_mesh(quads, ".ply")[1].tolist() == [[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7],
                                                     [8, 9, 10], [8, 10, 11]]


def test_ply_extra_properties_and_elements_change_nothing(tmp_path):
    """Colours, normals, texture coordinates, other face lists, odd list names, edges and
    trailing bytes: trimesh never sees them under names it would act on."""
    from pcsel.io import _read_mesh

    tris = [[0, 1, 2], [1, 2, 3]]
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    rows = b"".join(np.array(p, "<f4").tobytes() + np.array([0.5, 0.5, 0, 0, 1], "<f4").tobytes()
                    + bytes([9, 8, 7]) for p in v)
    faces = b"".join(bytes([3]) + np.array(t, "<u4").tobytes() + bytes([6]) + np.zeros(6, "<f4").tobytes()
                     for t in tris)
    path = ply(tmp_path / "x.ply", ["format binary_little_endian 1.0", "comment TextureFile missing.png",
                                    "element vertex 4", "property float x", "property float y",
                                    "property float z", "property float u", "property float v",
                                    "property float nx", "property float ny", "property float nz",
                                    "property uchar red", "property uchar green", "property uchar blue",
                                    "element face 2", "property list uchar uint vertex_idx",
                                    "property list uchar float texcoord",
                                    "element edge 1", "property int vertex1", "property int vertex2"],
               rows + faces + np.array([0, 1], "<i4").tobytes() + b"\n")
    verts, got = _read_mesh(path, ".ply")
    assert np.array_equal(verts, v) and got.tolist() == tris


def test_obj_keeps_the_files_vertices_and_face_order(tmp_path):
    """Every v line in order (also unreferenced ones) as float64, faces on them in file order:
    texture/normal references, materials, groups and comments change nothing."""
    from pcsel.io import _read_mesh

    path = tmp_path / "m.obj"
    path.write_text("# exported\nmtllib m.mtl\nv 0.1 0 0\nv 1 0 0 # c\nv 0 1 0 1 0 0\nv\t0 0 1\nv 9 9 9\n"
                    "vt 0 0\nvt 1 1\nvn 0 0 1\nvn 1 0 0\ng a\nusemtl red\nf 1/1/1 2/2/1 3/1/1\n"
                    "o b\nusemtl blue\nf 1//2 2//2 4//2\ns off\nusemtl red\nf 4/1 3/2 2/1\n")
    verts, tris = _read_mesh(path, ".obj")
    assert verts.tolist() == [[0.1, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [9, 9, 9]]
    assert tris.tolist() == [[0, 1, 2], [0, 1, 3], [3, 2, 1]]
    comps, _ = read_surface_file(path)
    assert len(comps) == 1 and comps[0].triangles.shape == (3, 3)
    path.write_text("v 0 0 0\nv 2 0 0\nv 2 3 0\nv 0 3 0\nf 1 2 3 4\n")  # quads (Open3D skipped them)
    assert _read_mesh(path, ".obj")[1].tolist() == [[0, 1, 2], [0, 2, 3]]
    assert read_surface_file(path)[0][0].area == pytest.approx(6.0)


def test_stl_corners_are_joined_on_equal_positions(tmp_path):
    """STL stores each facet's corners: they are joined where the positions are equal
    (Open3D joined them only where the facet normals were equal too, so a curved STL was
    one component per triangle), numbered by first appearance."""
    import trimesh

    from pcsel.io import _read_mesh

    sphere = trimesh.creation.icosphere(2)
    for name, kind in (("b.stl", "stl"), ("a.stl", "stl_ascii")):
        path = tmp_path / name
        data = sphere.export(file_type=kind)
        path.write_bytes(data if isinstance(data, bytes) else data.encode())
        comps, _ = read_surface_file(path)
        assert len(comps) == 1 and comps[0].vertices.shape == (162, 3), name
        assert comps[0].area == pytest.approx(sphere.area, rel=1e-6), name
    corners = np.array([[[5, 5, 5], [1, 0, 0], [0, 1, 0]], [[0, 1, 0], [-0.0, 0, 0], [1, 0, 0]]], "<f4")
    path = tmp_path / "o.stl"
    path.write_bytes(b"\0" * 80 + struct.pack("<I", 2) + b"".join(
        np.array([0, 0, 1], "<f4").tobytes() + c.tobytes() + b"\0\0" for c in corners))
    verts, tris = _read_mesh(path, ".stl")
    assert verts.tolist() == [[5, 5, 5], [1, 0, 0], [0, 1, 0], [0, 0, 0]]
    assert tris.tolist() == [[0, 1, 2], [2, 3, 1]]


def test_trimesh_is_imported_on_first_read_and_stays_quiet(tmp_path):
    """pcsel does not import trimesh until a mesh file is read, and what trimesh logs about a
    malformed file (with a traceback) never reaches stderr."""
    import subprocess
    import sys

    stl = tmp_path / "bad_normals.stl"
    stl.write_text("solid s\nfacet normal a b c\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\n"
                   "endloop\nendfacet\nendsolid s\n")
    code = ("import sys, pcsel, pcsel.io\nassert 'trimesh' not in sys.modules\n"
            "comps, _ = pcsel.io.read_surface_file(sys.argv[1])\nassert 'trimesh' in sys.modules\n"
            "print(len(comps))\n")
    r = subprocess.run([sys.executable, "-c", code, str(stl)], capture_output=True, text=True, timeout=120,
                       cwd=Path(__file__).parents[1])
    assert r.returncode == 0 and r.stdout.strip() == "1", (r.stdout, r.stderr[-2000:])
    assert r.stderr == "", r.stderr[-2000:]


def test_a_folder_series_reads_each_file_once_per_run(tmp_path, monkeypatch):
    """Levels and baselines share one read of every frame, in this process or with workers."""
    from pcsel import inputs

    ax = np.arange(16) - 7.5
    x, y, z = np.meshgrid(ax, ax, ax, indexing="ij")
    for i in range(4):
        np.save(tmp_path / f"t{i}.npy", np.exp(-((x - i) ** 2 + y ** 2 + z ** 2) / 12.0).astype(np.float32))
    reads = []
    real = inputs.read_volume
    monkeypatch.setattr(inputs, "read_volume", lambda p, **kw: reads.append(Path(p).name) or real(p, **kw))
    for jobs in (1, 2):
        reads.clear()
        sel = pcsel.select(tmp_path, isovalue=0.3, epsilon=1, jobs=jobs, coarse_points=32, dense_points=128)
        assert sorted(reads) == [f"t{i}.npy" for i in range(4)], (jobs, reads)
        assert "contour-tree" in sel.baselines
