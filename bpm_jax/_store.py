"""Durable sweep results: a folder of Parquet chunks and a manifest (`sweep(..., store=PATH)`).

Layout of a store folder:

- ``_manifest.json``: the sweep's description (base parameters, RSS schedule, options,
  the grid, sampler or case list), its SHA-256 fingerprint, the code version, the
  case count, shape, chunk size and the column layout;
- ``chunk-CCCCCC-HHHHHHHHHHHHHHHH.parquet``: the cases of chunk ``C`` (column
  ``case``, every `Params` leaf of each case and its metrics), ``H`` the first 16 hex
  digits of the file's SHA-256.

Every file is written to a hidden temporary name in the folder and renamed (atomic on
POSIX), so an interrupted sweep leaves whole chunks only. A chunk counts as done when
its bytes match the checksum in its name, its Parquet footer reads, and its metadata
names this sweep's fingerprint and chunk; anything else is deleted and recomputed on
resume (which also removes the temporary files of a killed writer). Parquet readers skip names starting with ``_`` or ``.``, so
``pandas.read_parquet(PATH)`` reads the chunks directly.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import re
import tempfile
import warnings
from pathlib import Path

import numpy as np

__all__ = ["Store", "fingerprint"]

FORMAT = "bpm_jax.sweep/1"
MANIFEST = "_manifest.json"
_CHUNK = re.compile(r"^chunk-(\d{6})-([0-9a-f]{16})\.parquet$")


def _pyarrow():
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError as e:
        raise ImportError('sweep stores need pyarrow: pip install "bpm_jax[sweeps]"') from e
    return pa, pq


def _atomic_write(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=path.name)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if np.isfinite(v) else repr(v)  # JSON has no inf or NaN
    if isinstance(x, (np.integer, np.bool_)):
        return x.item()
    return x


def fingerprint(description: dict) -> str:
    return hashlib.sha256(json.dumps(_jsonable(description), sort_keys=True).encode()).hexdigest()


def _differences(a, b, prefix=""):
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += _differences(a.get(k), b.get(k), f"{prefix}{k}.")
        return out
    return [] if a == b else [prefix.rstrip(".")]


def _read_manifest(mpath: Path) -> dict:
    try:
        m = json.loads(mpath.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{str(mpath)!r} is not a readable sweep manifest ({e}); the chunks cannot be "
                         "trusted without it: start the sweep in a new store") from None
    if not isinstance(m, dict):
        raise ValueError(f"{str(mpath)!r} is not a sweep manifest (a JSON object)")
    return m


class Store:
    """The folder of one sweep's chunks (module docstring)."""

    def __init__(self, path, manifest: dict):
        self.path = Path(path)
        self.manifest = manifest
        self.fp = manifest["fingerprint"]

    # -- opening ---------------------------------------------------------------------------

    @classmethod
    def open(cls, path, manifest: dict, resume: bool) -> Store:
        """Create the store, or check that an existing one holds this very sweep."""
        _pyarrow()
        path = Path(path)
        mpath = path / MANIFEST
        if mpath.exists():
            old = _read_manifest(mpath)
            if not resume:
                raise ValueError(f"sweep store {str(path)!r} exists already: pass resume=True (CLI --resume) to "
                                 "continue it, or choose a new path")
            if old.get("format") != FORMAT:
                raise ValueError(f"{str(path)!r} is not a bpm_jax sweep store of format {FORMAT}")
            if old["fingerprint"] != manifest["fingerprint"]:
                diff = _differences(old["description"], _jsonable(manifest["description"]))
                raise ValueError(f"sweep store {str(path)!r} holds a different sweep; it differs in: "
                                 f"{', '.join(diff) or 'its fingerprint'}")
            if old.get("code_version") != manifest["code_version"]:
                warnings.warn(f"resuming {str(path)!r}, written by {old.get('code_version')}, with "
                              f"{manifest['code_version']}", stacklevel=3)
            for tmp in path.glob(".tmp-*"):  # left by a process killed mid-write (nothing writes now)
                tmp.unlink(missing_ok=True)
            return cls(path, old)
        if path.exists() and any(not p.name.startswith(".") for p in path.iterdir()):
            raise ValueError(f"sweep store {str(path)!r} is a non-empty folder without a {MANIFEST}")
        path.mkdir(parents=True, exist_ok=True)
        _atomic_write(mpath, json.dumps(_jsonable(manifest), indent=1, sort_keys=True).encode())
        return cls(path, manifest)

    @classmethod
    def read(cls, path) -> Store:
        path = Path(path)
        mpath = path / MANIFEST
        if not mpath.exists():
            raise ValueError(f"{str(path)!r} is not a sweep store (no {MANIFEST})")
        m = _read_manifest(mpath)
        if m.get("format") != FORMAT:
            raise ValueError(f"{str(path)!r} is not a bpm_jax sweep store of format {FORMAT}")
        return cls(path, m)

    # -- chunks ----------------------------------------------------------------------------

    def rows(self, c: int) -> int:
        n, k = self.manifest["n_cases"], self.manifest["chunk_size"]
        return min(k, n - c * k)

    def write(self, c: int, columns: dict[str, np.ndarray]) -> Path:
        """Write chunk `c` atomically; `columns` maps column name → (rows,) array."""
        pa, pq = _pyarrow()
        table = pa.table({k: np.ascontiguousarray(v) for k, v in columns.items()})
        table = table.replace_schema_metadata({"bpm_jax.fingerprint": self.fp, "bpm_jax.chunk": str(c)})
        buf = io.BytesIO()
        pq.write_table(table, buf)
        data = buf.getvalue()
        digest = hashlib.sha256(data).hexdigest()[:16]
        target = self.path / f"chunk-{c:06d}-{digest}.parquet"
        _atomic_write(target, data)
        for old in self._files(c):  # an earlier copy of the same chunk (a retried task)
            if old != target:
                old.unlink(missing_ok=True)
        return target

    def _files(self, c: int | None = None) -> list[Path]:
        out = []
        for p in self.path.iterdir():
            m = _CHUNK.match(p.name)
            if m and (c is None or int(m.group(1)) == c):
                out.append(p)
        return out

    def _check(self, p: Path) -> bool:
        m = _CHUNK.match(p.name)
        if m is None:
            return False
        c = int(m.group(1))
        try:
            data = p.read_bytes()
            if hashlib.sha256(data).hexdigest()[:16] != m.group(2):
                return False
            _, pq = _pyarrow()
            meta = pq.read_metadata(io.BytesIO(data))
            md = meta.metadata or {}
            return (md.get(b"bpm_jax.fingerprint") == self.fp.encode() and md.get(b"bpm_jax.chunk") == str(c).encode()
                    and 0 <= c < self.manifest["n_chunks"] and meta.num_rows == self.rows(c))
        except Exception:  # an unreadable or truncated file
            return False

    def done(self) -> set[int]:
        """The chunks on disk that pass every check; the others are deleted."""
        good: set[int] = set()
        for p in sorted(self._files()):
            c = int(_CHUNK.match(p.name).group(1))  # type: ignore[union-attr]
            if c not in good and self._check(p):
                good.add(c)
            else:
                p.unlink(missing_ok=True)
        return good

    def read_chunk(self, c: int) -> dict[str, np.ndarray]:
        _, pq = _pyarrow()
        files = [p for p in self._files(c) if self._check(p)]
        if not files:
            raise ValueError(f"chunk {c} of {str(self.path)!r} is missing or corrupted: resume the sweep")
        table = pq.read_table(files[0])
        return {name: table.column(name).to_numpy() for name in table.column_names}

    def complete(self) -> bool:
        return len(self.done()) == self.manifest["n_chunks"]

    def columns(self) -> dict[str, np.ndarray]:
        """Every chunk's columns, concatenated in case order."""
        n_chunks = self.manifest["n_chunks"]
        missing = sorted(set(range(n_chunks)) - self.done())
        if missing:
            raise ValueError(f"sweep store {str(self.path)!r} is incomplete: chunks {missing[:10]}"
                             f"{'...' if len(missing) > 10 else ''} of {n_chunks} missing (resume the sweep)")
        parts = [self.read_chunk(c) for c in range(n_chunks)]
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
