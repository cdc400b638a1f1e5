"""Blobs as objects in an S3-compatible store (AWS S3, SeaweedFS, MinIO, ...): what lets the API and
the workers run on separate machines. Chosen by HANDSPLICE_STORAGE_URL=s3://bucket/prefix; the
endpoint, credentials and region come from the usual AWS variables (AWS_ENDPOINT_URL,
AWS_ACCESS_KEY_ID, AWS_SECRET_ACCESS_KEY, AWS_REGION), read by boto3 as everywhere else.

Streamed both ways with bounded memory: a writer holds at most one part and sends it as a part of
a multipart upload; reads stream the response body. An object appears whole or not at all: a blob
smaller than a part is one PUT, a larger one becomes visible only when its multipart upload is
completed, and an upload that fails is aborted. Every failure of the store is an OSError
(FileNotFoundError for a missing blob), as with a local folder."""

from __future__ import annotations

import errno
import io
import os
import time
from contextlib import contextmanager
from typing import BinaryIO, Iterator
from urllib.parse import urlsplit

import boto3
from botocore.config import Config
from botocore.exceptions import BotoCoreError, ClientError

from lifecycle.storage import BlobInfo, check_key, write_all

PART_SIZE = 8 * 1024 * 1024  # S3 wants >= 5 MiB for every part but the last
MISSING = {"404", "NoSuchKey", "NotFound"}


def parse_url(url: str) -> tuple[str, str]:
    """'s3://bucket/some/prefix' -> ('bucket', 'some/prefix/'); ValueError saying why if it is not one."""
    parts = urlsplit(url)
    if parts.scheme != "s3" or not parts.netloc:
        raise ValueError(f"storage URL {url!r} is not s3://bucket[/prefix]")
    prefix = parts.path.strip("/")
    if prefix:
        check_key(prefix)
    return parts.netloc, prefix + "/" if prefix else ""


@contextmanager
def _translated(what: str) -> Iterator[None]:
    """S3 and connection errors -> OSError, so callers handle one family of storage failures."""
    try:
        yield
    except ClientError as e:
        code = str(e.response.get("Error", {}).get("Code", ""))
        if code in MISSING:
            raise FileNotFoundError(errno.ENOENT, f"{what}: not found") from e
        raise OSError(errno.EIO, f"{what}: {e}") from e
    except BotoCoreError as e:
        raise OSError(errno.EIO, f"{what}: {e}") from e


class _Upload:
    """Write side of one object: buffers up to a part, starts a multipart upload only when the
    blob outgrows one part. Nothing is visible until `commit`; `abort` leaves nothing."""

    def __init__(self, client, bucket: str, key: str, part_size: int):
        self.client, self.bucket, self.key, self.part_size = client, bucket, key, part_size
        self.buf = bytearray()
        self.upload_id: str | None = None
        self.parts: list[dict] = []

    def writable(self) -> bool:
        return True

    def write(self, data) -> int:
        self.buf += data
        while len(self.buf) >= self.part_size:
            with memoryview(self.buf) as view:
                part = bytes(view[:self.part_size])
            del self.buf[:self.part_size]
            self._send_part(part)
        return len(data)

    def flush(self) -> None:
        pass

    def _send_part(self, chunk: bytes) -> None:
        if self.upload_id is None:
            self.upload_id = self.client.create_multipart_upload(Bucket=self.bucket, Key=self.key)["UploadId"]
        number = len(self.parts) + 1
        r = self.client.upload_part(Bucket=self.bucket, Key=self.key, UploadId=self.upload_id,
                                    PartNumber=number, Body=chunk)
        self.parts.append({"PartNumber": number, "ETag": r["ETag"]})

    def commit(self) -> None:
        if self.upload_id is None:  # small blob: one atomic PUT
            self.client.put_object(Bucket=self.bucket, Key=self.key, Body=bytes(self.buf))
        else:
            if self.buf:
                self._send_part(bytes(self.buf))
            self.client.complete_multipart_upload(Bucket=self.bucket, Key=self.key, UploadId=self.upload_id,
                                                  MultipartUpload={"Parts": self.parts})
        self.buf = bytearray()

    def abort(self) -> None:
        self.buf = bytearray()
        if self.upload_id is not None:
            try:
                self.client.abort_multipart_upload(Bucket=self.bucket, Key=self.key, UploadId=self.upload_id)
            except (ClientError, BotoCoreError):
                pass  # a bucket lifecycle rule drops incomplete uploads; the object never appeared


class _Reader(io.RawIOBase):
    """The streamed body of a GET, with read errors (timeouts, a cut connection) as OSError."""

    def __init__(self, body, where: str):
        self.body, self.where = body, where

    def readable(self) -> bool:
        return True

    def readinto(self, b) -> int:
        with _translated(f"reading {self.where}"):
            data = self.body.read(len(b))
        b[:len(data)] = data
        return len(data)

    def close(self) -> None:
        self.body.close()
        super().close()


class S3Store:
    """Blobs as objects `<prefix><key>` in one bucket."""

    def __init__(self, bucket: str, prefix: str = "", client=None, part_size: int = PART_SIZE):
        self.bucket, self.prefix, self.part_size = bucket, prefix, part_size
        # A session of its own: boto3's default session is not safe to share between threads.
        self.client = client or boto3.session.Session().client("s3", config=Config(
            retries={"mode": "standard", "max_attempts": 5}, connect_timeout=10, read_timeout=60))

    @classmethod
    def from_url(cls, url: str) -> "S3Store":
        return cls(*parse_url(url))

    def __repr__(self) -> str:
        return f"S3Store(s3://{self.bucket}/{self.prefix})"

    def _object(self, key: str) -> str:
        check_key(key)
        return self.prefix + key

    def _where(self, key: str) -> str:
        return f"s3://{self.bucket}/{self.prefix}{key}"

    @contextmanager
    def writer(self, key: str) -> Iterator[BinaryIO]:
        upload = _Upload(self.client, self.bucket, self._object(key), self.part_size)
        with _translated(f"writing {self._where(key)}"):
            try:
                yield upload
                upload.commit()
            except BaseException:
                upload.abort()
                raise

    def put(self, key: str, data: bytes | BinaryIO) -> None:
        with self.writer(key) as out:
            write_all(out, data, self.part_size)

    def open(self, key: str) -> BinaryIO:
        with _translated(f"reading {self._where(key)}"):
            body = self.client.get_object(Bucket=self.bucket, Key=self._object(key))["Body"]
        return _Reader(body, self._where(key))

    def _head(self, key: str) -> dict:
        with _translated(f"looking up {self._where(key)}"):
            return self.client.head_object(Bucket=self.bucket, Key=self._object(key))

    def exists(self, key: str) -> bool:
        try:
            self._head(key)
            return True
        except FileNotFoundError:
            return False

    def size(self, key: str) -> int:
        return int(self._head(key)["ContentLength"])

    def _objects(self, prefix: str) -> Iterator[dict]:
        """Objects whose key is `prefix` or under `prefix/` (every object of the store for '')."""
        full = self._object(prefix) if prefix else self.prefix
        with _translated(f"listing {self._where(prefix)}"):
            for page in self.client.get_paginator("list_objects_v2").paginate(Bucket=self.bucket, Prefix=full):
                for obj in page.get("Contents", []):
                    rest = obj["Key"][len(self.prefix):]
                    if prefix and rest != prefix and not rest.startswith(prefix + "/"):
                        continue  # 'job1' must not take 'job10/...'
                    if any(p.startswith(".") or not p for p in rest.split("/")):
                        continue  # a readiness probe
                    yield obj

    def list(self, prefix: str = "") -> Iterator[BlobInfo]:
        for obj in self._objects(prefix):
            yield BlobInfo(obj["Key"][len(self.prefix):], int(obj["Size"]), obj["LastModified"].timestamp())

    def delete(self, prefix: str) -> None:
        check_key(prefix)  # never '' (everything)
        keys = [obj["Key"] for obj in self._objects(prefix)]
        with _translated(f"deleting {self._where(prefix)}"):
            for i in range(0, len(keys), 1000):  # the most one DeleteObjects takes
                batch = [{"Key": k} for k in keys[i:i + 1000]]
                r = self.client.delete_objects(Bucket=self.bucket, Delete={"Objects": batch, "Quiet": True})
                if r.get("Errors"):
                    first = r["Errors"][0]
                    raise OSError(errno.EIO, f"deleting {self._where(prefix)}: {len(r['Errors'])} objects not "
                                  f"deleted, first {first.get('Key')}: {first.get('Code')} {first.get('Message')}")

    def check(self) -> None:
        probe = f"{self.prefix}.probe-{os.getpid()}-{time.monotonic_ns()}"
        with _translated(f"writing a probe to s3://{self.bucket}/{self.prefix}"):
            self.client.put_object(Bucket=self.bucket, Key=probe, Body=b"ok")
            self.client.delete_object(Bucket=self.bucket, Key=probe)
