"""All configuration of the API, from the environment (one typed object): the lifecycle's settings
(lifecycle/settings.py, shared with the workers) plus those of the HTTP layer."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic import Field

from lifecycle.settings import LifecycleSettings


class Settings(LifecycleSettings):
    max_upload_mb: float = Field(200.0, gt=0, description="Largest accepted `body` or `hand` file, in MB.")
    max_field_kb: int = Field(1024, gt=0, description="Largest `constraints` or `options` part, in KB.")
    max_metadata_bytes: int = Field(4096, gt=0, description="Largest `metadata` JSON object, in bytes.")
    cleanup_interval_s: float = Field(300.0, gt=0, description="How often the API deletes what outlived the retention time.")
    api_token: str | None = Field(None, description="Legacy single token: if set, /v1 also accepts `Authorization: "
                                  "Bearer <token>` as an admin key (prefer `handsplice keys add`).")
    api_keys_file: Path | None = Field(None, description="API keys (SHA-256 only), managed with `handsplice keys`; "
                                       "default `$HANDSPLICE_DATA_DIR/api_keys.json`. Once it holds a key, /v1 "
                                       "needs one.")
    tenant_max_active: int = Field(20, gt=0, description="Queued plus running jobs one tenant may have; more is "
                                   "429 with Retry-After.")
    tenant_max_stored_mb: float = Field(20480.0, gt=0, description="Input MB one tenant's retained jobs may hold; "
                                        "more is 429.")
    upload_read_timeout_s: float = Field(30.0, gt=0, description="An upload that sends no byte for this long is "
                                         "refused (408).")
    upload_timeout_s: float = Field(3600.0, gt=0, description="An upload that takes longer than this in all is "
                                    "refused (408).")

    @property
    def max_upload_bytes(self) -> int:
        return int(self.max_upload_mb * 1024 * 1024)


@lru_cache
def get_settings() -> Settings:
    return Settings()
