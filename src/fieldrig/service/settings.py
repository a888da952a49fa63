"""Daemon settings: environment (``FIELDRIG_*``) and ``fieldrig serve`` options."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from fieldrig.live.rig import RigSettings


class ServiceSettings(BaseSettings, RigSettings):
    """How the daemon runs: one settings tree, the rig's settings (RigSettings: shots dir,
    queues, live bounds, flush interval, ...) and the service's. Every field can be set as
    ``FIELDRIG_<NAME>``; the rig is built with these settings themselves."""

    model_config = SettingsConfigDict(env_prefix="FIELDRIG_", extra="ignore")

    station: Path = Path("station.toml")
    """The station file the rig is built from."""
    host: str = "127.0.0.1"
    """Interface to listen on; loopback unless the operator opens it up."""
    port: int = Field(default=8470, ge=0, le=65535)
    tokens_file: Path | None = None
    """TOML file of bearer tokens (sha256) with roles; without it only /healthz answers."""
    speed: float = Field(default=1.0, gt=0, le=1000, allow_inf_nan=False)
    """Pace of simulated and replayed cameras (1 = real time)."""
    live_hz: float = Field(default=10.0, gt=0, le=100)
    """Rate of the live stream's updates."""
    gil_switch_interval_s: float = Field(default=0.001, gt=0, le=0.1)
    """Python's thread switch interval while the daemon runs (5 ms by default in Python):
    shorter keeps the HTTP loop's replies prompt while the worker threads are busy."""


@lru_cache
def get_settings() -> ServiceSettings:
    return ServiceSettings()
