"""Every parameter of the measurement chain, in one object (docs/adr/0003).

The paper (Eq. 5-11) leaves most of these open; each field says what it controls
and docs/measurement.md says why it has its value.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, model_validator


class MeasureConfig(BaseModel):
    """Parameters of polar encoding, ROI, front extraction, fits and uncertainty."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    # --- polar encoding and sectors (III.B.1)
    sector_count: int = Field(default=36, ge=1, le=720)
    """Number of angle sectors; their centres are spread evenly over 360 degrees."""
    sector_width_deg: float = Field(default=4.0, gt=0, le=360)
    """Angular width of each sector; at most the spacing 360/sector_count."""
    first_sector_deg: float = 0.0
    """Centre angle of sector 0: alpha = atan2(y - yb, x - xb) in pixel axes (y down)."""

    # --- cleaning before the d-t diagram
    hot_pixel_events: int = Field(default=40, ge=2)
    """A pixel with more events than this in the recording is hot and dropped.
    A passing front fires a pixel a handful of times."""
    first_events_per_pixel: int = Field(default=1, ge=0)
    """Only each pixel's first events after the flash enter the d-t diagrams (0: all,
    as in the paper). The front is the first disturbance to reach a pixel; what the
    pixel sees after it (refraction behind the front, products) trails the front in
    the d-t diagram and would pull the extraction behind the leading edge."""
    flash_bin_us: int = Field(default=20, gt=0)
    """Bin of the frame-wide event rate used to find the firelight flash."""
    flash_factor: float = Field(default=20.0, gt=1)
    """The flash onset is the first rate bin above this multiple of the median rate."""
    flash_skip_us: int = Field(default=600, ge=0)
    """Events this soon after the flash onset are dropped (the flash lasts ~ 100s of us)."""

    # --- d-t diagram and adaptive ROI (Eq. 5-7)
    d_bin_px: float = Field(default=1.0, gt=0)
    """d resolution of the d-t histogram (one pixel: the sensor's own resolution)."""
    t_bin_us: int = Field(default=20, gt=0)
    """t resolution of the d-t histogram and of the density window."""
    window_radius_m: tuple[float, float] = (2.7, 11.5)
    """Front radii the two annular monitoring windows are placed at (clipped to the
    sector's visible extent): the inner one starts the ROI, the outer one ends it."""
    window_width_px: float = Field(default=12.0, gt=0)
    """Radial width of each annular monitoring window."""
    window_time_us: int = Field(default=1000, gt=0)
    """The front's passage through a window is the densest span of this length; the
    reference point is the median (t, d) of the window's events in that span."""
    roi_band_px: tuple[float, float] = (6.0, 60.0)
    """Smallest and largest q' (band width below the reference line, pixels) tried
    by the expansion search."""
    roi_growth: float = Field(default=0.05, gt=0)
    """The expansion stops when widening q' by one step adds less than this fraction
    of the events already inside (the "no longer increases significantly" of Eq. 6)."""
    roi_tolerance_px: float = Field(default=3.0, ge=0)
    """T of Eq. 7: the margin the extracted front must keep from the ROI's edges."""

    # --- slope-iterative extraction (Eq. 8-11, Algorithm 1)
    density_radius_px: int = Field(default=2, ge=0)
    """q of Eq. 8 along d, in histogram bins (pixels)."""
    density_radius_bins: int = Field(default=2, ge=0)
    """q of Eq. 8 along t, in histogram bins (t_bin_us each)."""
    seed_separation: float = Field(default=0.4, gt=0, lt=1)
    """The two seed events must be at least this fraction of the ROI's time span apart."""
    slope_tolerance: float = Field(default=0.25, gt=0, lt=1)
    """rho of Eq. 11, relative to the reference slope k_tau (|k - k_tau| <= rho k_tau)."""
    rebase_px: float = Field(default=25.0, gt=0)
    """Distance (pixels along d) after which the reference slope is re-based."""

    # --- radius fits and velocity (III.D.1)
    psi_degree: int = Field(default=5, ge=1, le=8)
    """Degree of the polynomial Psi(t) fitted to a sector's whole r(t)."""
    psi_max_points: int = Field(default=1500, ge=10)
    """The global Psi is fitted to at most this many of a sector's front events (an
    even stride in time); the velocities come from the local fits, on every event."""
    local_degree: int = Field(default=3, ge=1, le=5)
    """Degree of the local Psi refitted around each --at distance for its velocity."""
    local_half_width_m: float = Field(default=1.0, gt=0)
    """Half-width in radius of the data the local Psi uses."""
    outlier_sigma: float = Field(default=3.0, gt=1)
    """Residuals beyond this many robust standard deviations are rejected (iterated)."""
    front_quantile: float = Field(default=0.85, gt=0, lt=1)
    """Psi follows this quantile of the front events' radii at each time, not their
    mean. Pixels fire after the front reaches them, never before (latency, a pixel's
    finite response), so the front is the upper envelope of r(t); the lag of the
    late tail changes along the shot and biases a mean fit's slope."""
    quantile_iterations: int = Field(default=12, ge=0)
    """Reweighting steps of the quantile fit (0: plain least squares)."""
    min_front_events: int = Field(default=60, ge=5)
    """A sector with fewer front events than this is not measured."""

    # --- uncertainty (Eq. 21): the paper's error budget
    err_focal_px: float = Field(default=20.0, ge=0)
    err_principal_px: float = Field(default=5.0, ge=0)
    err_extraction_px: float = Field(default=2.0, ge=0)
    err_reprojection_px: float = Field(default=1.0, ge=0)
    err_zeta_m: float = Field(default=0.001, ge=0)

    # --- statistical interval (fieldrig.measure.interval)
    front_offset_px: float = Field(default=0.6, ge=0)
    """Standard deviation (px) of where in its band the extraction puts the front: a
    band of about 2 px, the limb anywhere in it (2 / sqrt(12)). One offset for every
    sector, so it does not average out; it biases the velocity through the curvature
    of r(d) (about 0.06-0.13 % per pixel at 4-8 m on the default station)."""

    @model_validator(mode="after")
    def _sectors_do_not_overlap(self) -> MeasureConfig:
        spacing = 360.0 / self.sector_count
        if self.sector_width_deg > spacing + 1e-9:
            raise ValueError(f"sector_width_deg {self.sector_width_deg} exceeds the spacing "
                             f"{spacing:g} of {self.sector_count} sectors (sectors would overlap)")
        if self.window_radius_m[0] >= self.window_radius_m[1]:
            raise ValueError("window_radius_m must be increasing")
        if self.roi_band_px[0] > self.roi_band_px[1]:
            raise ValueError("roi_band_px must be (smallest, largest)")
        return self

    @property
    def sector_centres_deg(self) -> list[float]:
        spacing = 360.0 / self.sector_count
        return [(self.first_sector_deg + i * spacing) % 360.0 for i in range(self.sector_count)]
