"""API keys and tenants: the key file, `handsplice keys ...`, and who a request's key names.

The key file (`HANDSPLICE_API_KEYS_FILE`, default `$HANDSPLICE_DATA_DIR/api_keys.json`) holds, per
key, only its SHA-256, a short public prefix (to name it in `keys list` / `keys revoke`), its tenant
and whether it is an admin key. `handsplice keys add` prints the key itself once. The API re-reads
the file when it changes (a stat per request), so adding or revoking a key needs no restart.

Once the file holds a key, every /v1 call needs `Authorization: Bearer KEY`. Without keys the API is
open (one anonymous admin), or guarded by the single legacy `HANDSPLICE_API_TOKEN` (an admin)."""

from __future__ import annotations

import fcntl
import hashlib
import hmac
import logging
import os
import secrets
import tempfile
import threading
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Iterator

from pydantic import BaseModel, Field, ValidationError

from handsplice.errors import HandspliceError

log = logging.getLogger("handsplice.auth")

KEY_PREFIX = "hs_"
TENANT_CHARS = "abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789._-"


class KeyEntry(BaseModel):
    prefix: str = Field(description="Public part of the key (its first characters), to name it.")
    sha256: str
    tenant: str
    admin: bool = False
    created_at: datetime
    revoked_at: datetime | None = None


class KeyFile(BaseModel):
    keys: list[KeyEntry] = Field(default_factory=list)


@dataclass(frozen=True)
class Principal:
    """Who is calling: a tenant (None: the open or legacy-token service) and whether it sees all."""

    tenant: str | None
    admin: bool
    key_prefix: str | None = None

    def may_see(self, job_tenant: str | None) -> bool:
        return self.admin or job_tenant == self.tenant


ANONYMOUS = Principal(tenant=None, admin=True)


def digest(key: str) -> str:
    return hashlib.sha256(key.encode()).hexdigest()


def new_key() -> tuple[str, str]:
    """(key, prefix): `hs_<8 hex id>_<43 chars of secret>`; the prefix is `hs_<id>`."""
    ident = secrets.token_hex(4)
    return f"{KEY_PREFIX}{ident}_{secrets.token_urlsafe(32)}", f"{KEY_PREFIX}{ident}"


def check_tenant(tenant: str) -> str:
    if not tenant or len(tenant) > 64 or any(ch not in TENANT_CHARS for ch in tenant):
        raise HandspliceError(f"tenant {tenant!r}: use 1 to 64 letters, digits, '.', '_' or '-'",
                              code="tenant_invalid")
    return tenant


def read_file(path: Path) -> KeyFile:
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        return KeyFile()
    if not raw.strip():
        return KeyFile()
    try:
        return KeyFile.model_validate_json(raw)
    except ValidationError as e:
        raise HandspliceError(f"not a valid key file: {e.errors()[0]['msg']}", code="keys_file_invalid",
                              where=str(path)) from None


@contextmanager
def editing(path: Path) -> Iterator[KeyFile]:
    """Read, change, write back atomically (temp file + rename, mode 0600), one writer at a time."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(path.name + ".lock"), "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        keys = read_file(path)
        yield keys
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "w") as f:
                f.write(keys.model_dump_json(indent=1) + "\n")
                f.flush()
                os.fsync(f.fileno())
            os.chmod(tmp, 0o600)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise


def add_key(path: Path, tenant: str, admin: bool = False) -> tuple[str, KeyEntry]:
    key, prefix = new_key()
    entry = KeyEntry(prefix=prefix, sha256=digest(key), tenant=check_tenant(tenant), admin=admin,
                     created_at=datetime.now(timezone.utc))
    with editing(path) as keys:
        keys.keys.append(entry)
    return key, entry


def revoke_key(path: Path, prefix: str) -> KeyEntry:
    """Revoke the one key whose prefix starts with `prefix` (an ambiguous or unknown prefix is an error)."""
    with editing(path) as keys:
        hits = [k for k in keys.keys if k.prefix.startswith(prefix) and prefix]
        if len(hits) != 1:
            why = "no key has" if not hits else f"{len(hits)} keys have"
            raise HandspliceError(f"{why} a prefix starting with {prefix!r} (see `handsplice keys list`)",
                                  code="key_not_found")
        if hits[0].revoked_at is None:
            hits[0].revoked_at = datetime.now(timezone.utc)
        return hits[0]


class KeyRing:
    """The key file as the API sees it: re-read whenever its (mtime, size, inode) changes."""

    def __init__(self, path: Path, legacy_token: str | None = None):
        self.path, self.legacy_token = path, legacy_token
        self._lock = threading.Lock()
        self._stamp: tuple | None = None
        self._by_hash: dict[str, KeyEntry] = {}
        self.broken: str | None = None

    def _entries(self) -> dict[str, KeyEntry]:
        try:
            st = os.stat(self.path)
            stamp = (st.st_mtime_ns, st.st_size, st.st_ino)
        except FileNotFoundError:
            stamp = None
        with self._lock:
            if stamp != self._stamp:
                try:
                    self._by_hash = {k.sha256: k for k in read_file(self.path).keys} if stamp else {}
                    self.broken = None
                except (HandspliceError, OSError) as e:
                    # A broken file must not open the service: keep the last good keys, or refuse all.
                    log.error("API keys file unusable, keeping the last good keys: %s", e)
                    self.broken = str(e)
                self._stamp = stamp
            return self._by_hash

    @property
    def enabled(self) -> bool:
        return bool(self._entries()) or bool(self.legacy_token)

    def identify(self, authorization: str | None) -> Principal | str:
        """The caller, or why not: 'missing', 'wrong', 'revoked' or 'unavailable' (unreadable file)."""
        entries = self._entries()
        if not entries and self.broken:
            return "unavailable"
        if not entries and not self.legacy_token:
            return ANONYMOUS
        scheme, _, value = (authorization or "").partition(" ")
        value = value.strip()
        if scheme.lower() != "bearer" or not value:
            return "missing"
        if self.legacy_token and hmac.compare_digest(value.encode(), self.legacy_token.encode()):
            return ANONYMOUS
        entry = entries.get(digest(value))
        if entry is None:
            return "wrong"
        if entry.revoked_at is not None:
            return "revoked"
        return Principal(tenant=entry.tenant, admin=entry.admin, key_prefix=entry.prefix)


def keys_path(settings) -> Path:
    return Path(settings.api_keys_file) if settings.api_keys_file else settings.data_dir / "api_keys.json"


# ---------------------------------------------------------------- `handsplice keys ...`

def add_cli(sub) -> None:
    keys = sub.add_parser("keys", help="manage API keys and tenants (HANDSPLICE_API_KEYS_FILE)")
    ksub = keys.add_subparsers(dest="keys_command", required=True)
    add = ksub.add_parser("add", help="create a key for TENANT; prints it on stdout (only its hash is stored)")
    add.add_argument("tenant")
    add.add_argument("--admin", action="store_true", help="the key sees and deletes every tenant's jobs")
    ksub.add_parser("list", help="list keys: prefix, tenant, admin, created, revoked")
    revoke = ksub.add_parser("revoke", help="revoke the key whose prefix starts with PREFIX")
    revoke.add_argument("prefix")


def run_cli(args, out, err) -> int:
    from service.settings import get_settings

    path = keys_path(get_settings())
    if args.keys_command == "add":
        key, entry = add_key(path, args.tenant, args.admin)
        print(f"added key {entry.prefix} for tenant {entry.tenant}{' (admin)' if entry.admin else ''} to {path}",
              file=err)
        print(key, file=out)
        return 0
    if args.keys_command == "revoke":
        entry = revoke_key(path, args.prefix)
        print(f"revoked {entry.prefix} (tenant {entry.tenant})", file=err)
        return 0
    for k in read_file(path).keys:
        print("\t".join((k.prefix, k.tenant, "admin" if k.admin else "-", k.created_at.isoformat(timespec="seconds"),
                         f"revoked {k.revoked_at.isoformat(timespec='seconds')}" if k.revoked_at else "active")),
              file=out)
    return 0

