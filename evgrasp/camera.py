"""The camera model, in one place: DAVIS240 geometry, intrinsics and conventions.

Pixel convention (OpenCV): pixel centres at integer coordinates, (0, 0) the
centre of the top-left pixel, x right, y down.  Camera axes (OpenCV): x right,
y down, z forward.  MuJoCo cameras look along their -z with y up; the fixed
rotation between the two frames is :data:`R_MJCAM_FROM_CV`.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

__all__ = ["CameraModel", "DAVIS240", "R_MJCAM_FROM_CV", "project"]

# A point in OpenCV camera axes expressed in MuJoCo camera axes: flip y and z.
R_MJCAM_FROM_CV = np.diag([1.0, -1.0, -1.0])


@dataclasses.dataclass(frozen=True)
class CameraModel:
    """A pinhole sensor.  Defaults: DAVIS240 (240x180 pixels, 18.5 um pitch, datasheet)
    behind a ~4.5 mm lens."""

    width: int = 240
    height: int = 180
    pixel_pitch_um: float = 18.5  # DAVIS240 datasheet
    focal_length_mm: float = 4.5

    def __post_init__(self):
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ValueError(f"camera resolution must be positive, got {self.width}x{self.height}")
        if self.pixel_pitch_um <= 0 or self.focal_length_mm <= 0:
            raise ValueError("camera pixel_pitch_um and focal_length_mm must be positive")

    @property
    def focal_px(self) -> float:
        return self.focal_length_mm * 1e3 / self.pixel_pitch_um

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsics in the OpenCV pixel convention (square pixels, centred principal point)."""
        f = self.focal_px
        return np.array([[f, 0.0, (self.width - 1) / 2.0], [0.0, f, (self.height - 1) / 2.0], [0.0, 0.0, 1.0]])

    @property
    def fovy_deg(self) -> float:
        """Vertical field of view, as MuJoCo's ``<camera fovy>`` wants it."""
        return math.degrees(2.0 * math.atan(self.height / (2.0 * self.focal_px)))


DAVIS240 = CameraModel()


def project(points_world: np.ndarray, world_from_cam: np.ndarray, K: np.ndarray):
    """Project world points into the image.

    points_world: (..., 3) metres.  world_from_cam: (4, 4) in OpenCV camera axes.
    Returns (uv (..., 2) pixels, depth (...,) metres along the optical axis).
    """
    R, t = world_from_cam[:3, :3], world_from_cam[:3, 3]
    pc = (np.asarray(points_world) - t) @ R  # R^T (p - t), row vectors
    z = pc[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (pc[..., :2] / z[..., None]) * np.array([K[0, 0], K[1, 1]]) + np.array([K[0, 2], K[1, 2]])
    return uv, z
