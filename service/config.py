"""Settings of the service and its workers, read from the environment (TRIFOCAL_*).

Every default is named here, in one place; README's configuration table lists them.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

DEFAULT_QUEUE = "trifocal"
# The function a worker runs for one job, by dotted path (the API never imports it).
SOLVE_TASK = "worker.tasks.solve_job"


class Settings(BaseSettings):
    """Configuration; each field is the environment variable TRIFOCAL_<NAME>, except
    redis_url, which is REDIS_URL (the convention of every Redis client)."""

    model_config = SettingsConfigDict(env_prefix="TRIFOCAL_", extra="ignore")

    redis_url: str | None = Field(
        default=None, validation_alias="REDIS_URL",
        description="Redis to use; unset: `trifocal serve` starts an embedded one")
    queue: str = Field(default=DEFAULT_QUEUE, pattern=r"^[A-Za-z0-9_.:-]+$",
                       description="rq queue the API fills and the workers serve")
    key_prefix: str = Field(
        default="trifocal", pattern=r"^[A-Za-z0-9_.:-]+$",
        description="prefix of the service's own Redis keys (rq's: RQ_KEY_PREFIX)")
    result_ttl_s: int = Field(default=7 * 86400, ge=60,
                              description="how long results, failures and batches are kept")
    max_body_bytes: int = Field(default=8 * 1024 * 1024, ge=1024,
                                description="largest request body accepted (413 above)")
    max_batch_items: int = Field(default=1000, ge=1, description="instances per batch")
    max_queue: int = Field(default=100_000, ge=1,
                           description="queued jobs above which submissions get 429")
    max_time_limit_s: float = Field(default=600.0, gt=0,
                                    description="largest options.time_limit_s accepted")
    retries: int = Field(default=2, ge=0,
                         description="reruns of a job whose worker died while solving")
    solve_wait_s: float = Field(default=10.0, ge=0,
                                description="default wait of POST /v1/solve before 202")
    max_solve_wait_s: float = Field(default=60.0, ge=0,
                                    description="largest ?wait_s of POST /v1/solve")
    api_keys: str = Field(
        default="", description="comma-separated bearer tokens; empty: no authentication")
    worker_monitoring_interval_s: int = Field(
        default=10, ge=1,
        description="worker heartbeat period; a dead worker's job is retried "
                    "about this + 60 s after its last heartbeat")
    worker_maintenance_interval_s: int = Field(
        default=15, ge=1, description="how often a live worker looks for abandoned jobs")
    worker_mode: Literal["fork", "simple"] = Field(
        default="fork", description="fork: a process per job (isolated, stoppable); "
                                    "simple: jobs run in the worker (no fork cost)")
    threads: int = Field(default=1, ge=1,
                         description="solver threads per worker process (TRIFOCAL_THREADS)")

    def keys(self) -> frozenset[str]:
        return frozenset(k.strip() for k in self.api_keys.split(",") if k.strip())


@lru_cache
def get_settings() -> Settings:
    return Settings()
