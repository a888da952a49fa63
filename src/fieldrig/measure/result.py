"""The analysis result: the JSON contract of DESIGN.md ("Analysis"), as pydantic models.

``fieldrig analyze`` dumps :class:`AnalysisResult`; tests, the report and the live
path read the same models. Times are microseconds on the master timeline; radii m;
velocities m/s; charges kg TNT.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

from fieldrig.clock import ClockPlacement


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class SectorVelocity(_Model):
    """One sector's velocity where its Psi reaches a distance."""

    distance_m: float
    velocity_mps: float
    low_mps: float | None = None
    """Eq. 21 bounds carried through the fit (the paper's error budget)."""
    high_mps: float | None = None
    t_us: float
    """When the front reached the distance in this sector."""
    fit_stderr_mps: float | None = None
    """Standard error of the velocity from the local fit's covariance."""
    offset_mps_per_px: float | None = None
    """How much the velocity changes if the front sits 1 px further out (r(d)'s curvature)."""


class AngleResult(_Model):
    """One angle sector of one camera: the front's r(t) and v(t) sampled from Psi."""

    alpha_deg: float
    """Sector centre: atan2(y - yb, x - xb) in pixel axes (y down), 0-360."""
    status: str = "ok"
    """"ok", or why this sector gave no measurement."""
    front_events: int = 0
    inliers: int = 0
    residual_rms_m: float | None = None
    psi_coefficients: list[float] = Field(default_factory=list)
    """Psi(t) = sum c_k ((t - psi_t_mid_us) / psi_t_scale_us)^k, in metres."""
    psi_t_mid_us: float | None = None
    psi_t_scale_us: float | None = None
    t_us: list[float] = Field(default_factory=list)
    r_m: list[float] = Field(default_factory=list)
    r_low_m: list[float] = Field(default_factory=list)
    r_high_m: list[float] = Field(default_factory=list)
    v_mps: list[float] = Field(default_factory=list)
    velocity_at: list[SectorVelocity] = Field(default_factory=list)


class CameraResult(_Model):
    blast_image_px: tuple[float, float]
    """B: the blast centre projected through the camera model."""
    zeta_m: float
    flash_onset_us: int | None
    hot_pixels: int
    events: int
    angles: list[AngleResult]
    clock: ClockPlacement | None = None
    """How this camera's clock was placed on the master timeline (DESIGN.md, "Analysis")."""


class VelocityAt(_Model):
    """Table II at one distance: the combination over sectors and views."""

    distance_m: float
    velocity_mps: float | None
    """Median over the sectors and views that reach the distance."""
    mean_mps: float | None = None
    std_mps: float | None = None
    count: int = 0
    low_mps: float | None = None
    """Median of the sectors' Eq. 21 lower bounds."""
    high_mps: float | None = None
    per_camera: dict[str, float] = Field(default_factory=dict)
    """Median per camera: every view, placed on the master timeline or not."""
    combined_cameras: list[str] = Field(default_factory=list)
    """The views whose sectors make ``velocity_mps`` (those with a placed clock)."""
    stderr_mps: float | None = None
    """Standard error of ``velocity_mps`` (fieldrig.measure.interval): sectors, fits, views."""
    stderr_views_mps: float | None = None
    """The between-view part of it (0 when the views agree within their noise)."""
    ci95_low_mps: float | None = None
    """Statistical 95 % interval of ``velocity_mps`` (beside Eq. 21's bounds)."""
    ci95_high_mps: float | None = None
    empirical_mps: float | None = None
    """Eq. 19-20 at the station's nominal charge, when it is known."""


class ChargeAt(_Model):
    distance_m: float
    charge_kg: float | None
    low_kg: float | None = None
    """Eq. 21 bounds carried through Eq. 19-20."""
    high_kg: float | None = None
    ci95_low_kg: float | None = None
    """The velocity's statistical 95 % interval carried through Eq. 19-20."""
    ci95_high_kg: float | None = None


class CombinedCharge(_Model):
    charge_kg: float | None
    low_kg: float | None = None
    high_kg: float | None = None
    method: str = ""
    stderr_kg: float | None = None
    """Standard error of ``charge_kg`` (bootstrap over sectors, fit floor, views)."""
    ci95_low_kg: float | None = None
    """Statistical 95 % interval of ``charge_kg``."""
    ci95_high_kg: float | None = None


class MotionFieldTime(_Model):
    """The 3D front at one time: the fitted surface and the points it was fitted to."""

    t_us: float
    mean_radius_m: float
    centre_offset_m: tuple[float, float, float]
    """Shift of the best-fitting sphere's centre from the blast centre."""
    coefficients: list[float]
    """Real spherical-harmonic coefficients of r(n), degrees 0..surface_degree."""
    residual_rms_m: float
    points: int
    directions: list[tuple[float, float, float]] = Field(default_factory=list)
    """World unit vectors from the blast centre to each measured limb point."""
    radii_m: list[float] = Field(default_factory=list)
    cameras: list[str] = Field(default_factory=list)
    """Which view measured each point."""
    projections: dict[str, list[tuple[float, float]]] = Field(default_factory=dict)
    """The fitted surface's limb projected into each view (pixels), Eq. 18."""


class MotionField(_Model):
    surface: str
    surface_degree: int
    times: list[MotionFieldTime]


class GaugeComparison(_Model):
    """One pressure gauge beside the optical measurement where the front passes it (Table II)."""

    name: str
    position_m: tuple[float, float, float]
    distance_m: float
    """From the charge."""
    arrival_s: float
    """Time of arrival on the gauge record (from its trigger, the fire pulse)."""
    rise_us: float
    """10-90 % rise time of the leading edge."""
    peak_kpa: float
    """Peak overpressure: the decay's Friedlander fit at the arrival."""
    raw_peak_kpa: float
    """The record's largest sample (ringing included)."""
    noise_kpa: float
    gauge_velocity_mps: float
    """Rankine-Hugoniot (Eq. 19) of ``peak_kpa``."""
    gauge_charge_kg: float
    """Eq. 19-20 inverted from ``gauge_velocity_mps`` at ``distance_m``."""
    optical_velocity_mps: float | None
    """Median over the sectors whose limb passes near the gauge ("Ours*")."""
    optical_sectors: int
    optical_angle_deg: float | None
    """Median angle between those sectors' limb points and the gauge, from the charge."""
    optical_arrival_s: float | None
    """When those sectors' fronts reach the gauge's distance, after the detonation."""
    empirical_velocity_mps: float | None
    """Eq. 19-20 at the station's nominal charge."""
    empirical_kpa: float | None


class AnalysisResult(_Model):
    """Everything ``fieldrig analyze`` reports (the DESIGN.md contract and more)."""

    format: str = "fieldrig-analysis"
    version: int = 1
    station: str
    detonation_us: float | None
    """Detonation time on the master timeline (see detonation_source)."""
    detonation_source: str
    """"flash" (firelight onset), "hint" (the fire pulse) or "fit" (Eq. 20 arrival)."""
    detonation_fit_us: float | None = None
    """Detonation time implied by the measured R(t) and the combined charge."""
    velocity_at: list[VelocityAt]
    charge_equivalent: list[ChargeAt]
    charge_combined: CombinedCharge
    nominal_charge_kg: float | None = None
    cameras: dict[str, CameraResult]
    motion_field: MotionField | None = None
    gauges: list[GaugeComparison] = Field(default_factory=list)
    """Pressure gauges given to the analysis (``fieldrig analyze --gauge``)."""
    parameters: dict = Field(default_factory=dict)
    """The MeasureConfig used."""
    timings_s: dict[str, float] = Field(default_factory=dict)
    """Wall time per stage."""
