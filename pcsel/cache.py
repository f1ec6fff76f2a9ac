"""The stage cache: every stage result computed once, kept, and reused.

One cache is one folder (or an fsspec URL such as ``s3://bucket/pcsel``)
that any number of runs, processes and machines may share. Each *entry* is
the result of one stage call, addressed by a key::

    key = hash(stage name, stage version, code fingerprint, stage inputs)

- the *stage inputs* are the stage's own parameters and the fingerprints of
  its inputs: a content hash of the input volume / files (computed once per
  input by :func:`fingerprint_input`), or the key of the entry that produced
  an input (a level's clouds are named by the key of their entry, so a
  distance table or a transport plan never re-hashes its clouds);
- the *code fingerprint* hashes the source of the modules the stage runs and
  the versions of the libraries it calls, so an edited stage never serves a
  stale result; the explicit :data:`STAGE_VERSIONS` bump does the same by
  hand;
- arguments that don't change the result (``jobs``, ``progress``,
  ``scheduler``) are never in a key.

Layout of a cache::

    <root>/<stage>/<kk>/<key>.json    manifest, written last (the completion flag)
    <root>/<stage>/<kk>/<key>.zarr/   the entry's arrays, if any (ragged data in CSR layout)

An entry with only scalars (a deviation, a path's segments) is its manifest.
The manifest holds the entry's small values, a BLAKE2 checksum of every
array, and a BLAKE2 checksum of itself (:func:`manifest_checksum`: stage,
key, version, values and array specs). Publishing is atomic: on a local
folder the arrays are written to a temporary folder renamed into place, then
the manifest is written to a temporary file renamed into place; on an fsspec
URL the manifest is uploaded last. A reader trusts an entry only when its
manifest parses, matches its own checksum, its values are an object of
finite numbers and every array's checksum matches: a corrupted or truncated
entry is dropped with a :class:`CacheWarning` and recomputed -- never a
crash, never a wrong result. Concurrent writers of one key write identical
bytes (every stage is deterministic), so the first rename wins and the
others are discarded.

Typical use::

    cache = check_cache("cache/")               # None | str | Path | Cache -> Cache or None
    entry = cache.load("plan", key)             # None on a miss (or a dropped corrupt entry)
    cache.store("plan", key, arrays={...}, values={...})
"""

from __future__ import annotations

import hashlib
import inspect
import json
import math
import os
import re
import shutil
import tempfile
import time
import uuid
import warnings
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import ParameterError
from .stages import STAGES as _REGISTRY

__all__ = [
    "COMPUTED",
    "ENV_VAR",
    "STAGES",
    "STAGE_VERSIONS",
    "Cache",
    "CacheWarning",
    "Entry",
    "Reuse",
    "check_cache",
    "check_manifest",
    "default_location",
    "fingerprint_array",
    "fingerprint_bytes",
    "fingerprint_path",
    "fingerprint_volume",
    "manifest_checksum",
    "parse_age",
    "stage_key",
]

#: Environment variable naming the default cache location.
ENV_VAR = "PCSEL_CACHE"

#: Explicit version of every stage (derived from the registry, :data:`pcsel.stages.STAGES`).
STAGE_VERSIONS: dict[str, int] = {name: st.version for name, st in _REGISTRY.items()}

#: Stages in display order.
STAGES = tuple(_REGISTRY)

#: Stage computations done in this process (stage -> count); tests read it.
COMPUTED: Counter = Counter()


class CacheWarning(UserWarning):
    """A cache entry was unreadable (corrupted, truncated) and is recomputed."""


# ----------------------------------------------------------------------------- hashing

def fingerprint_bytes(*chunks: bytes) -> str:
    """BLAKE2b-160 hex digest of the concatenated chunks."""
    h = hashlib.blake2b(digest_size=20)
    for c in chunks:
        h.update(c)
    return h.hexdigest()


def fingerprint_array(arr: np.ndarray) -> str:
    """Content hash of an array: dtype, shape and bytes."""
    a = np.ascontiguousarray(arr)
    return fingerprint_bytes(f"{a.dtype.str}{a.shape}".encode(), a.reshape(-1).view(np.uint8).data if a.size else b"")


def fingerprint_volume(volume) -> str:
    """Content hash of a :class:`~pcsel.isosurface.Volume`: data, spacing, origin, axes."""
    meta = json.dumps([list(map(float, volume.spacing)), list(map(float, volume.origin)), volume.axes])
    return fingerprint_bytes(b"volume", meta.encode(), fingerprint_array(volume.data).encode())


def fingerprint_path(path) -> str:
    """Content hash of a file, or of every file under a folder (relative names + bytes)."""
    p = Path(path)
    h = hashlib.blake2b(digest_size=20)
    files = [p] if p.is_file() else sorted(q for q in p.rglob("*") if q.is_file())
    for f in files:
        # os.fsencode: a name that is not UTF-8 (surrogate escapes) hashes as its bytes on disk
        h.update(os.fsencode(str(f.relative_to(p) if f != p else f.name)) + b"\0")
        with open(f, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 22), b""):
                h.update(block)
    return h.hexdigest()


def _canonical(obj):
    """JSON-able canonical form of a key's parts (floats exact via repr)."""
    if isinstance(obj, Mapping):
        return {str(k): _canonical(v) for k, v in sorted(obj.items())}
    if isinstance(obj, (list, tuple)):
        return [_canonical(v) for v in obj]
    if isinstance(obj, (bool, str)) or obj is None:
        return obj
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return repr(float(obj))
    if isinstance(obj, np.ndarray):
        return "array:" + fingerprint_array(obj)
    raise TypeError(f"cannot put a {type(obj).__name__} in a cache key")


_CODE_FP: dict[str, str] = {}


def code_fingerprint(stage: str) -> str:
    """Hash of the source of the modules a stage runs and of its libraries' versions (memoized)."""
    if stage not in _CODE_FP:
        import importlib

        parts = []
        for name in _REGISTRY[stage].code:
            try:
                mod = importlib.import_module(name)
                parts.append(name + "\0" + inspect.getsource(mod))
            except (ImportError, OSError, TypeError):
                parts.append(name + "\0<absent>")
        for lib in _REGISTRY[stage].libs:
            try:
                parts.append(lib + "\0" + str(importlib.import_module(lib).__version__))
            except (ImportError, AttributeError):
                parts.append(lib + "\0<absent>")
        _CODE_FP[stage] = fingerprint_bytes(*(p.encode() for p in parts))
    return _CODE_FP[stage]


def code_fingerprints() -> dict[str, str]:
    """Code fingerprint of every stage, computed now (pcsel.pipeline calls it at import, so the
    keys describe the code this process runs even if the files change on disk later)."""
    return {stage: code_fingerprint(stage) for stage in STAGES}


def stage_key(stage: str, /, **inputs) -> str:
    """Key of one stage call: stage name + stage version + code fingerprint + inputs."""
    if stage not in STAGE_VERSIONS:
        raise ValueError(f"unknown cache stage {stage!r}")
    doc = json.dumps(dict(stage=stage, version=STAGE_VERSIONS[stage], code=code_fingerprint(stage),
                          inputs=_canonical(inputs)), sort_keys=True, separators=(",", ":"))
    return fingerprint_bytes(doc.encode())


# ----------------------------------------------------------------------------- reuse report

@dataclass
class Reuse:
    """Per-stage counts of reused and computed entries in one run (or several)."""

    reused: Counter = field(default_factory=Counter)
    computed: Counter = field(default_factory=Counter)

    def add(self, stage: str, *, reused: int = 0, computed: int = 0) -> None:
        self.reused[stage] += reused
        self.computed[stage] += computed

    def merge(self, other: Reuse) -> None:
        self.reused.update(other.reused)
        self.computed.update(other.computed)

    def total(self, stage: str) -> int:
        return self.reused[stage] + self.computed[stage]

    def summary(self) -> str:
        """One line: ``levels 32/32 reused, clouds 64/64, ...`` (stages that ran)."""
        parts = [f"{s} {self.reused[s]}/{self.total(s)}" for s in STAGES if self.total(s)]
        return ("reused " + ", ".join(parts)) if parts else "nothing to reuse"


# ----------------------------------------------------------------------------- the cache

@dataclass(frozen=True)
class Entry:
    """A cache entry read back: its arrays and its small JSON values."""

    arrays: dict
    values: dict


def default_location() -> str:
    """``$PCSEL_CACHE`` if set, else ``./cache``."""
    return os.environ.get(ENV_VAR) or "cache"


def check_cache(cache) -> Cache | None:
    """Normalise the ``cache`` argument: ``None``/``False`` -> no cache; ``True`` -> the default
    location; a str, Path or URL -> a :class:`Cache` there; a :class:`Cache` as it is."""
    if cache is None or cache is False:
        return None
    if cache is True:
        return Cache(default_location())
    if isinstance(cache, Cache):
        return cache
    if isinstance(cache, (str, os.PathLike)):
        if not str(cache).strip():
            raise ParameterError("The 'cache' parameter of select must be a folder or URL. Got '' instead.")
        return Cache(os.fspath(cache))
    raise ParameterError(f"The 'cache' parameter of select must be None, a folder, a URL or a Cache. "
                         f"Got {cache!r} instead.")


_WRITE_FAILED: set = set()
_NO_CHECKSUM: set = set()

_URL = re.compile(r"^[a-zA-Z][a-zA-Z0-9+.-]*://")


@dataclass(frozen=True)
class Cache:
    """A stage cache in a local folder or at an fsspec URL (picklable: just its location).

    Parameters
    ----------
    location : str
        A folder (created on first write), or a URL fsspec understands
        (``s3://...``, ``gcs://...``, ``file:///...``; needs ``fsspec`` and
        the protocol's package).
    """

    location: str

    def __post_init__(self):
        """Refuse a location this cache could only misread, before anything is written (one line)."""
        loc = self.location
        if "::" in loc:  # fsspec (and zarr) read "a::b" as a chained URL: never a plain folder name
            raise ParameterError(f"The 'cache' parameter must be a folder or one URL like 's3://bucket/pcsel'. "
                                 f"Got {loc!r} instead ('::' chains fsspec URLs, which pcsel does not take).")
        if self.is_url:
            try:
                import fsspec
            except ImportError:
                raise ParameterError(f"The 'cache' parameter {loc!r} is a URL: it needs fsspec "
                                     "(pip install 'pcsel[dask]' or pip install fsspec).") from None
            try:
                fsspec.get_filesystem_class(loc.split("://", 1)[0])
            except (ValueError, ImportError) as exc:
                raise ParameterError(f"The 'cache' parameter must be a folder or a URL fsspec can open. Got "
                                     f"{loc!r} instead ({_one_line(exc)}).") from None

    # -------------------------------------------------------------- paths
    @property
    def is_url(self) -> bool:
        return bool(_URL.match(self.location))

    @property
    def root(self) -> str:
        return self.location.rstrip("/") if self.is_url else os.path.abspath(self.location)

    def _fs(self):
        try:
            import fsspec
        except ImportError:
            raise ParameterError(f"The cache {self.location!r} is a URL: it needs fsspec "
                                 "(pip install 'pcsel[dask]' or pip install fsspec).") from None
        fs, _ = fsspec.core.url_to_fs(self.location)
        return fs

    def _base(self, stage: str, key: str) -> str:
        return f"{self.root}/{stage}/{key[:2]}/{key}"

    # -------------------------------------------------------------- read
    def load(self, stage: str, key: str) -> Entry | None:
        """The entry of ``key``, or None on a miss. A damaged entry is dropped, warned, and a miss.

        Damaged means anything short of a manifest that parses, names this entry, matches its own
        checksum (:func:`manifest_checksum`: stage, key, version, values and array specs), whose
        values are an object holding only finite numbers, and whose every array matches its
        checksum."""
        base = self._base(stage, key)
        try:
            raw = self._read_bytes(base + ".json")
        except (FileNotFoundError, NotADirectoryError):
            return None
        except OSError as exc:
            return self._damaged(stage, key, f"manifest unreadable ({exc})")
        try:
            manifest = json.loads(raw.decode("utf-8"))
            if isinstance(manifest, dict) and "checksum" not in manifest and "key" in manifest:
                return self._unverifiable(stage, key)
            check_manifest(manifest, stage, key)
            specs = manifest["arrays"]
            arrays = self._read_arrays(base + ".zarr", specs) if specs else {}
            entry = Entry(arrays, manifest["values"])
        except Exception as exc:  # noqa: BLE001 -- any failure to read back is damage, never a crash
            return self._damaged(stage, key, f"{type(exc).__name__}: {exc}")
        return entry

    def _read_arrays(self, zpath: str, specs: dict) -> dict:
        import zarr

        local = zpath
        tmp = None
        if self.is_url:
            tmp = tempfile.mkdtemp(prefix="pcsel-cache-")
            local = os.path.join(tmp, "data.zarr")
            self._fs().get(zpath, local, recursive=True)
        try:
            packs = {}
            for name in {spec["pack"] for spec in specs.values()}:
                packs[name] = _read_flat(os.path.join(local, name))
                if packs[name] is None:  # not the plain layout this module writes: ask zarr
                    packs[name] = np.asarray(zarr.open_array(local_zarr(os.path.join(local, name), True), mode="r")[...])
            out = {}
            for name, spec in specs.items():
                dt = np.dtype(spec["dtype"])
                size = int(np.prod(spec["shape"], dtype=np.int64))
                flat = packs[spec["pack"]]
                if flat.dtype != dt or spec["offset"] + size > flat.shape[0]:
                    raise ValueError(f"array {name!r} is not where its manifest says")
                a = flat[spec["offset"]: spec["offset"] + size].reshape(spec["shape"])
                if fingerprint_array(a) != spec["checksum"]:
                    raise ValueError(f"array {name!r} fails its checksum")
                out[name] = a
            return out
        finally:
            if tmp:
                shutil.rmtree(tmp, ignore_errors=True)

    def _read_bytes(self, path: str) -> bytes:
        if self.is_url:
            fs = self._fs()
            if not fs.exists(path):
                raise FileNotFoundError(path)
            return fs.cat_file(path)
        with open(path, "rb") as fh:
            return fh.read()

    def _damaged(self, stage: str, key: str, why: str) -> None:
        why = " ".join(str(why).split())[:300]  # one line
        warnings.warn(f"pcsel cache: dropping damaged {stage} entry {key[:12]} in {self.location} "
                      f"({why}); recomputing it.", CacheWarning, stacklevel=3)
        self.drop(stage, key)

    def _unverifiable(self, stage: str, key: str) -> None:
        """An entry whose manifest has no checksum (an older pcsel's, or edited): dropped and
        recomputed, with one warning per cache and process (not one per entry)."""
        if self.location not in _NO_CHECKSUM:
            _NO_CHECKSUM.add(self.location)
            warnings.warn(f"pcsel cache: dropping entries without a manifest checksum in {self.location} "
                          f"(written by an older pcsel, or edited; first: {stage} {key[:12]}); "
                          "recomputing them.", CacheWarning, stacklevel=3)
        self.drop(stage, key)

    # -------------------------------------------------------------- write
    def store(self, stage: str, key: str, *, arrays: Mapping[str, np.ndarray] | None = None,
              values: Mapping | None = None) -> None:
        """Publish an entry atomically (arrays first, the manifest last)."""
        arrays = {k: np.ascontiguousarray(v) for k, v in (arrays or {}).items()}
        packed, layout = _pack(arrays)
        manifest = dict(stage=stage, key=key, version=STAGE_VERSIONS.get(stage), created=time.time(),
                        values=dict(values or {}),
                        arrays={k: dict(shape=list(a.shape), dtype=a.dtype.str, checksum=fingerprint_array(a),
                                        pack=layout[k][0], offset=layout[k][1])
                                for k, a in arrays.items()},
                        nbytes=int(sum(a.nbytes for a in arrays.values())))
        arrays = packed
        try:  # the manifest as it reads back (tuples -> lists), then its checksum
            manifest = json.loads(json.dumps(manifest, allow_nan=False))
        except ValueError:  # NaN or inf in the values: such an entry could never verify; not kept
            warnings.warn(f"pcsel cache: not keeping a {stage} entry with a non-finite value.", CacheWarning,
                          stacklevel=2)
            return
        manifest["checksum"] = manifest_checksum(manifest)
        body = json.dumps(manifest, allow_nan=False).encode("utf-8")
        base = self._base(stage, key)
        try:
            if self.is_url:
                self._store_url(base, arrays, body)
            else:
                self._store_local(base, arrays, body)
        except OSError as exc:  # a full or read-only cache slows the next run down, it breaks nothing
            if self.location not in _WRITE_FAILED:  # once per cache and process, not per entry
                _WRITE_FAILED.add(self.location)
                warnings.warn(f"pcsel cache: could not write a {stage} entry to {self.location} ({exc}); "
                              "continuing without keeping results there.", CacheWarning, stacklevel=2)

    def _store_local(self, base: str, arrays: dict, body: bytes) -> None:
        folder = os.path.dirname(base)
        os.makedirs(folder, exist_ok=True)
        tmp_root = os.path.join(self.root, ".tmp")
        os.makedirs(tmp_root, exist_ok=True)
        tag = f"{os.getpid()}-{uuid.uuid4().hex[:10]}"
        if arrays:
            tmp = os.path.join(tmp_root, f"{os.path.basename(base)}.{tag}.zarr")
            try:
                _write_zarr(tmp, arrays)
                try:
                    os.rename(tmp, base + ".zarr")
                except OSError:
                    # another writer published these (identical) arrays first, or a stale copy
                    # is there: keep it if it verifies, else replace it
                    if not _zarr_matches(base + ".zarr", arrays):
                        _remove_tree(base + ".zarr", tmp_root)
                        os.rename(tmp, base + ".zarr")
            finally:
                if os.path.exists(tmp):
                    shutil.rmtree(tmp, ignore_errors=True)
        tmpj = os.path.join(tmp_root, f"{os.path.basename(base)}.{tag}.json")
        with open(tmpj, "wb") as fh:
            fh.write(body)
        os.replace(tmpj, base + ".json")

    def _store_url(self, base: str, arrays: dict, body: bytes) -> None:
        fs = self._fs()
        if arrays:
            tmp = tempfile.mkdtemp(prefix="pcsel-cache-")
            try:
                local = os.path.join(tmp, "data.zarr")
                _write_zarr(local, arrays)
                if fs.exists(base + ".zarr"):
                    fs.rm(base + ".zarr", recursive=True)
                fs.put(local, base + ".zarr", recursive=True)
            finally:
                shutil.rmtree(tmp, ignore_errors=True)
        fs.makedirs(base.rsplit("/", 1)[0], exist_ok=True)
        fs.pipe_file(base + ".json", body)  # the completion flag, last

    # -------------------------------------------------------------- maintenance
    def drop(self, stage: str, key: str) -> None:
        """Remove one entry (manifest first, so a half-removed entry is a miss)."""
        base = self._base(stage, key)
        if self.is_url:
            fs = self._fs()
            for p in (base + ".json", base + ".zarr"):
                try:
                    if fs.exists(p):
                        fs.rm(p, recursive=True)
                except OSError:
                    pass
            return
        try:
            os.remove(base + ".json")
        except OSError:
            pass
        _remove_tree(base + ".zarr", os.path.join(self.root, ".tmp"))

    def entries(self):
        """Yield ``(stage, key, created, nbytes)`` of every published entry."""
        for stage in STAGES:
            for path in self._list_manifests(stage):
                try:
                    m = json.loads(self._read_bytes(path).decode("utf-8"))
                    yield stage, m["key"], float(m.get("created", 0.0)), int(m.get("nbytes", 0))
                except (OSError, ValueError, KeyError, TypeError):
                    yield stage, os.path.basename(path)[:-5], 0.0, 0

    def _list_manifests(self, stage: str) -> list[str]:
        top = f"{self.root}/{stage}"
        if self.is_url:
            fs = self._fs()
            if not fs.exists(top):
                return []
            proto = self.location.split("://", 1)[0]
            return [p if "://" in p else f"{proto}://{p}" for p in fs.glob(top + "/*/*.json")]
        if not os.path.isdir(top):
            return []
        return sorted(str(p) for p in Path(top).glob("*/*.json"))

    def info(self) -> dict:
        """``{"location", "entries": {stage: n}, "bytes": {stage: n}, "total_bytes"}`` (disk use)."""
        counts: Counter = Counter()
        sizes: Counter = Counter()
        for stage, _key, _created, _n in self.entries():
            counts[stage] += 1
        for stage in STAGES:
            sizes[stage] = self._disk_usage(f"{self.root}/{stage}")
        return dict(location=self.root, entries={s: counts[s] for s in STAGES},
                    bytes={s: sizes[s] for s in STAGES}, total_bytes=int(sum(sizes.values())))

    def _disk_usage(self, top: str) -> int:
        if self.is_url:
            fs = self._fs()
            return int(fs.du(top)) if fs.exists(top) else 0
        total = 0
        for dirpath, _dirs, files in os.walk(top):
            for f in files:
                try:
                    total += os.path.getsize(os.path.join(dirpath, f))
                except OSError:
                    pass
        return total

    def clear(self, older_than: float | None = None) -> int:
        """Remove every entry (or those created more than ``older_than`` seconds ago); return the count."""
        cutoff = None if older_than is None else time.time() - float(older_than)
        removed = 0
        for stage, key, created, _n in list(self.entries()):
            if cutoff is None or created < cutoff:
                self.drop(stage, key)
                removed += 1
        if cutoff is None and not self.is_url:
            for stage in STAGES:  # leftovers without a manifest (a killed writer's arrays)
                shutil.rmtree(os.path.join(self.root, stage), ignore_errors=True)
            shutil.rmtree(os.path.join(self.root, ".tmp"), ignore_errors=True)
        return removed


# ----------------------------------------------------------------------------- manifests

#: Array packs are plain names (they are folder names inside ``<key>.zarr``).
_PACK = re.compile(r"^[a-z][a-z0-9_]{0,31}$")
_HEX = re.compile(r"^[0-9a-f]{40}$")
#: Deepest nesting a manifest's values may have (a segments list is 4 deep).
_MAX_DEPTH = 16


def manifest_checksum(manifest: Mapping) -> str:
    """BLAKE2b-160 of a manifest without its ``checksum``: stage, key, version, creation time,
    values, array specs (shape, dtype, checksum, pack, offset) and size, as canonical JSON."""
    body = {k: v for k, v in manifest.items() if k != "checksum"}
    return fingerprint_bytes(b"pcsel-manifest\0", json.dumps(body, sort_keys=True, separators=(",", ":"),
                                                              allow_nan=True).encode("utf-8"))


def check_manifest(manifest, stage: str, key: str) -> None:
    """Raise ValueError (saying why) unless ``manifest`` is an intact manifest of entry ``stage``/``key``."""
    if not isinstance(manifest, dict):
        raise ValueError("manifest is not a JSON object")
    if manifest.get("checksum") != manifest_checksum(manifest):
        raise ValueError("manifest fails its checksum")
    if manifest.get("key") != key or manifest.get("stage") != stage:
        raise ValueError("manifest names another entry")
    if manifest.get("version") != STAGE_VERSIONS.get(stage):
        raise ValueError(f"manifest has version {manifest.get('version')!r}, the stage {STAGE_VERSIONS.get(stage)!r}")
    values, specs = manifest.get("values"), manifest.get("arrays")
    if not isinstance(values, dict):
        raise ValueError(f"values are {type(values).__name__}, not an object")
    _check_finite(values, "values", 0)
    if not isinstance(specs, dict):
        raise ValueError(f"arrays are {type(specs).__name__}, not an object")
    for name, spec in specs.items():
        ok = (isinstance(spec, dict) and isinstance(spec.get("shape"), list)
              and all(type(n) is int and n >= 0 for n in spec["shape"]) and isinstance(spec.get("dtype"), str)
              and isinstance(spec.get("checksum"), str) and _HEX.match(spec["checksum"])
              and isinstance(spec.get("pack"), str) and _PACK.match(spec["pack"])
              and type(spec.get("offset")) is int and spec["offset"] >= 0)
        if not ok:
            raise ValueError(f"array {name!r} has a malformed spec")


def _check_finite(obj, where: str, depth: int) -> None:
    if depth > _MAX_DEPTH:
        raise ValueError(f"{where} nested deeper than {_MAX_DEPTH}")
    if isinstance(obj, float) and not math.isfinite(obj):
        raise ValueError(f"{where} is {obj!r}")
    if isinstance(obj, dict):
        for k, v in obj.items():
            _check_finite(v, f"{where}.{k}", depth + 1)
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            _check_finite(v, f"{where}[{i}]", depth + 1)


def _pack(arrays: dict) -> tuple[dict, dict]:
    """Concatenate the arrays of one dtype into one flat array (few zarr arrays read back fast).

    Returns ``packed`` (pack name -> 1-D array) and ``layout`` (name -> (pack, offset))."""
    groups: dict[str, list] = {}
    layout = {}
    for name, a in arrays.items():
        pack = a.dtype.name
        items = groups.setdefault(pack, [])
        layout[name] = (pack, int(sum(x.size for x in items)))
        items.append(a.reshape(-1))
    packed = {pack: np.concatenate(items) if len(items) > 1 else items[0] for pack, items in groups.items()}
    return packed, layout


def _read_flat(path: str) -> np.ndarray | None:
    """Read a 1-D, single-chunk, uncompressed zarr v3 array straight from its chunk file.

    The layout :func:`_write_zarr` produces, read without zarr's per-call
    overhead (~5 ms); None for any other layout (then zarr reads it).
    """
    with open(os.path.join(path, "zarr.json"), "rb") as fh:
        meta = json.loads(fh.read())
    shape = meta.get("shape")
    codecs = meta.get("codecs")
    grid = meta.get("chunk_grid", {}).get("configuration", {}).get("chunk_shape")
    enc = meta.get("chunk_key_encoding", {})
    if (meta.get("zarr_format") != 3 or meta.get("node_type") != "array" or not isinstance(shape, list)
            or len(shape) != 1 or grid != [max(1, shape[0])] or enc.get("name") != "default"
            or enc.get("configuration", {}).get("separator", "/") != "/"
            or codecs != [{"name": "bytes", "configuration": {"endian": "little"}}]
            or not isinstance(meta.get("data_type"), str)):
        return None
    dt = np.dtype(meta["data_type"]).newbyteorder("<")
    if shape[0] == 0:
        return np.zeros(0, dt)
    try:
        with open(os.path.join(path, "c", "0"), "rb") as fh:
            raw = fh.read()
    except FileNotFoundError:  # zarr skips a chunk that is all fill value (the checksum still decides)
        return np.full(shape[0], meta.get("fill_value", 0), dtype=dt.newbyteorder("="))
    if len(raw) != shape[0] * dt.itemsize:
        raise ValueError(f"chunk of {path} has {len(raw)} bytes, expected {shape[0] * dt.itemsize}")
    return np.frombuffer(raw, dtype=dt).astype(dt.newbyteorder("="), copy=False)


def local_zarr(path, read_only: bool = False):
    """A zarr store of the local folder ``path``, taken as it is.

    zarr reads a path string holding ``::`` or ``://`` as an fsspec URL: ``a::b/x.zarr`` opened
    with mode ``"w"`` would delete the folder ``a`` (fsspec's chained-URL reading). Every zarr
    array pcsel writes or reads on a local disk goes through this.
    """
    from zarr.storage import LocalStore

    return LocalStore(os.fspath(path), read_only=read_only)


def _one_line(exc) -> str:
    return " ".join(str(exc).split())


def _write_zarr(path: str, arrays: dict) -> None:
    import zarr

    g = zarr.open_group(local_zarr(path), mode="w")
    for name, a in arrays.items():
        chunks = tuple(max(1, s) for s in a.shape) or None
        g.create_array(name, data=a, chunks=chunks, compressors=None)


def _zarr_matches(path: str, arrays: dict) -> bool:
    import zarr

    try:
        g = zarr.open_group(local_zarr(path, read_only=True), mode="r")
        return all(fingerprint_array(np.asarray(g[k][...])) == fingerprint_array(a) for k, a in arrays.items())
    except Exception:  # noqa: BLE001 -- unreadable means "does not match"
        return False


def _remove_tree(path: str, tmp_root: str) -> None:
    """Remove a folder by first renaming it aside (so no reader sees it half-deleted)."""
    if not os.path.exists(path):
        return
    os.makedirs(tmp_root, exist_ok=True)
    aside = os.path.join(tmp_root, f"drop-{os.getpid()}-{uuid.uuid4().hex[:10]}")
    try:
        os.rename(path, aside)
    except OSError:
        aside = path
    shutil.rmtree(aside, ignore_errors=True)


_AGE = re.compile(r"^\s*(\d+(?:\.\d+)?)\s*([smhdw]?)\s*$")
_UNIT = {"": 1.0, "s": 1.0, "m": 60.0, "h": 3600.0, "d": 86400.0, "w": 604800.0}


def parse_age(text: str) -> float:
    """Seconds in an age like ``90``, ``30m``, ``12h``, ``7d``, ``2w``."""
    m = _AGE.match(str(text))
    if not m:
        raise ParameterError(f"The 'older_than' parameter of cache clear must be a number with an optional "
                             f"unit s, m, h, d or w (e.g. 7d). Got {text!r} instead.")
    return float(m.group(1)) * _UNIT[m.group(2)]


