"""The paper's measurement chain (docs/measurement.md): events -> fronts -> radius,
velocity, 3D motion field, charge equivalent.

Entry point: :func:`analyze` (station + events per camera on the master timeline).
"""

from fieldrig.measure.analysis import (
    DEFAULT_DISTANCES_M,
    AnalysisError,
    Measurement,
    SectorFit,
    analyze,
)
from fieldrig.measure.config import MeasureConfig
from fieldrig.measure.extract import CameraFronts, Roi, SectorFront, extract_camera, find_flash
from fieldrig.measure.fit import Psi, robust_polyfit, velocity_at
from fieldrig.measure.polar import PolarMap, limb_radius, tangent_points
from fieldrig.measure.result import (
    AnalysisResult,
    AngleResult,
    CameraResult,
    ChargeAt,
    CombinedCharge,
    MotionField,
    MotionFieldTime,
    SectorVelocity,
    VelocityAt,
)
from fieldrig.measure.summary import summary_table

__all__ = [
    "DEFAULT_DISTANCES_M",
    "AnalysisError",
    "AnalysisResult",
    "AngleResult",
    "CameraFronts",
    "CameraResult",
    "ChargeAt",
    "CombinedCharge",
    "MeasureConfig",
    "Measurement",
    "MotionField",
    "MotionFieldTime",
    "PolarMap",
    "Psi",
    "Roi",
    "SectorFit",
    "SectorFront",
    "SectorVelocity",
    "VelocityAt",
    "analyze",
    "extract_camera",
    "find_flash",
    "limb_radius",
    "robust_polyfit",
    "summary_table",
    "tangent_points",
    "velocity_at",
]
