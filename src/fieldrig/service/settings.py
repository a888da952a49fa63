"""Daemon settings: environment (``FIELDRIG_*``) and ``fieldrig serve`` options."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class ServiceSettings(BaseSettings):
    """How the daemon runs. Every field can be set as ``FIELDRIG_<NAME>``."""

    model_config = SettingsConfigDict(env_prefix="FIELDRIG_", extra="ignore")

    station: Path = Path("station.toml")
    """The station file the rig is built from."""
    host: str = "127.0.0.1"
    """Interface to listen on; loopback unless the operator opens it up."""
    port: int = Field(default=8470, ge=0, le=65535)
    tokens_file: Path | None = None
    """TOML file of bearer tokens (sha256) with roles; without it only /healthz answers."""
    shots_dir: Path = Path("shots")
    speed: float = Field(default=1.0, gt=0, le=1000, allow_inf_nan=False)
    """Pace of simulated and replayed cameras (1 = real time)."""
    flush_interval_s: float = Field(default=0.25, gt=0)
    """At most this much recorded data is at risk in a crash."""
    live_hz: float = Field(default=10.0, gt=0, le=100)
    """Rate of the live stream's updates."""
    live_max_age_s: float = Field(default=0.015, gt=0)
    """The live extractor skips (and counts) packets older than this: the live view
    stays current during a burst; the offline pass at the end sees every event."""
    live_max_keep_every: int = Field(default=64, ge=1, le=1024)
    """While behind, the live extractor reads at least one run of events in this many
    (1: never thin, skip instead)."""
    gil_switch_interval_s: float = Field(default=0.001, gt=0, le=0.1)
    """Python's thread switch interval while the daemon runs (5 ms by default in Python):
    shorter keeps the HTTP loop's replies prompt while the worker threads are busy."""


@lru_cache
def get_settings() -> ServiceSettings:
    return ServiceSettings()
