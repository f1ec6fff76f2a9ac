"""Nothing lost, nothing silently wrong on the input side (issue 14: F1, F2, F8-F13, F22, F24).

Every case ends in exactly one of: one ``InputError`` / ``ParameterError`` line naming the file or
parameter (CLI: exit code 1, one ``error:`` line); a note in the results saying what was left out
and why; or the correct result, checked against a reference. ``blob.npy`` is a 24^3 float volume
of two Gaussians (as in the issue); runs use 3 levels and 32 / 128 points to stay fast.
"""

from __future__ import annotations

import json
import os
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import pcsel
from pcsel import InputError, ParameterError
from pcsel.cli import app
from pcsel.io import read_surface_file, read_volume
from pcsel.isosurface import Volume, extract_isosurface

from .conftest import invoke_twice

FAST = dict(coarse_points=32, dense_points=128, cache=None, jobs=1)
CLI_FAST = ["-q", "--coarse-points", "32", "--dense-points", "128", "--jobs", "1"]
runner = CliRunner()


def blob_field(n: int = 24) -> np.ndarray:
    ax = np.arange(n, dtype=np.float64)
    z, y, x = np.meshgrid(ax, ax, ax, indexing="ij")

    def g(c):
        return np.exp(-((x - c[0]) ** 2 + (y - c[1]) ** 2 + (z - c[2]) ** 2) / (2 * 3.5 ** 2))
    return (g((7, 12, 12)) + g((16, 12, 12))).astype(np.float32)


BLOB = blob_field()


def one_line(exc: BaseException) -> str:
    msg = str(exc)
    assert msg and "\n" not in msg, msg
    return msg


def cli_error(result, *names: str) -> str:
    """Exit code 1 and one ``error:`` line naming every one of ``names``, no traceback."""
    out = result.output.strip()
    assert result.exit_code == 1, (result.exit_code, result.output)
    assert out.startswith("error:") and "\n" not in out and "Traceback" not in out, out
    for name in names:
        assert name in out, (name, out)
    return out


def series(folder: Path, n: int = 4) -> Path:
    folder.mkdir(exist_ok=True)
    for i in range(n):
        np.save(folder / f"t{i}.npy", BLOB * np.float32(1 + 0.05 * i))
    return folder


def clouds(folder: Path, names, seed: int = 0) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    for k, name in enumerate(names):
        np.savetxt(folder / name, rng.random((24, 3)) + 0.05 * k)
    return folder


def areas(sel) -> list:
    return [(c.level, c.component, c.area) for c in sel.components]


# ----------------------------------------------------------------------------- F1: bad frames

@pytest.mark.parametrize("case", ["empty", "garbage", "2-D", "4-D", "object", "unreadable", "ply"])
def test_f1_a_bad_frame_of_a_time_series_is_an_error_naming_it(tmp_path, monkeypatch, case):
    folder = series(tmp_path / "series")
    bad, needle = folder / "t1.npy", None
    if case == "empty":
        bad.write_bytes(b"")
        needle = "file is empty"
    elif case == "garbage":
        bad.write_bytes(b"this is no npy file")
        needle = "not a valid .npy array"
    elif case == "2-D":
        np.save(bad, BLOB[0])
        needle = "must be a 3-D array; this one has shape (24, 24)"
    elif case == "4-D":
        np.save(bad, BLOB[None])
        needle = "must be a 3-D array; this one has shape (1, 24, 24, 24)"
    elif case == "object":
        np.save(bad, BLOB.astype(object), allow_pickle=True)
        needle = "pickled Python objects"
    elif case == "unreadable":  # tests run as root, where chmod 000 does not stop reading
        real_open = open

        def deny(file, *a, **k):
            if str(file) == str(bad):
                raise PermissionError(13, "Permission denied", str(file))
            return real_open(file, *a, **k)
        monkeypatch.setattr("builtins.open", deny)
        needle = "Permission denied"
    else:  # a surface file among the volumes
        bad = folder / "t1b.ply"
        bad.write_text("ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
                       "property float z\nend_header\n")
        needle = "a surface file in a folder of volumes"
    with pytest.raises(InputError) as err:
        pcsel.select(folder, isovalue=0.5, epsilon=1, **FAST)
    msg = one_line(err.value)
    assert msg.startswith(f"{bad}:") and needle in msg, msg


def test_f1_cli_names_the_bad_frame_and_other_files_are_noted(tmp_path):
    folder = series(tmp_path / "series")
    np.save(folder / "t2.npy", BLOB[0])
    r = runner.invoke(app, ["select", str(folder), "--isovalue", "0.5", "--epsilon", "1", *CLI_FAST,
                            "--out", str(tmp_path / "o")])
    cli_error(r, str(folder / "t2.npy"), "3-D")
    assert not (tmp_path / "o").exists()
    # files that are neither volumes nor surfaces are left out with a note, never silently
    np.save(folder / "t2.npy", BLOB)
    (folder / "README.txt").write_text("made by hand")
    sel = pcsel.select(folder, isovalue=0.5, epsilon=1, **FAST)
    assert [lv["source"] for lv in sel.levels] == [str(folder / f"t{i}.npy") for i in range(4)]
    assert f"{folder}: left out 1 file that is neither a volume nor a surface: README.txt." in sel.notes


# ----------------------------------------------------------------------------- F2: files + sub-folders, links

def test_f2_files_beside_sub_folders_are_an_error(tmp_path):
    folder = clouds(tmp_path / "levels", ["a0.xyz", "a1.xyz"])
    clouds(folder / "sub", ["b.xyz"])
    with pytest.raises(InputError) as err:
        pcsel.select(folder, epsilon=1, **FAST)
    msg = one_line(err.value)
    assert msg.startswith(f"{folder}: holds both surface files (a0.xyz, a1.xyz) and sub-folders (sub)")


def test_f2_a_link_back_to_the_folder_changes_nothing_and_is_noted(tmp_path):
    folder = clouds(tmp_path / "levels", ["c0.xyz", "c1.xyz", "c2.xyz"])
    plain = pcsel.select(folder, epsilon=1, **FAST)
    os.symlink(".", folder / "loop")
    looped = pcsel.select(folder, epsilon=1, **FAST)
    assert [lv["source"] for lv in looped.levels] == [lv["source"] for lv in plain.levels] == \
        [str(folder / f"c{i}.xyz") for i in range(3)]
    assert areas(looped) == areas(plain) and looped.representatives == plain.representatives
    assert f"{folder}: left out loop: link back to the folder itself (or to a folder containing it)." in looped.notes


# ----------------------------------------------------------------------------- F8, F9: raw layout

def test_f8_dtype_byte_order_wins_over_the_default_and_the_data_is_right(tmp_path):
    path = tmp_path / "v.raw"
    BLOB.astype(">f4").tofile(path)  # x fastest: the array [z, y, x] as it is
    vol = read_volume(path, shape="24,24,24", dtype=">f4")  # byteorder: the default "little"
    assert np.array_equal(vol.data, BLOB) and vol.data.dtype == np.float32
    with pytest.raises(ParameterError) as err:
        pcsel.select(path, shape="24,24,24", dtype="<f4", byteorder="big", levels=3, epsilon=1, **FAST)
    assert one_line(err.value) == ("The 'byteorder' parameter of select must agree with the byte order the "
                                   "'dtype' '<f4' states (little). Got 'big' instead.")
    # the CLI as a user runs it (default --byteorder little), cache on: the levels of the right data
    out = tmp_path / "o"
    r = invoke_twice(runner, ["select", str(path), "--shape", "24,24,24", "--dtype", ">f4", "--levels", "3",
                              "--epsilon", "1", *CLI_FAST, "--out", str(out)])
    assert r.exit_code == 0, r.output
    ref = pcsel.select(BLOB, levels=3, epsilon=1, **FAST)
    doc = json.loads((out / "selection.json").read_text())
    assert [lv["value"] for lv in doc["levels"]] == [lv["value"] for lv in ref.levels]
    assert [lv["components"] for lv in doc["levels"]] == [lv["components"] for lv in ref.levels]
    # F9: the layout is recorded
    p = doc["parameters"]
    assert (p["shape"], p["dtype"], p["byteorder"]) == ([24, 24, 24], "float32", "big")


def test_f9_raw_layout_is_recorded_and_old_files_without_it_still_load(tmp_path):
    path = tmp_path / "v.raw"
    (BLOB * 1000).astype("<u2").tofile(path)
    sel = pcsel.select(path, shape=(24, 24, 24), dtype="uint16", levels=3, epsilon=1, **FAST)
    assert {k: sel.parameters[k] for k in ("shape", "dtype", "byteorder")} == \
        dict(shape=[24, 24, 24], dtype="uint16", byteorder="little")
    arr = pcsel.select(BLOB, levels=3, epsilon=1, **FAST)  # not a raw input: null
    assert {k: arr.parameters[k] for k in ("shape", "dtype", "byteorder")} == \
        dict(shape=None, dtype=None, byteorder=None)
    sel.save(tmp_path / "res")
    loaded = pcsel.Selection.load(tmp_path / "res")
    assert loaded.parameters["shape"] == [24, 24, 24] and loaded.parameters["byteorder"] == "little"
    doc_path = tmp_path / "res" / "selection.json"
    doc = json.loads(doc_path.read_text())
    for key in ("shape", "dtype", "byteorder"):  # written by an older pcsel
        del doc["parameters"][key]
    doc_path.write_text(json.dumps(doc))
    assert "shape" not in pcsel.Selection.load(tmp_path / "res").parameters
    doc["parameters"]["byteorder"] = "middle"
    doc_path.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=r"parameters.byteorder must be .*\"little\".*; got \"middle\""):
        pcsel.Selection.load(tmp_path / "res")


# ----------------------------------------------------------------------------- F10, F11: overflow

def test_f10_values_near_the_float64_limit_give_the_right_surfaces():
    v = (BLOB.astype(np.float64) / BLOB.max() * 2 - 1) * 1.7e308  # -1.7e308 .. 1.7e308: hi - lo overflows
    scaled = v * 2.0 ** -1000  # the same field, exactly scaled: an ordinary range
    big = pcsel.select(v, levels=3, epsilon=1, **FAST)
    ref = pcsel.select(scaled, levels=3, epsilon=1, **FAST)
    assert all(np.isfinite(lv["value"]) for lv in big.levels)
    assert [lv["value"] for lv in big.levels] == [lv["value"] * 2.0 ** 1000 for lv in ref.levels]
    assert areas(big) == areas(ref) and big.representatives == ref.representatives
    iso = big.levels[1]["value"]
    for data in (v, np.where(np.arange(v.size).reshape(v.shape) == 0, np.nan, v)):  # flying edges; masked
        got = extract_isosurface(Volume(data), iso)
        want = extract_isosurface(Volume(data * 2.0 ** -1000), iso * 2.0 ** -1000)
        assert got[0].shape[0] > 0 and np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])


@pytest.mark.parametrize("spacing", ["1e200,1,1", "1e160,1e160,1e160", "1e300,1e300,1e300"])
def test_f11_overflowing_spacing_is_a_parameter_error(tmp_path, spacing):
    np.save(tmp_path / "blob.npy", BLOB)
    r = runner.invoke(app, ["select", str(tmp_path / "blob.npy"), "--spacing", spacing, "--levels", "3",
                            "--epsilon", "1", *CLI_FAST, "--out", str(tmp_path / "o")])
    cli_error(r, "The --spacing parameter of select must be three numbers > 0 and at most 1e+15",
              f"Got '{spacing}' instead.")


def test_f11_spacing_whose_grid_overflows_names_spacing():
    with pytest.raises(ParameterError) as err:
        pcsel.select(BLOB, spacing=(1e14, 1, 1), levels=3, epsilon=1, **FAST)
    assert one_line(err.value) == ("The 'spacing' parameter of select must keep the 24x24x24 grid within +-1e+15 "
                                   "world units (cell areas and squared distances overflow beyond). "
                                   "Got '1e+14,1,1' instead.")
    sel = pcsel.select(BLOB, spacing=(1e6, 1e6, 1e6), levels=3, epsilon=1, **FAST)  # large, fine
    ref = pcsel.select(BLOB, levels=3, epsilon=1, **FAST)
    assert [lv["components"] for lv in sel.levels] == [lv["components"] for lv in ref.levels]
    assert sel.components[0].area == pytest.approx(ref.components[0].area * 1e12, rel=1e-6)
    assert sel.representatives == ref.representatives


# ----------------------------------------------------------------------------- F12, F22: surface files

PCD0 = ("VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 0\nHEIGHT 1\n"
        "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 0\nDATA {}\n")


@pytest.mark.parametrize("mode", ["ascii", "binary"])
def test_f12_pcd_with_no_points_names_the_file(tmp_path, mode):
    folder = clouds(tmp_path / "levels", ["b.xyz"])
    (folder / "a.pcd").write_text(PCD0.format(mode))
    with pytest.raises(InputError) as err:
        pcsel.select(folder, epsilon=1, **FAST)
    assert one_line(err.value) == f"{folder / 'a.pcd'}: the PCD file has no points (POINTS 0)."


def test_f22_points_at_1e308_are_refused_when_read_naming_the_file(tmp_path):
    folder = clouds(tmp_path / "levels", ["b.xyz"])
    np.savetxt(folder / "a.xyz", [[1e308, 0, 0], [-1e308, 0, 0], [0, 1e308, 0]])
    with pytest.raises(InputError) as err:
        read_surface_file(folder / "a.xyz")
    assert one_line(err.value).startswith(f"{folder / 'a.xyz'}: coordinates reach 1e+308; pcsel needs them "
                                          f"within +-1e+15")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no POT warning: nothing reaches the solver
        with pytest.raises(InputError, match="a.xyz: coordinates reach 1e"):
            pcsel.select(folder, epsilon=1, **FAST)


# ----------------------------------------------------------------------------- F13: unreadable folders

@pytest.mark.parametrize("which", ["input", "level"])
def test_f13_unreadable_folder_names_the_folder(tmp_path, monkeypatch, which):
    folder = tmp_path / "levels"
    for k in range(2):
        clouds(folder / f"l{k}", ["a.xyz"], seed=k)
    denied = folder if which == "input" else folder / "l1"
    real = Path.iterdir

    def iterdir(self):
        if self == denied:
            raise PermissionError(13, "Permission denied", str(self))
        return real(self)
    monkeypatch.setattr(Path, "iterdir", iterdir)
    with pytest.raises(InputError) as err:
        pcsel.select(folder, epsilon=1, **FAST)
    assert one_line(err.value) == f"{denied}: cannot read the folder (Permission denied)."
    r = runner.invoke(app, ["select", str(folder), "--epsilon", "1", *CLI_FAST, "--out", str(tmp_path / "o")])
    cli_error(r, str(denied), "Permission denied")


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0, reason="root reads any folder")
def test_f13_really_unreadable_folder(tmp_path):
    folder = clouds(tmp_path / "levels", ["a.xyz", "b.xyz"])
    folder.chmod(0)
    try:
        with pytest.raises(InputError, match="cannot read"):
            pcsel.select(folder, epsilon=1, **FAST)
    finally:
        folder.chmod(0o755)


# ----------------------------------------------------------------------------- F24: dropped or accepted silently

def test_f24_ply_face_with_two_indices_is_dropped_with_a_note(tmp_path):
    folder = tmp_path / "levels"
    folder.mkdir()
    for k in range(2):
        (folder / f"m{k}.ply").write_text(
            "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
            "element face 2\nproperty list uchar int vertex_indices\nend_header\n"
            f"0 0 {k}\n1 0 {k}\n0 1 {k}\n1 1 {k}\n3 0 1 2\n2 2 3\n")
    notes: list = []
    comps, _ = read_surface_file(folder / "m0.ply", 0.0, notes)
    assert notes == [f"{folder / 'm0.ply'}: 1 face with fewer than 3 vertices dropped (a face needs 3 or more)."]
    assert comps[0].triangles.tolist() == [[0, 1, 2]]
    sel = pcsel.select(folder, epsilon=1, **FAST)
    assert sum("fewer than 3 vertices dropped" in n for n in sel.notes) == 2
    (tmp_path / "m.off").write_text("OFF\n4 2 0\n0 0 0\n1 0 0\n0 1 0\n1 1 0\n3 0 1 2\n2 2 3\n")
    (tmp_path / "m.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3 4\nf 3 4\n")
    for name, tris in (("m.off", [[0, 1, 2]]), ("m.obj", [[0, 1, 2], [2, 3, 0]])):
        notes = []
        comps, _ = read_surface_file(tmp_path / name, 0.0, notes)
        assert comps[0].triangles.tolist() == tris
        assert notes == [f"{tmp_path / name}: 1 face with fewer than 3 vertices dropped (a face needs 3 or more)."]


def test_f24_xyz_line_with_two_numbers_names_the_file_and_line(tmp_path):
    folder = clouds(tmp_path / "levels", ["b.xyz"])
    (folder / "a.xyz").write_text("0 0 0\n1 0 0 # a comment\n\n1 2\n0 1 0\n")
    with pytest.raises(InputError) as err:
        pcsel.select(folder, epsilon=1, **FAST)
    assert one_line(err.value) == f"{folder / 'a.xyz'}: line 4 has 2 values ('1 2'); every .xyz line needs x y z."
    (folder / "a.xyz").write_text("0 0 0 9 9 9\n1 0 0\n# no more\n0 1 0\n")  # extra columns: normals, colours
    comps, _ = read_surface_file(folder / "a.xyz")
    assert comps[0].vertices.tolist() == [[0, 0, 0], [1, 0, 0], [0, 1, 0]]


def test_f24_npy_longer_than_its_header_says(tmp_path):
    path = tmp_path / "v.npy"
    np.save(path, BLOB)
    with open(path, "ab") as fh:
        np.save(fh, BLOB)  # a second array appended: np.load would read only the first
    with pytest.raises(InputError) as err:
        read_volume(path)
    assert one_line(err.value).startswith(f"{path}: the .npy file is longer than its header says")
    folder = series(tmp_path / "series")
    shutil.copy(path, folder / "t1.npy")
    with pytest.raises(InputError, match=r"t1.npy: the .npy file is longer than its header says"):
        pcsel.select(folder, isovalue=0.5, epsilon=1, **FAST)


@pytest.mark.parametrize("pixdim", [(0.0, 1.0, 1.0), (1.0, -2.0, 1.0)])
def test_f24_nifti_zero_or_negative_pixdim_is_refused(tmp_path, pixdim):
    nib = pytest.importorskip("nibabel")
    img = nib.Nifti1Image(BLOB, np.eye(4))
    img.header["pixdim"][1:4] = pixdim
    path = tmp_path / "v.nii"
    nib.save(img, str(path))
    with pytest.raises(InputError) as err:
        read_volume(path)
    assert one_line(err.value) == (f"{path}: the header's voxel spacing {pixdim} is not three numbers > 0; "
                                   f"give 'spacing'.")
    assert read_volume(path, spacing="1,2,3").spacing == (1.0, 2.0, 3.0)  # the user's spacing: fine


def test_f24_level_values_from_names_with_signs_and_decimals(tmp_path):
    folder = clouds(tmp_path / "levels", ["t0.5.xyz", "t-1.xyz", "t0.25.xyz", "t1.xyz", "t0.xyz"])
    sel = pcsel.select(folder, epsilon=1, **FAST)
    assert [(lv["value"], Path(lv["source"]).name) for lv in sel.levels] == [
        (-1.0, "t-1.xyz"), (0.0, "t0.xyz"), (0.25, "t0.25.xyz"), (0.5, "t0.5.xyz"), (1.0, "t1.xyz")]
    dashed = clouds(tmp_path / "dashed", ["frame-2.xyz", "frame-1.xyz", "frame-10.xyz"])  # a separator
    assert [lv["value"] for lv in pcsel.select(dashed, epsilon=1, **FAST).levels] == [1.0, 2.0, 10.0]


def test_f24_duplicate_level_values_name_both_files(tmp_path):
    folder = series(tmp_path / "series", 3)
    shutil.copy(folder / "t1.npy", folder / "t01.npy")
    with pytest.raises(InputError) as err:
        pcsel.select(folder, isovalue=0.5, epsilon=1, **FAST)
    assert one_line(err.value).startswith(f"{folder / 't1.npy'} and {folder / 't01.npy'}: both names give the "
                                          f"level value 1")


def test_f24_isovalues_with_an_empty_item_name_isovalues():
    with pytest.raises(ParameterError) as err:
        pcsel.select(BLOB, isovalues="0.3,,0.5", epsilon=1, **FAST)
    assert one_line(err.value) == ("The 'isovalues' parameter of select must be finite numbers. "
                                   "Got '0.3,,0.5' instead.")


def test_f24_cli_isovalues_with_an_empty_item_is_refused(tmp_path):
    np.save(tmp_path / "blob.npy", BLOB)
    r = runner.invoke(app, ["select", str(tmp_path / "blob.npy"), "--isovalues", "0.3,,0.5", "--epsilon", "1",
                            *CLI_FAST, "--out", str(tmp_path / "o")])
    assert r.exit_code in (1, 2) and "isovalues" in r.output and "Traceback" not in r.output, r.output


def test_f24_mixed_frame_dtypes_are_noted(tmp_path):
    folder = series(tmp_path / "series", 3)
    np.save(folder / "t1.npy", (BLOB * 200).astype(np.uint8))
    out = tmp_path / "o"
    r = invoke_twice(runner, ["select", str(folder), "--isovalue", "0.5", "--epsilon", "1", *CLI_FAST,
                              "--out", str(out)])  # the note is cached with the level: the warm run has it too
    assert r.exit_code == 0, r.output
    note = (f"{folder / 't1.npy'}: dtype uint8, unlike the series' first volume (float32); the one isovalue "
            f"0.5 is applied to its values as they are.")
    assert note in json.loads((out / "selection.json").read_text())["notes"]
    assert "note:" in r.output and "dtype uint8" in r.output


def test_f24_masked_array_keeps_its_mask_as_nan(tmp_path):
    mask = np.zeros(BLOB.shape, bool)
    mask[:, :, 12:] = True  # the second Gaussian's half
    masked = np.ma.array(BLOB, mask=mask)
    sel = pcsel.select(masked, levels=3, epsilon=1, **FAST)
    ref = pcsel.select(np.where(mask, np.float32(np.nan), BLOB), levels=3, epsilon=1, **FAST)
    plain = pcsel.select(BLOB, levels=3, epsilon=1, **FAST)
    assert areas(sel) == areas(ref) != areas(plain)
    assert (f"<array>: {mask.sum()} of {mask.size} voxels are masked (numpy masked array); the mask is kept: "
            f"they are read as NaN, so no surface passes through a cell that touches one.") in sel.notes
    series_sel = pcsel.select([masked, np.ma.array(BLOB * 1.1, mask=mask)], isovalue=0.5, epsilon=1, **FAST)
    assert any(n.startswith("<volume 1>: ") and "masked (numpy masked array)" in n for n in series_sel.notes)
