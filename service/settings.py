"""All configuration of the API, from the environment (one typed object): the lifecycle's settings
(lifecycle/settings.py, shared with the workers) plus those of the HTTP layer."""

from __future__ import annotations

from functools import lru_cache

from pydantic import Field

from lifecycle.settings import LifecycleSettings


class Settings(LifecycleSettings):
    max_upload_mb: float = Field(200.0, gt=0, description="Largest accepted `body` or `hand` file, in MB.")
    max_field_kb: int = Field(1024, gt=0, description="Largest `constraints` or `options` part, in KB.")
    max_metadata_bytes: int = Field(4096, gt=0, description="Largest `metadata` JSON object, in bytes.")
    cleanup_interval_s: float = Field(300.0, gt=0, description="How often the API deletes what outlived the retention time.")
    shutdown_grace_s: float = Field(10.0, ge=0, description="`handsplice serve` on Ctrl-C/SIGTERM: how long workers may finish their job before it is stopped.")
    api_token: str | None = Field(None, description="If set, /v1 requires `Authorization: Bearer <token>`.")

    @property
    def max_upload_bytes(self) -> int:
        return int(self.max_upload_mb * 1024 * 1024)


@lru_cache
def get_settings() -> Settings:
    return Settings()
