"""One camera's intrinsics and extrinsics from marker pixels at surveyed world points.

The station's pinhole model (fieldrig.station): X_cam = R (X - C), u = f X/Z + cx,
v = f Y/Z + cy; nine parameters (f, cx, cy, the rotation, the optical centre C).
A direct linear transform (Hartley-normalised, SVD) gives the 3x4 projection and,
by RQ decomposition, a start; Levenberg-Marquardt (scipy.optimize.least_squares)
minimises the reprojection error over the nine parameters. The covariance of the
parameters is s^2 (J^T J)^-1 at the optimum, s^2 the residual variance.

Chosen over OpenCV (calibrateCamera / solvePnP) by measurement (docs/calibration.md):
on the simulated surveys both reach the same parameters within their noise, and
this avoids a 60 MB dependency for nine parameters.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from fieldrig.errors import FieldrigError

MIN_POINTS = 6
"""A DLT needs six points not all on one plane (11 unknowns, 2 equations each)."""


class CalibrationError(FieldrigError):
    """The markers cannot calibrate the camera; the message names the camera and why."""


@dataclass(frozen=True)
class CameraSolution:
    """A calibrated camera: the station model's parameters, their errors and residuals."""

    focal_px: float
    principal_px: tuple[float, float]
    rotation: np.ndarray
    """World -> camera rotation (3x3)."""
    position_m: np.ndarray
    """Optical centre in the world frame."""
    residuals_px: np.ndarray
    """(points, 2): projected minus observed, per point."""
    stderr: dict[str, float]
    """Standard errors: focal_px, cx_px, cy_px, position x/y/z (m), rotation x/y/z (rad)."""

    @property
    def reprojection_px(self) -> np.ndarray:
        """Per point: |projected - observed| (pixels)."""
        return np.hypot(self.residuals_px[:, 0], self.residuals_px[:, 1])

    @property
    def translation_m(self) -> np.ndarray:
        """t of X_cam = R X + t (Table I's translation vector): -R C."""
        return -self.rotation @ self.position_m

    def euler_xyz_rad(self) -> np.ndarray:
        """The rotation as extrinsic x-y-z Euler angles (scipy's 'xyz'), radians."""
        return Rotation.from_matrix(self.rotation).as_euler("xyz")


def project(focal: float, cx: float, cy: float, rotation: np.ndarray, centre: np.ndarray,
            world: np.ndarray) -> np.ndarray:
    """Pixels (n, 2) of world points (n, 3) through the station's pinhole model."""
    cam = (np.asarray(world, float) - centre) @ rotation.T
    return np.stack([focal * cam[:, 0] / cam[:, 2] + cx, focal * cam[:, 1] / cam[:, 2] + cy], axis=1)


def _normaliser(points: np.ndarray) -> np.ndarray:
    """Hartley's similarity: centroid to the origin, mean distance sqrt(dim)."""
    dim = points.shape[1]
    centre = points.mean(axis=0)
    scale = np.sqrt(dim) / max(np.mean(np.linalg.norm(points - centre, axis=1)), 1e-12)
    t = np.eye(dim + 1)
    t[:dim, :dim] *= scale
    t[:dim, dim] = -scale * centre
    return t


def dlt(world: np.ndarray, image: np.ndarray) -> np.ndarray:
    """The 3x4 projection matrix (up to scale) from >= 6 correspondences."""
    t_world, t_image = _normaliser(world), _normaliser(image)
    w = (np.c_[world, np.ones(len(world))] @ t_world.T)
    x = (np.c_[image, np.ones(len(image))] @ t_image.T)
    rows = []
    for (u, v, _), point in zip(x, w, strict=True):
        rows.append(np.r_[point, np.zeros(4), -u * point])
        rows.append(np.r_[np.zeros(4), point, -v * point])
    _, _, vt = np.linalg.svd(np.asarray(rows))
    p = vt[-1].reshape(3, 4)
    return np.linalg.inv(t_image) @ p @ t_world


def decompose(p: np.ndarray) -> tuple[float, float, float, np.ndarray, np.ndarray]:
    """(f, cx, cy, R, C) of a projection matrix: RQ of its left 3x3, signs fixed so the
    focal lengths are positive and R a rotation; f the mean of fx and fy."""
    m = p[:, :3]
    centre = -np.linalg.solve(m, p[:, 3])
    # RQ via QR of the flipped transpose
    flip = np.flipud(np.eye(3))
    q, r = np.linalg.qr((flip @ m).T)
    k = flip @ r.T @ flip
    rotation = flip @ q.T
    signs = np.diag(np.sign(np.diag(k)))
    k, rotation = k @ signs, signs @ rotation
    if np.linalg.det(rotation) < 0:  # P was found up to a negative scale
        rotation = -rotation
    k = k / k[2, 2]
    return float(0.5 * (k[0, 0] + k[1, 1])), float(k[0, 2]), float(k[1, 2]), rotation, centre


def solve_camera(world: np.ndarray, image: np.ndarray, name: str = "camera") -> CameraSolution:
    """Calibrate one camera from world points (n, 3) and their marker pixels (n, 2)."""
    world = np.asarray(world, float)
    image = np.asarray(image, float)
    if len(world) != len(image):
        raise CalibrationError(f"{name}: {len(world)} world points but {len(image)} pixels")
    if len(world) < MIN_POINTS:
        raise CalibrationError(f"{name}: {len(world)} markers found, a calibration needs at "
                               f"least {MIN_POINTS} (not all on one plane)")
    spread = np.linalg.svd(world - world.mean(axis=0), compute_uv=False)
    if spread[-1] < 1e-3 * spread[0]:
        raise CalibrationError(f"{name}: the markers lie on one plane (or line); a DLT needs "
                               f"points off it (spread {spread.round(3).tolist()} m)")
    focal, cx, cy, rotation, centre = decompose(dlt(world, image))
    start = np.r_[focal, cx, cy, Rotation.from_matrix(rotation).as_rotvec(), centre]

    def residual(params: np.ndarray) -> np.ndarray:
        r = Rotation.from_rotvec(params[3:6]).as_matrix()
        return (project(params[0], params[1], params[2], r, params[6:9], world) - image).ravel()

    fit = least_squares(residual, start, method="lm", x_scale="jac")
    if not fit.success:
        raise CalibrationError(f"{name}: Levenberg-Marquardt did not converge: {fit.message}")
    params = fit.x
    residuals = residual(params).reshape(-1, 2)
    dof = residuals.size - params.size
    variance = float(np.sum(residuals**2) / dof) if dof > 0 else float("nan")
    try:
        covariance = variance * np.linalg.inv(fit.jac.T @ fit.jac)
        errors = np.sqrt(np.clip(np.diag(covariance), 0, None))
    except np.linalg.LinAlgError:
        errors = np.full(params.size, np.nan)
    labels = ("focal_px", "cx_px", "cy_px", "rotation_x_rad", "rotation_y_rad", "rotation_z_rad",
              "position_x_m", "position_y_m", "position_z_m")
    return CameraSolution(
        focal_px=float(params[0]), principal_px=(float(params[1]), float(params[2])),
        rotation=Rotation.from_rotvec(params[3:6]).as_matrix(), position_m=params[6:9].copy(),
        residuals_px=residuals, stderr=dict(zip(labels, map(float, errors), strict=True)))
