"""A camera's clock relative to the master timeline.

``t_master = t_local + offset_us + drift_ppm * 1e-6 * (t_local - reference_us)``.
Fitted from trigger edges by :mod:`fieldrig.sync`; stored with every camera in a
recording; the simulator's ground truth uses the same model.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field


class ClockModel(BaseModel):
    """Maps one camera's local microseconds onto the master timeline."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    offset_us: float = 0.0
    """Master time minus local time at ``reference_us``."""
    drift_ppm: float = 0.0
    """How much faster the master runs than this clock, in parts per million."""
    reference_us: float = 0.0
    """Local time about which the drift is applied (keeps the fit well conditioned)."""
    method: Literal["identity", "pulse", "plain", "cable", "flash", "truth"] = "identity"
    """How the model was obtained (docs/sync.md; ``truth``: the simulator's own clock)."""
    residual_rms_us: float | None = None
    """RMS of the fit's residuals over the matched edges."""
    edges_used: int = Field(default=0, ge=0)

    def to_master(self, t_local: np.ndarray) -> np.ndarray:
        """Local integer microseconds to master integer microseconds (rounded)."""
        t = np.asarray(t_local, dtype=np.int64)
        if self.offset_us == 0.0 and self.drift_ppm == 0.0:
            return t.copy()
        correction = self.offset_us + self.drift_ppm * 1e-6 * (t - self.reference_us)
        return t + np.rint(correction).astype(np.int64)

    def to_local(self, t_master: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`to_master` (float, exact to well under a microsecond)."""
        t = np.asarray(t_master, dtype=float)
        k = self.drift_ppm * 1e-6
        return (t - self.offset_us + k * self.reference_us) / (1.0 + k)


ClockSource = Literal["pulse", "plain", "cable", "flash", "identity"]
"""How a camera's clock was placed on the master timeline (DESIGN.md, "Analysis")."""


class ClockPlacement(BaseModel):
    """A camera's clock as the analysis reports it: what placed it, how well, or why not.

    ``status`` is ``unplaced`` when no source the recording supports could place the
    camera; it then counts only per view, and ``reason`` says why.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    source: ClockSource
    status: Literal["ok", "unplaced"]
    offset_us: float | None = None
    """Master minus local time at the model's reference (``reference_us``)."""
    uncertainty_us: float | None = None
    """Standard uncertainty of the offset (None: not measured)."""
    reason: str = ""
    """Why the camera is unplaced, or a warning when it is placed."""
    drift_ppm: float | None = None
    reference_us: float | None = None
    requested: str = "auto"
    """The station camera's ``sync`` key."""
    model: ClockModel | None = Field(default=None, exclude=True)
    """The model that maps the camera's events (None when unplaced)."""

    @property
    def ok(self) -> bool:
        return self.status == "ok"
