"""Blob storage for job inputs and outputs, behind one small interface.

Keys look like '<job_id>/input/body.bvh'. The local folder is the default and is what API and
workers share on one machine or through a volume; an S3-compatible store implements the same
methods (writer -> multipart upload, local_path -> download to a temp file)."""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO, Iterator, Protocol

CHUNK = 1024 * 1024


class BlobStore(Protocol):
    def writer(self, key: str) -> "contextmanager[BinaryIO]":
        """File-like to write `key` in chunks; the blob appears only if the block exits cleanly."""

    def put_bytes(self, key: str, data: bytes) -> None: ...

    def put_file(self, key: str, path: Path) -> None: ...

    def exists(self, key: str) -> bool: ...

    def size(self, key: str) -> int: ...

    def open(self, key: str) -> BinaryIO:
        """Open for reading; FileNotFoundError if absent."""

    def local_path(self, key: str) -> "contextmanager[Path]":
        """A local file holding the blob for the duration of the block (the pipeline reads paths)."""

    def delete_job(self, job_id: str) -> None:
        """Delete every blob of the job; no error if there is none."""

    def job_ids(self) -> dict[str, float]:
        """Job ids that have blobs -> time of their last change (to find orphans)."""

    def check(self) -> None:
        """Raise OSError unless the store can be written right now."""


class LocalStore:
    def __init__(self, root: Path):
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)

    def _path(self, key: str) -> Path:
        parts = key.split("/")
        if not key or any(p in ("", ".", "..") for p in parts):
            raise ValueError(f"bad blob key {key!r}")
        return self.root.joinpath(*parts)

    @contextmanager
    def writer(self, key: str) -> Iterator[BinaryIO]:
        path = self._path(key)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".part")
        try:
            with os.fdopen(fd, "wb") as f:
                yield f
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    def put_bytes(self, key: str, data: bytes) -> None:
        with self.writer(key) as f:
            f.write(data)

    def put_file(self, key: str, path: Path) -> None:
        with self.writer(key) as out, open(path, "rb") as src:
            shutil.copyfileobj(src, out, CHUNK)

    def exists(self, key: str) -> bool:
        return self._path(key).is_file()

    def size(self, key: str) -> int:
        return self._path(key).stat().st_size

    def open(self, key: str) -> BinaryIO:
        return open(self._path(key), "rb")

    @contextmanager
    def local_path(self, key: str) -> Iterator[Path]:
        path = self._path(key)
        if not path.is_file():
            raise FileNotFoundError(f"blob {key} not found in {self.root}")
        yield path

    def delete_job(self, job_id: str) -> None:
        shutil.rmtree(self._path(job_id), ignore_errors=True)

    def job_ids(self) -> dict[str, float]:
        out = {}
        for d in self.root.iterdir():
            try:
                if d.is_dir() and not d.name.startswith("."):
                    out[d.name] = d.stat().st_mtime  # changes when input/ or output/ appears
            except FileNotFoundError:  # deleted meanwhile
                pass
        return out

    def check(self) -> None:
        probe = self.root / f".probe-{os.getpid()}-{time.monotonic_ns()}"
        probe.write_bytes(b"ok")
        probe.unlink()


def make_store(settings) -> BlobStore:
    return LocalStore(settings.data_dir / "blobs")


def iter_blob(store: BlobStore, key: str) -> Iterator[bytes]:
    with store.open(key) as f:
        while chunk := f.read(CHUNK):
            yield chunk
