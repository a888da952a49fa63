"""Settings of the simulated rig: one pydantic model, defaults = the paper's experiment.

Layered: these defaults, then the station file's ``[sim]`` table, then the command
line (:func:`resolve_config`). Unknown keys are errors that name the key.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from fieldrig.errors import FieldrigError
from fieldrig.station import describe_validation

Vec3 = Annotated[list[Annotated[float, Field(ge=-1e3, le=1e3)]], Field(min_length=3, max_length=3)]

MAX_TIME_US = 10**12
"""Master times (detonation, pulse epoch) within 11 days of the clock's zero."""
MAX_OFFSET_US = 3.6e9
"""A slave clock's offset: within an hour of the master's."""
MAX_DRIFT_PPM = 1000.0
"""Crystal clocks drift tens of ppm; a thousand is a broken one."""


class SimError(FieldrigError, ValueError):
    """Simulator settings that cannot be used; the message names the key and its source."""


class _Strict(BaseModel):
    # As the station model: no boolean for a number, every float finite, each key bounded.
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


class CameraClock(_Strict):
    """A slave camera's true clock; unset parts are drawn from the seed."""

    offset_us: float | None = Field(default=None, ge=-MAX_OFFSET_US, le=MAX_OFFSET_US)
    """Master minus local time (us) at local time 0; drawn in [-max_offset_s, 0) s if unset."""
    drift_ppm: float | None = Field(default=None, ge=-MAX_DRIFT_PPM, le=MAX_DRIFT_PPM)
    """How much faster the master runs, ppm; drawn in +-max_drift_ppm if unset."""


class Faults(_Strict):
    """Fault injection for the sync and health checks."""

    disconnected_trigger: list[str] = Field(default_factory=list)
    """Cameras whose trigger input is unplugged: they record no pulse edges."""
    missed_pulses: dict[str, Annotated[float, Field(ge=0, le=1)]] = Field(default_factory=dict)
    """Camera -> fraction of pulses (both edges) it misses, chosen by the seed."""
    trigger_residual_us: dict[str, Annotated[float, Field(ge=-1e6, le=1e6)]] = Field(default_factory=dict)
    """Camera -> delay (us) of its trigger input relative to its events: a clock fitted
    from the edges is off by this much, which only the LED check can reveal."""

    def cameras(self) -> set[str]:
        return set(self.disconnected_trigger) | set(self.missed_pulses) | set(self.trigger_residual_us)


class Gauge(_Strict):
    """A free-field pressure gauge in the scene."""

    name: str = Field(min_length=1, pattern=r"^[A-Za-z0-9_.-]+$")
    position_m: Vec3


def _paper_gauges() -> list[Gauge]:
    """4, 6 and 8 m from the default charge at its height, in directions the views' limbs
    pass (perpendicular to the middle, right and left camera's line of sight)."""
    return [Gauge(name="p4", position_m=[4.0, 0.0, 1.5]),
            Gauge(name="p6", position_m=[-5.226, 2.946, 1.5]),
            Gauge(name="p8", position_m=[6.968, -3.928, 1.5])]


class GaugeSettings(_Strict):
    """The simulated gauges and their response (sim/gauges.py)."""

    gauges: list[Gauge] = Field(default_factory=_paper_gauges, max_length=64)
    sample_hz: float = Field(default=1e6, gt=0, le=1e7)
    rise_us: float = Field(default=6.0, ge=0, le=10_000)
    """Linear rise of the recorded front from the true arrival."""
    ring_hz: float = Field(default=80e3, gt=0, le=1e7)
    """The gauge's resonance, excited by the front."""
    ring: float = Field(default=0.35, ge=0, le=10)
    """Ringing amplitude as a fraction of the peak overpressure."""
    ring_decay_us: float = Field(default=30.0, gt=0, le=1e6)
    noise_kpa: float = Field(default=0.3, ge=0, le=1000)
    """Standard deviation of the recorder's noise."""
    record_ms: Annotated[list[Annotated[float, Field(ge=-1000, le=1000)]],
                         Field(min_length=2, max_length=2)] = Field(default_factory=lambda: [-2.0, 30.0])
    """Recorded span [start, end] around the detonation (the recorder triggers on the fire
    pulse). A list, as TOML writes it (the strict model takes no list for a tuple)."""

    @field_validator("record_ms")
    @classmethod
    def _span(cls, span: list[float]) -> list[float]:
        if span[0] >= span[1]:
            raise ValueError(f"the span's start {span[0]:g} ms is not before its end {span[1]:g} ms")
        return span


class Effects(_Strict):
    """Harder scenes: effects beyond the default scene, each off at its default
    (docs/simulator.md; their velocity bias in docs/measurement.md)."""

    front_thickness_px: float = Field(default=0.0, ge=0, le=100)
    """Refractive zone behind the front: each pixel's response spreads over the band
    plus this many pixels of the front's passage."""
    refraction_shift_px: float = Field(default=0.0, ge=0, le=100)
    """The front's refractive profile shifts the background texture by this much ahead
    of it (schlieren): pixels start firing that many pixels before the limb."""
    refraction_texture: float = Field(default=0.0, ge=0, le=1)
    """Share of a pixel's front response set by the texture's gradient there (a shifted
    texture changes the image only where it has edges): 0 = none, 1 = all."""
    pixel_latency_us: float = Field(default=0.0, ge=0, le=100_000)
    """Mean fixed latency of a pixel (log-normal across pixels, longer where dimmer)."""
    refractory_us: float = Field(default=0.0, ge=0, le=100_000)
    """After an event a pixel is blind this long: a burst holds at most its width /
    refractory period + 1 events."""
    threshold_mismatch: float = Field(default=0.0, ge=0, le=0.5)
    """Relative standard deviation of the pixels' contrast thresholds: a higher one
    fires fewer events and later in the band."""
    ground_reflection: float = Field(default=0.0, ge=0, le=2)
    """Strength (events, relative to the direct front) of the front reflected by the
    ground, a sphere about the charge's mirror image below the ground."""
    wind_mps: Vec3 = Field(default_factory=lambda: [0.0, 0.0, 0.0])
    """The products cloud drifts with this wind (world frame)."""
    occlusion: dict[str, Annotated[list[Annotated[float, Field(ge=-4096, le=8192)]],
                                   Field(min_length=4, max_length=4)]] = Field(
        default_factory=dict)
    """Camera -> [x0, y0, x1, y1]: pixels hidden by an object (no blast events there)."""

    def changes_front(self, camera: str) -> bool:
        """Whether the direct front's bursts of ``camera`` differ from the default scene's."""
        return bool(self.front_thickness_px or self.refraction_shift_px or self.refraction_texture
                    or self.pixel_latency_us or self.refractory_us or self.threshold_mismatch
                    or camera in self.occlusion)


class SimConfig(_Strict):
    """Everything the simulated rig needs beyond the station file."""

    seed: int = Field(default=1, ge=0, le=2**32 - 1)
    """Fixes every random choice: clocks, textures, every event."""
    charge_kg: float | None = Field(default=None, gt=0, le=100_000)
    """TNT equivalent; default: the station's blast.charge_kg, else 0.6 kg (the paper)."""
    detonation_time_us: int | None = Field(default=None, ge=0, le=MAX_TIME_US)
    """Master time of detonation; None leaves the rig unarmed until SimRig.detonate()
    (simulate_shot then fires at DEFAULT_FIRE_US)."""
    asymmetry: float = Field(default=0.0, ge=-0.3, le=0.3)
    """Amplitude a of the direction-dependent speed factor 1 + a * Y(n); 0 = a sphere."""
    asymmetry_order: Literal[1, 2] = 2
    """Y(n): 1 -> n.axis (faster one way), 2 -> (3 (n.axis)^2 - 1) / 2 (faster along the axis)."""
    asymmetry_axis: Vec3 = Field(default_factory=lambda: [1.0, 0.0, 0.0])
    """Axis of the harmonic in the world frame (normalised)."""
    band_px: float = Field(default=2.0, gt=0, le=100)
    """Width of the bright band at the front, pixels: a pixel fires over the band's transit."""
    front_events_per_pixel: float = Field(default=6.0, ge=0, le=1000)
    """Mean events a pixel emits as the front passes, at mid texture."""
    on_fraction: float = Field(default=0.6, ge=0, le=1)
    """Share of the front's events that are ON (the rest are OFF, after the band)."""
    latency_jitter_us: float = Field(default=8.0, ge=0, le=1e6)
    """Standard deviation of each event's latency (normal, clipped at 4 sigma)."""
    texture_contrast: float = Field(default=0.8, ge=0, le=1)
    """How much the background texture varies the response: gain in [1 - c, 1 + c]."""
    texture_scale_px: float = Field(default=24.0, gt=0, le=4096)
    """Correlation length of the background texture, pixels."""
    background_hz: float = Field(default=0.5, ge=0, le=10_000)
    """Background activity per pixel (0.1-1 Hz on the paper's sensors)."""
    hot_pixels: int = Field(default=20, ge=0, le=100_000)
    """Number of hot pixels per camera (positions drawn from the seed)."""
    hot_pixel_hz: float = Field(default=500.0, ge=0, le=1e6)
    """Mean rate of a hot pixel; each draws its own in [0.5, 1.5] x this."""
    flash: bool = True
    """The firelight flash: most pixels fire ON then OFF within a few hundred us."""
    flash_strength: float = Field(default=1.0, ge=0, le=100)
    """Mean ON (and OFF) events per pixel in the flash, at mid texture."""
    cloud: bool = True
    """The detonation-products cloud: dense activity inside its projected disc."""
    cloud_radius_m: float = Field(default=2.5, gt=0, le=1000)
    """Final radius of the products cloud (2-3 m for 600 g)."""
    cloud_growth_ms: float = Field(default=3.0, gt=0, le=60_000)
    """Time constant of the cloud's growth: r = r_max (1 - exp(-t / tau))."""
    cloud_hz: float = Field(default=500.0, ge=0, le=1e6)
    """Event rate per pixel inside the cloud's disc, at mid texture."""
    cloud_duration_ms: float = Field(default=100.0, gt=0, le=3_600_000)
    """The cloud emits until this long after detonation (the products stop glowing and
    moving): a live rig runs for hours, and a cloud that never ended would be the
    whole simulator's cost after the first shot. Longer than any front (40 ms here)."""
    led: bool = True
    """The LED marker (needs a [led] table in the station)."""
    led_blob_px: float = Field(default=1.5, gt=0, le=100)
    """Radius of the LED's image blob, pixels."""
    led_events_per_edge: float = Field(default=3.0, gt=0, le=1000)
    """Events at each LED edge from the blob's centre pixel (fewer towards its rim)."""
    led_latency_us: float = Field(default=5.0, ge=0, le=1e6)
    """Mean delay of the LED events after the drive edge."""
    prerender_ms: float | None = Field(default=None, gt=0, le=60_000)
    """How long after detonation the live path pre-renders the blast (flash, front,
    cloud); unset: until the camera's last flash, front or cloud event. Beyond it only
    the time-absolute sources (LED, hot pixels, background) remain."""
    pulse_epoch_us: int = Field(default=0, ge=-MAX_TIME_US, le=MAX_TIME_US)
    """Master time of pulse 0 of the controller's train (the LED is driven in phase).
    The train starts there: no pulse before it."""
    clock_source: Literal["coded", "plain", "cable", "none"] = "coded"
    """What ties the cameras' clocks together (docs/sync.md): ``coded``, the pulse box's
    coded train on every trigger-in; ``plain``, a periodic train without a code (every
    pulse ``pulse_width_us`` wide) from ``pulse_epoch_us``; ``cable``, every camera
    stamps on the master clock (a vendor sync cable) and trigger-in carries nothing;
    ``none``, free-running clocks and no trigger edges. Cameras with ``sync = "cable"``
    in the station share the master clock whatever the source."""
    plain_marker: bool = False
    """With ``clock_source = "plain"``: pulse 0 is a marker, twice as wide as the others."""
    max_offset_s: float = Field(default=2.0, ge=0, le=MAX_OFFSET_US / 1e6)
    """Slave clock offsets are drawn in [-max_offset_s, 0) s (local clocks run ahead,
    so local times stay positive)."""
    max_drift_ppm: float = Field(default=50.0, ge=0, le=MAX_DRIFT_PPM)
    """Slave clock drifts are drawn in +-max_drift_ppm."""
    clocks: dict[str, CameraClock] = Field(default_factory=dict)
    """Camera -> given clock parameters (the rest are drawn from the seed)."""
    faults: Faults = Field(default_factory=Faults)
    """Fault injection (none by default)."""
    effects: Effects = Field(default_factory=Effects)
    """Harder scenes (none by default)."""
    gauges: GaugeSettings = Field(default_factory=GaugeSettings)
    """Pressure gauges whose records `fieldrig demo` and `simulate --gauges` write."""

    @field_validator("asymmetry_axis")
    @classmethod
    def _axis_has_a_direction(cls, axis: list[float]) -> list[float]:
        if sum(a * a for a in axis) < 1e-12:
            raise ValueError("the zero vector has no direction")
        return axis

    @classmethod
    def model_validate(cls, obj: Any, **kwargs: Any) -> SimConfig:
        """Validate a ``[sim]`` table; errors are a :class:`SimError` naming each key."""
        return cls.from_table(obj, "station [sim]", **kwargs)

    @classmethod
    def from_table(cls, table: Any, source: str, **kwargs: Any) -> SimConfig:
        """Validate settings from ``source`` (named in the error with each bad key)."""
        try:
            return super().model_validate(table, **kwargs)
        except ValidationError as error:
            raise SimError(f"{source}: {describe_validation(error, prefix=('sim',))}") from None


def resolve_config(station_sim: dict[str, Any], overrides: dict[str, Any] | None = None,
                   source: str = "station") -> SimConfig:
    """Defaults <- the station's ``[sim]`` table <- ``overrides`` (None values ignored)."""
    data = dict(station_sim)
    data.update({k: v for k, v in (overrides or {}).items() if v is not None})
    return SimConfig.from_table(data, source)
