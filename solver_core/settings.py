"""Every setting of trifocal, read from the environment in this one place.

Each field is the environment variable TRIFOCAL_<NAME> (REDIS_URL is REDIS_URL), with
one default and a description; README's configuration table and openapi/API.md list
them. The solver core reads threads and the time limits; the rest is the service's and
its workers'. Nothing here imports the service or the numba kernels.

get_settings() reads the environment once per process; a test that changes it calls
get_settings.cache_clear().
"""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

__all__ = ["Settings", "default_data_dir", "get_settings", "solver_threads"]

_NAME = r"^[A-Za-z0-9_.:-]+$"


def default_data_dir() -> Path:
    """$XDG_DATA_HOME/trifocal, else ~/.local/share/trifocal (the XDG default)."""
    base = os.environ.get("XDG_DATA_HOME") or Path.home() / ".local" / "share"
    return Path(base) / "trifocal"


class Settings(BaseSettings):
    """Configuration; each field is the environment variable TRIFOCAL_<NAME>, except
    redis_url, which is REDIS_URL (the convention of every Redis client)."""

    model_config = SettingsConfigDict(env_prefix="TRIFOCAL_", extra="ignore")

    # -- the solver
    threads: int = Field(
        default=1, ge=1,
        description="solver threads per process (worker, CLI, benchmarks); 1: one process "
                    "per core scales better than threads (run more workers instead)")
    time_limit_s: float = Field(
        default=60.0, gt=0, allow_inf_nan=False,
        description="solver time limit when options.time_limit_s is not given")
    max_time_limit_s: float = Field(
        default=600.0, gt=0, allow_inf_nan=False,
        description="largest options.time_limit_s accepted (API, CLI and validator alike)")

    # -- Redis and the queue
    redis_url: str | None = Field(
        default=None, validation_alias="REDIS_URL",
        description="Redis to use; unset: `trifocal serve` starts an embedded one")
    data_dir: Path = Field(
        default_factory=default_data_dir,
        description="embedded Redis data (append-only file) when REDIS_URL is unset; "
                    "default $XDG_DATA_HOME/trifocal, else ~/.local/share/trifocal")
    queue: str = Field(default="trifocal", pattern=_NAME,
                       description="rq queue the API fills and the workers serve")
    key_prefix: str = Field(
        default="trifocal", pattern=_NAME,
        description="prefix of the service's own Redis keys (rq's: RQ_KEY_PREFIX)")
    result_ttl_s: int = Field(default=7 * 86400, ge=60,
                              description="how long results, failures and batches are kept")

    # -- the API
    max_body_bytes: int = Field(default=8 * 1024 * 1024, ge=1024,
                                description="largest request body accepted (413 above)")
    max_batch_items: int = Field(default=10_000, ge=1, description="instances per batch")
    batch_chunk_s: float = Field(
        default=1.0, gt=0, allow_inf_nan=False,
        description="a batch's small instances (expected solve under half this) are run "
                    "in chunk jobs of about this many solver seconds each")
    batch_chunk_items: int = Field(
        default=0, ge=0, le=10_000,
        description="small instances per chunk job; 0: sized by batch_chunk_s and each "
                    "method's measured solve time; 1: every instance its own job")
    max_queue: int = Field(default=100_000, ge=1,
                           description="queued jobs above which submissions get 429")
    solve_wait_s: float = Field(default=10.0, ge=0,
                                description="default wait of POST /v1/solve before 202")
    max_solve_wait_s: float = Field(default=60.0, ge=0,
                                    description="largest ?wait_s of POST /v1/solve")
    api_keys: str = Field(
        default="", description="comma-separated bearer tokens; empty: no authentication")

    # -- the workers
    retries: int = Field(default=2, ge=0,
                         description="reruns of a job whose worker died while solving")
    worker_monitoring_interval_s: int = Field(
        default=10, ge=1,
        description="worker heartbeat period; a dead worker's job is retried "
                    "about this + 60 s after its last heartbeat")
    worker_maintenance_interval_s: int = Field(
        default=15, ge=1, description="how often a live worker looks for abandoned jobs")
    worker_mode: Literal["fork", "simple"] = Field(
        default="fork",
        description="fork: a process per job (isolated); simple: jobs run in the worker "
                    "(no fork cost; a stop acts at the solve's next step). Unset, "
                    "`trifocal serve` runs its supervised workers simple")

    log_level: Literal["CRITICAL", "ERROR", "WARNING", "INFO", "DEBUG"] = Field(
        default="INFO", description="log level of `trifocal serve`, the API and the workers")

    @field_validator("log_level", mode="before")
    @classmethod
    def _upper(cls, v):
        return v.upper() if isinstance(v, str) else v

    def keys(self) -> frozenset[str]:
        return frozenset(k.strip() for k in self.api_keys.split(",") if k.strip())


@lru_cache
def get_settings() -> Settings:
    return Settings()


def solver_threads() -> int:
    """Threads for path tracking when a caller passes none: TRIFOCAL_THREADS, default 1."""
    return get_settings().threads

