"""What the live extractor publishes: the models the HTTP stream, the page and the tests read.

Defined once here, beside their producer (fieldrig.live.extractor); fieldrig.service
serialises them as they are.
"""

from __future__ import annotations

from pydantic import BaseModel, Field


class CameraEstimate(BaseModel):
    """One camera's newest estimate: medians over the sectors the chain found a front in."""

    radius_m: float | None
    velocity_mps: float | None
    estimate_t_after_fire_ms: float | None
    """When the front had the radius and velocity (the sectors' newest front time)."""
    t_after_fire_ms: float
    """How far the camera's data has reached."""
    first_events: int
    """Pixels' first events after the flash gathered so far (the chain's input)."""
    hot_pixels: int
    sectors_ok: int
    outer_window_m: float
    """Where the outer monitoring window was (the configured one at the close)."""
    thinned_events: int


class LiveEstimate(BaseModel):
    """The light part of a live update: per camera, radius and velocity now."""

    shot_id: str
    fire_time_us: int | None
    cameras: dict[str, CameraEstimate] = Field(default_factory=dict)
    fit: int
    revision: int
    keep_every_max: int


class SectorTrack(BaseModel):
    """One sector's whole r(t) so far: a point per 250 us (mean time, median radius of its
    front events) and Psi's velocity there; empty while it has no front."""

    sector: int
    alpha_deg: float
    status: str
    t_us: list[float] = Field(default_factory=list)
    r_m: list[float] = Field(default_factory=list)
    v_mps: list[float] = Field(default_factory=list)


class LiveTracks(BaseModel):
    """Every camera's and sector's track of one shot, at one revision."""

    shot_id: str
    revision: int
    fire_time_us: int | None
    cameras: dict[str, list[SectorTrack]] = Field(default_factory=dict)


class ExtractorReading(BaseModel):
    """How much of the shots' windows the extractor reads (1: everything)."""

    keep_every: int
    thinned_events: int
    skipped_events: int
