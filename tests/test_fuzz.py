"""Fuzz targets for every file reader (hypothesis over bytes; issue 6).

Each target writes hypothesis-made bytes -- random, or a valid file of the
format with bytes flipped, inserted, deleted or the file cut short -- and
reads it back with the public reader. The only acceptable outcomes are a
result or a one-line :class:`PcselError`: never another exception, never a
hang, never an allocation sized by a lying header.

CI runs a few examples per reader (profile ``pcsel-ci``); fuzz longer with
``HYPOTHESIS_PROFILE=long .venv/bin/python -m pytest tests/test_fuzz.py``. Inputs that
crashed a reader are kept in ``tests/fuzz/crashers`` (see tests/test_inputs.py).
"""

from __future__ import annotations

import io
import json
import os
import struct
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import pcsel
from pcsel import PcselError
from pcsel.io import read_surface_file, read_volume, write_ply

settings.register_profile("pcsel-ci", max_examples=8, deadline=None, derandomize=True,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
settings.register_profile("long", max_examples=300, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
FUZZ = settings(settings.get_profile(os.environ.get("HYPOTHESIS_PROFILE", "pcsel-ci")),
                max_examples=max(settings.get_profile(os.environ.get("HYPOTHESIS_PROFILE", "pcsel-ci")).max_examples * 3, 24))

#: Readers refuse volumes above this during fuzzing (a lying header must not allocate).
FUZZ_MEMORY = "64M"


# ----------------------------------------------------------------------------- seeds: valid files

def _vol() -> np.ndarray:
    ax = np.arange(6, dtype=np.float32) - 2.5
    x, y, z = np.meshgrid(ax, ax, ax, indexing="ij")
    return np.sqrt(x * x + y * y + z * z)


def _npy() -> bytes:
    buf = io.BytesIO()
    np.save(buf, _vol())
    return buf.getvalue()


def _npz(compress: bool) -> bytes:
    buf = io.BytesIO()
    (np.savez_compressed if compress else np.savez)(buf, _vol())
    return buf.getvalue()


def _nrrd() -> bytes:
    header = b"NRRD0004\ntype: float\ndimension: 3\nsizes: 6 6 6\nencoding: raw\nendian: little\n" \
             b"spacings: 1 1 1\n\n"
    return header + _vol().astype("<f4").tobytes()


def _nifti() -> bytes:
    nib = pytest.importorskip("nibabel")
    img = nib.Nifti1Image(_vol(), np.eye(4))
    return img.to_bytes()


def _vti() -> bytes:
    vol = _vol()
    data = " ".join(f"{v:.3f}" for v in vol.ravel())
    return (f'<?xml version="1.0"?>\n<VTKFile type="ImageData" version="0.1" byte_order="LittleEndian">\n'
            f'<ImageData WholeExtent="0 5 0 5 0 5" Origin="0 0 0" Spacing="1 1 1">\n<Piece Extent="0 5 0 5 0 5">\n'
            f'<PointData Scalars="f"><DataArray type="Float32" Name="f" format="ascii">{data}</DataArray>'
            f'</PointData>\n</Piece>\n</ImageData>\n</VTKFile>\n').encode()


_V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
_T = np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]])


def _ply_binary() -> bytes:
    with tempfile.TemporaryDirectory() as d:
        write_ply(Path(d) / "m.ply", _V, _T)
        return (Path(d) / "m.ply").read_bytes()


def _ply_ascii() -> bytes:
    head = "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n" \
           "element face 4\nproperty list uchar int vertex_indices\nend_header\n"
    return (head + "".join(f"{a} {b} {c}\n" for a, b, c in _V) + "".join(f"3 {a} {b} {c}\n" for a, b, c in _T)).encode()


def _obj() -> bytes:
    return ("".join(f"v {a} {b} {c}\n" for a, b, c in _V) + "".join(f"f {a+1} {b+1} {c+1}\n" for a, b, c in _T)).encode()


def _off() -> bytes:
    return ("OFF\n4 4 0\n" + "".join(f"{a} {b} {c}\n" for a, b, c in _V)
            + "".join(f"3 {a} {b} {c}\n" for a, b, c in _T)).encode()


def _stl() -> bytes:
    out = bytearray(b"\0" * 80 + struct.pack("<I", len(_T)))
    for tri in _T:
        out += struct.pack("<3f", 0, 0, 0) + b"".join(struct.pack("<3f", *_V[i]) for i in tri) + b"\0\0"
    return bytes(out)


def _pcd() -> bytes:
    head = "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 4\nHEIGHT 1\n" \
           "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 4\nDATA ascii\n"
    return (head + "".join(f"{a} {b} {c}\n" for a, b, c in _V)).encode()


def _xyz() -> bytes:
    return "".join(f"{a} {b} {c}\n" for a, b, c in _V).encode()


def _cloud_npy() -> bytes:
    buf = io.BytesIO()
    np.save(buf, _V)
    return buf.getvalue()


VOLUME_SEEDS = {".npy": _npy, ".npz": lambda: _npz(False), ".raw": lambda: _vol().tobytes(),
                ".nrrd": _nrrd, ".nii": _nifti, ".vti": _vti}
SURFACE_SEEDS = {".ply": _ply_binary, ".obj": _obj, ".off": _off, ".stl": _stl, ".pcd": _pcd, ".xyz": _xyz,
                 ".npy": _cloud_npy}


# ----------------------------------------------------------------------------- mutations

@st.composite
def mutated(draw, seed: bytes):
    """``seed`` with a few random edits, or random bytes, or a prefix of ``seed``."""
    kind = draw(st.sampled_from(["edit", "edit", "truncate", "random", "header-number"]))
    data = bytearray(seed)
    if kind == "random":
        return draw(st.binary(max_size=512))
    if kind == "truncate":
        return bytes(data[: draw(st.integers(0, max(len(data) - 1, 0)))])
    if kind == "header-number":  # the lies that matter: counts, sizes and shapes
        text = bytes(data[:400])
        digits = [i for i, ch in enumerate(text) if chr(ch).isdigit()]
        if digits:
            i = draw(st.sampled_from(digits))
            big = str(draw(st.sampled_from([0, 1, 7, 2**31, 2**32 + 3, 10**12, 10**18]))).encode()
            data[i:i + 1] = big
        return bytes(data)
    for _ in range(draw(st.integers(1, 6))):
        op = draw(st.sampled_from(["flip", "insert", "delete"]))
        pos = draw(st.integers(0, max(len(data) - 1, 0)))
        if op == "flip" and data:
            data[pos] = draw(st.integers(0, 255))
        elif op == "insert":
            data[pos:pos] = draw(st.binary(min_size=1, max_size=16))
        elif data:
            del data[pos:pos + draw(st.integers(1, 16))]
    return bytes(data)


def _write(tmp: Path, name: str, data: bytes) -> Path:
    path = tmp / name
    path.write_bytes(data)
    return path


def _documented(fn, *args, **kw):
    try:
        return fn(*args, **kw)
    except PcselError as exc:
        assert str(exc) and "\n" not in str(exc), str(exc)
        return None


# ----------------------------------------------------------------------------- targets

def test_seeds_are_valid_files(tmp_path):
    for suffix, make in VOLUME_SEEDS.items():
        kw = dict(shape="6,6,6", dtype="float32") if suffix == ".raw" else {}
        vol = read_volume(_write(tmp_path, "v" + suffix, make()), **kw)
        assert vol.data.shape == (6, 6, 6), suffix
    for suffix, make in SURFACE_SEEDS.items():
        comps, _ = read_surface_file(_write(tmp_path, "s" + suffix, make()))
        assert comps and comps[0].vertices.shape[0] >= 3, suffix


@pytest.mark.parametrize("suffix", sorted(VOLUME_SEEDS))
def test_fuzz_volume_readers(suffix):
    seed = VOLUME_SEEDS[suffix]()

    @FUZZ
    @given(data=mutated(seed))
    def target(data):
        with tempfile.TemporaryDirectory() as d:
            path = _write(Path(d), "fuzz" + suffix, data)
            kw = dict(shape="6,6,6", dtype="float32") if suffix == ".raw" else {}
            vol = _documented(read_volume, path, max_memory=FUZZ_MEMORY, **kw)
            if vol is not None:
                assert vol.data.ndim == 3
                _documented(pcsel.select, vol, levels=2, epsilon=1, coarse_points=16, dense_points=32,
                            cache=None, jobs=1)

    target()


@pytest.mark.parametrize("suffix", sorted(SURFACE_SEEDS))
def test_fuzz_surface_readers(suffix):
    seed = SURFACE_SEEDS[suffix]()

    @FUZZ
    @given(data=mutated(seed))
    def target(data):
        with tempfile.TemporaryDirectory() as d:
            path = _write(Path(d), "fuzz" + suffix, data)
            got = _documented(read_surface_file, path)
            if got is not None:
                for comp in got[0]:
                    assert np.isfinite(comp.vertices).all()
                    if comp.triangles.size:
                        assert comp.triangles.min() >= 0 and comp.triangles.max() < comp.vertices.shape[0]

    target()


@pytest.mark.filterwarnings("ignore:Duplicate name")
def test_fuzz_npz_members():
    """Zip containers: several members, lying sizes, nested names, objects."""
    @FUZZ
    @given(names=st.lists(st.sampled_from(["arr_0.npy", "a.npy", "x", "../evil.npy", "d/"]), max_size=3),
           payload=mutated(_npy()), compress=st.booleans())
    def target(names, payload, compress):
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / "fuzz.npz"
            with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED) as zf:
                for name in names:
                    zf.writestr(name, payload)
            _documented(read_volume, path, max_memory=FUZZ_MEMORY)

    target()


def test_fuzz_results_folder(tmp_path):
    """Selection.load on a results folder whose selection.json is mutated."""
    sel = pcsel.select([_V, _V + 0.1, _V + 0.3], epsilon=0.05, coarse_points=8, dense_points=8, cache=None, jobs=1)
    sel.save(tmp_path / "res")
    good = (tmp_path / "res" / "selection.json").read_bytes()

    @FUZZ
    @given(data=mutated(good))
    def target(data):
        (tmp_path / "res" / "selection.json").write_bytes(data)
        _documented(pcsel.Selection.load, tmp_path / "res")

    target()
    json.loads(good)


# ----------------------------------------------------------------------------- seeded mutations of mesh files

def _ply_mixed(endian: str) -> bytes:
    """Binary PLY with triangles and quads (lists of two lengths: pcsel's own pass reads it)."""
    fmt = "binary_little_endian" if endian == "<" else "binary_big_endian"
    faces = [[0, 1, 2], [0, 1, 2, 3], [1, 2, 3]]
    head = (f"ply\nformat {fmt} 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
            f"property uchar red\nelement face 3\nproperty list uchar int vertex_indices\nend_header\n")
    return (head.encode() + b"".join(np.asarray(v, endian + "f4").tobytes() + b"\x07" for v in _V)
            + b"".join(bytes([len(f)]) + np.asarray(f, endian + "i4").tobytes() for f in faces))


def _stl_ascii() -> bytes:
    facets = "".join("facet normal 0 0 1\nouter loop\n" + "".join(f"vertex {a} {b} {c}\n" for a, b, c in _V[t])
                     + "endloop\nendfacet\n" for t in _T)
    return f"solid s\n{facets}endsolid s\n".encode()


MESH_SEEDS = {
    ".ply": [_ply_binary, _ply_ascii, lambda: _ply_mixed("<"), lambda: _ply_mixed(">")],
    ".off": [_off, lambda: b"OFF # c\n4 2 0\n" + b"".join(b"%g %g %g 1 1 1\n" % tuple(v) for v in _V)
             + b"4 0 1 2 3 # quad\n3 1 2 3\n"],
    ".obj": [_obj, lambda: b"mtllib x.mtl\n" + b"".join(b"v %g %g %g\n" % tuple(v) for v in _V)
             + b"vt 0 0\nvn 0 0 1\nusemtl a\nf 1/1/1 2/1/1 3/1/1 4/1/1\ng b\nf -3//1 -2//1 -1//1\n"],
    ".stl": [_stl, _stl_ascii],
}


def _mutate(rng: np.random.Generator, data: bytes) -> bytes:
    """``data`` cut short, replaced by random bytes, with a header number made a lie, or with
    a few bytes flipped, inserted (often digits, signs, separators), deleted or repeated."""
    out = bytearray(data)
    kind = rng.integers(6)
    if kind == 0:
        return bytes(out[: rng.integers(0, len(out))])
    if kind == 1:
        return rng.integers(0, 256, rng.integers(0, 512), dtype=np.uint8).tobytes()
    if kind == 2:
        digits = [i for i, ch in enumerate(out[:400]) if chr(ch).isdigit()]
        if digits:
            i = int(rng.choice(digits))
            out[i:i + 1] = str(int(rng.choice([0, 1, 2, 4, 5, 255, 256, 2**31, 2**32 + 3, 10**12]))).encode()
        return bytes(out)
    for _ in range(rng.integers(1, 8)):
        pos = int(rng.integers(0, max(len(out), 1)))
        op = rng.integers(4)
        if op == 0 and out:
            out[pos] = int(rng.integers(256))
        elif op == 1:
            out[pos:pos] = bytes(rng.choice(list(b"0123456789 \n-.e#/vfnan"), rng.integers(1, 12)).tolist())
        elif op == 2:
            del out[pos:pos + int(rng.integers(1, 16))]
        elif out:
            j = int(rng.integers(0, len(out)))
            out[pos:pos] = out[j:j + int(rng.integers(1, 40))]
    return bytes(out)


@pytest.mark.parametrize("suffix", sorted(MESH_SEEDS))
def test_mesh_readers_on_seeded_mutations(suffix, tmp_path):
    """200 mutated files per mesh format (seeded, so every run reads the same files): each is
    a valid result or one InputError line naming the file -- never another exception. trimesh
    is pure numpy (no segfault to guard against), so they are read in this process."""
    rng = np.random.default_rng(sum(map(ord, suffix)))
    seeds = [make() for make in MESH_SEEDS[suffix]]
    path = tmp_path / ("fuzz" + suffix)
    results = 0
    for i in range(200):
        path.write_bytes(_mutate(rng, seeds[i % len(seeds)]))
        try:
            comps, _ = read_surface_file(path)
        except PcselError as exc:
            msg = str(exc)
            assert str(path) in msg and "\n" not in msg, msg
            continue
        results += 1
        for comp in comps:
            assert np.isfinite(comp.vertices).all()
            if comp.triangles.size:
                assert comp.triangles.min() >= 0 and comp.triangles.max() < comp.vertices.shape[0]
    assert 0 < results < 200  # the mutations reach the readers both ways
