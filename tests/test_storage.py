"""The blob store contract every backend keeps (the S3 store runs the same checks): whole blobs or
nothing, streamed reads and writes, prefix delete and listing."""

from __future__ import annotations

import io

import pytest

from lifecycle.storage import LocalStore, iter_blob, job_ids, local_file


@pytest.fixture(params=["local", "s3"])
def store(request, tmp_path):
    if request.param == "local":
        return LocalStore(tmp_path / "blobs")
    from lifecycle.s3_store import S3Store

    server = request.getfixturevalue("s3_server")
    return S3Store(server.bucket, server.new_prefix(), client=server.client())


def test_a_failed_write_leaves_nothing(store):
    with pytest.raises(RuntimeError):
        with store.writer("j1/output/result.bvh") as f:
            f.write(b"half of it")
            raise RuntimeError("disk gone")
    assert not store.exists("j1/output/result.bvh")
    assert list(store.list()) == []


def test_put_bytes_and_stream_round_trip(store):
    store.put("j1/input/body.bvh", b"abc")
    store.put("j1/input/hand.bvh", io.BytesIO(b"x" * 3_000_000))
    assert store.size("j1/input/body.bvh") == 3 and store.exists("j1/input/hand.bvh")
    assert b"".join(iter_blob(store, "j1/input/hand.bvh")) == b"x" * 3_000_000
    with store.open("j1/input/body.bvh") as f:
        assert f.read() == b"abc"
    with pytest.raises(FileNotFoundError):
        store.open("j1/input/none.bvh")
    with pytest.raises(FileNotFoundError):
        store.size("j1/input/none.bvh")


def test_delete_and_list_by_prefix(store):
    for key in ("j1/input/body.bvh", "j1/output.a/result.bvh", "j1/output.b/result.bvh", "j2/input/body.bvh"):
        store.put(key, key.encode())
    assert sorted(b.key for b in store.list("j1")) == ["j1/input/body.bvh", "j1/output.a/result.bvh",
                                                        "j1/output.b/result.bvh"]
    store.delete("j1/output.a")
    assert not store.exists("j1/output.a/result.bvh") and store.exists("j1/output.b/result.bvh")
    store.delete("j1/input/body.bvh")
    store.delete("j9")  # nothing there: no error
    assert sorted(job_ids(store)) == ["j1", "j2"]
    store.delete("j1")
    assert sorted(b.key for b in store.list()) == ["j2/input/body.bvh"]


@pytest.mark.parametrize("key", ["", "a//b", "../x", "a/./b", "a/.hidden"])
def test_bad_keys_are_refused(store, key):
    with pytest.raises(ValueError):
        store.put(key, b"x")


def test_local_file_of_a_remote_store_is_a_temporary_copy(tmp_path):
    store = LocalStore(tmp_path / "blobs")

    class Remote:  # any store that is not a local folder: only open() is used
        def open(self, key):
            return store.open(key)

    store.put("j1/input/body.bvh", b"HIERARCHY")
    with local_file(Remote(), "j1/input/body.bvh") as path:
        assert path.read_bytes() == b"HIERARCHY" and store.root not in path.parents
    assert not path.exists()
    with local_file(store, "j1/input/body.bvh") as path:
        assert path == store.path("j1/input/body.bvh")
