"""Blob storage for job inputs and outputs, behind one small, streamed interface.

Keys are '/'-separated, like '<job_id>/input/body.bvh'. The local folder is the default and is what
API and workers share on one machine or through a volume; an S3-compatible store implements the
same protocol (writer -> multipart upload). Nothing outside this module assumes a blob is a local
file: code that needs one (the core reads paths) asks `local_file`, which downloads to a temporary
file unless the store is a local folder."""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from contextlib import AbstractContextManager, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Iterator, Protocol

CHUNK = 1024 * 1024


def write_all(out: BinaryIO, data: bytes | BinaryIO, chunk: int = CHUNK) -> None:
    """A store's `put`: bytes in one write, a stream copied `chunk` bytes at a time."""
    if isinstance(data, (bytes, bytearray, memoryview)):
        out.write(data)
    else:
        shutil.copyfileobj(data, out, chunk)


@dataclass(frozen=True)
class BlobInfo:
    key: str
    size: int
    modified: float  # seconds since the epoch


class BlobStore(Protocol):
    def writer(self, key: str) -> AbstractContextManager[BinaryIO]:
        """File-like to write `key` in chunks. The blob appears whole, durably, and only if the
        block exits cleanly; otherwise nothing (not even a partial blob) is left."""

    def put(self, key: str, data: bytes | BinaryIO) -> None:
        """Write `key` from bytes or from a readable file object (streamed), atomically."""

    def open(self, key: str) -> BinaryIO:
        """Open for reading (streamed); FileNotFoundError if absent."""

    def exists(self, key: str) -> bool: ...

    def size(self, key: str) -> int:
        """Bytes of `key`; FileNotFoundError if absent."""

    def delete(self, prefix: str) -> None:
        """Delete the blob `prefix` and every blob under `prefix/`; no error if there is none."""

    def list(self, prefix: str = "") -> Iterator[BlobInfo]:
        """Every blob whose key is `prefix` or under `prefix/` (all blobs for '')."""

    def check(self) -> None:
        """Raise OSError unless the store can be written right now."""


def check_key(key: str) -> str:
    """`key` if it is a valid blob key: '/'-separated names, none empty, '.', '..' or hidden
    (hidden names are writes in progress and probes); else ValueError."""
    if not key or any(p in ("", ".", "..") or p.startswith(".") for p in key.split("/")):
        raise ValueError(f"bad blob key {key!r}")
    return key


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class LocalStore:
    """Blobs as files under `root`. Writes go to a hidden temporary file, fsynced, renamed into
    place, and the folder fsynced: after a crash a key holds its whole blob or nothing."""

    def __init__(self, root: Path):
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)

    def path(self, key: str) -> Path:
        """Where `key` lives (local stores only; see `local_file`)."""
        return self.root.joinpath(*check_key(key).split("/"))

    @contextmanager
    def writer(self, key: str) -> Iterator[BinaryIO]:
        path = self.path(key)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".part")
        try:
            with os.fdopen(fd, "wb") as f:
                yield f
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
            _fsync_dir(path.parent)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    def put(self, key: str, data: bytes | BinaryIO) -> None:
        with self.writer(key) as out:
            write_all(out, data)

    def open(self, key: str) -> BinaryIO:
        return open(self.path(key), "rb")

    def exists(self, key: str) -> bool:
        return self.path(key).is_file()

    def size(self, key: str) -> int:
        return self.path(key).stat().st_size

    def delete(self, prefix: str) -> None:
        path = self.path(prefix)
        if path.is_dir():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)

    def list(self, prefix: str = "") -> Iterator[BlobInfo]:
        top = self.path(prefix) if prefix else self.root
        if top.is_file():
            candidates = [top]
        else:
            candidates = (Path(d) / name for d, _, names in os.walk(top) for name in names)
        for p in candidates:
            if any(part.startswith(".") for part in p.relative_to(self.root).parts):
                continue  # a write in progress, or a probe
            try:
                st = p.stat()
            except FileNotFoundError:  # deleted meanwhile
                continue
            yield BlobInfo(p.relative_to(self.root).as_posix(), st.st_size, st.st_mtime)

    def sweep(self, older_than_s: float) -> int:
        """Remove what interrupted writes left (a killed process never reaches the writer's
        cleanup): hidden temporary files older than `older_than_s`, then empty folders as old. Returns
        the number of files removed. Local stores only (S3 aborts stale multipart uploads itself)."""
        cutoff, removed = time.time() - older_than_s, 0
        for d, dirs, names in os.walk(self.root, topdown=False):
            for name in names:
                p = Path(d) / name
                try:
                    if name.startswith(".") and name.endswith(".part") and p.stat().st_mtime < cutoff:
                        p.unlink()
                        removed += 1
                except FileNotFoundError:
                    pass
            if Path(d) != self.root:
                try:
                    if Path(d).stat().st_mtime < cutoff:  # not one a writer just made
                        Path(d).rmdir()  # only if empty
                except OSError:
                    pass
        return removed

    def check(self) -> None:
        probe = self.root / f".probe-{os.getpid()}-{time.monotonic_ns()}"
        probe.write_bytes(b"ok")
        probe.unlink()


def make_store(settings) -> BlobStore:
    """The S3 store if HANDSPLICE_STORAGE_URL names one (API and workers on separate machines),
    else the local folder under HANDSPLICE_DATA_DIR."""
    if settings.storage_url:
        from lifecycle.s3_store import S3Store  # boto3 only when used

        return S3Store.from_url(settings.storage_url)
    return LocalStore(settings.data_dir / "blobs")


@contextmanager
def local_file(store: BlobStore, key: str, suffix: str = "") -> Iterator[Path]:
    """A local file holding the blob for the duration of the block (the core reads paths): the
    file itself for a local store, else a download to a temporary file, removed afterwards."""
    if isinstance(store, LocalStore):
        path = store.path(key)
        if not path.is_file():
            raise FileNotFoundError(f"blob {key} not found in {store.root}")
        yield path
        return
    with tempfile.TemporaryDirectory(prefix="handsplice-blob-") as tmp:
        path = Path(tmp) / (Path(key).name or "blob")
        with store.open(key) as src, open(path, "wb") as out:
            shutil.copyfileobj(src, out, CHUNK)
        yield path


def iter_blob(store: BlobStore, key: str) -> Iterator[bytes]:
    with store.open(key) as f:
        while chunk := f.read(CHUNK):
            yield chunk


def job_ids(store: BlobStore) -> dict[str, float]:
    """Job ids that have blobs -> time of their newest blob (to find orphans)."""
    out: dict[str, float] = {}
    for blob in store.list():
        job_id = blob.key.split("/", 1)[0]
        out[job_id] = max(out.get(job_id, 0.0), blob.modified)
    return out
