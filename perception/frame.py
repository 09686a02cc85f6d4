"""The sensor frame handed to perception: plain arrays from the wrist D415 (sim or real)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .camera import D415_BASELINE_M
from .errors import InvalidFrameError

__all__ = ["Frame"]


def _check_transform(name: str, T: np.ndarray) -> None:
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InvalidFrameError(f"{name} must be a finite 4x4 matrix, got shape {T.shape}")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0:
        raise InvalidFrameError(f"{name} rotation block is not a proper rotation")
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0]):
        raise InvalidFrameError(f"{name} last row must be [0, 0, 0, 1]")


def _check_K(name: str, K: np.ndarray) -> None:
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InvalidFrameError(f"{name} must be a finite 3x3 camera matrix with positive focal lengths")


@dataclass
class Frame:
    """One wrist-camera frame (OpenCV camera convention: x right, y down, z forward).

    The depth camera is the IR-left camera: depth, masks and grasps are expressed in its
    frame. The IR pair is rectified with identical intrinsics; the right camera sits
    ``baseline_m`` along +x of the left camera.
    """

    rgb: np.ndarray
    """Colour image, uint8. Shape: (H_rgb, W_rgb, 3)."""
    ir_left: np.ndarray
    """Left IR image lit by the projected dot pattern, uint8. Shape: (H, W)."""
    ir_right: np.ndarray
    """Right IR image, rectified to the left one, uint8. Shape: (H, W)."""
    K_ir: np.ndarray
    """Intrinsics shared by both IR cameras. Shape: (3, 3)."""
    K_rgb: np.ndarray
    """Intrinsics of the RGB camera. Shape: (3, 3)."""
    T_rgb_from_irleft: np.ndarray
    """Rigid transform mapping IR-left-frame points into the RGB camera frame. Shape: (4, 4)."""
    T_base_from_cam: np.ndarray = field(default_factory=lambda: np.eye(4))
    """Rigid transform from the depth (IR-left) camera frame to the robot body frame. Shape: (4, 4)."""
    baseline_m: float = D415_BASELINE_M
    """Stereo baseline between IR-left and IR-right, metres."""
    timestamp_s: float | None = None
    """Capture time in seconds, if known."""
    depth_m: np.ndarray | None = None
    """Depth of the IR-left camera in metres (0 = invalid), when it comes from elsewhere (the
    D415's own depth, or a simulator's ideal depth for ablations); None: stereo-match the IR pair.
    Shape: (H, W)."""
    gravity_base: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, -1.0]))
    """Gravity's direction in the robot body frame (unit; the body's IMU): the perception's "down".
    The default is a level body; a body pitched 0.4 rad to reach a table (the oracle's and GORM's
    bases) otherwise tilts every height the perception measures by as much. Shape: (3,)."""

    def __post_init__(self) -> None:
        self.validate()

    @property
    def down_cam(self) -> np.ndarray:
        """Gravity's direction in the depth camera frame (unit). Shape: (3,)."""
        return self.T_base_from_cam[:3, :3].T @ np.asarray(self.gravity_base, dtype=float)

    @property
    def depth_shape(self) -> tuple[int, int]:
        """``(H, W)`` of the IR / depth images."""
        return self.ir_left.shape[:2]

    def validate(self) -> None:
        """Check shapes, dtypes and transforms.

        Raises:
            InvalidFrameError: On any inconsistency, with a message naming the field.
        """
        for name in ("rgb", "ir_left", "ir_right", "K_ir", "K_rgb", "T_rgb_from_irleft", "T_base_from_cam"):
            if not isinstance(getattr(self, name), np.ndarray):
                raise InvalidFrameError(f"{name} must be a numpy array, got {type(getattr(self, name))}")
        if self.rgb.ndim != 3 or self.rgb.shape[2] != 3 or self.rgb.dtype != np.uint8:
            raise InvalidFrameError(f"rgb must be uint8 (H, W, 3), got {self.rgb.dtype} {self.rgb.shape}")
        for name in ("ir_left", "ir_right"):
            img = getattr(self, name)
            if img.ndim != 2 or img.dtype != np.uint8:
                raise InvalidFrameError(f"{name} must be uint8 (H, W), got {img.dtype} {img.shape}")
        if self.ir_left.shape != self.ir_right.shape:
            raise InvalidFrameError(
                f"ir_left {self.ir_left.shape} and ir_right {self.ir_right.shape} differ in shape"
            )
        _check_K("K_ir", self.K_ir)
        _check_K("K_rgb", self.K_rgb)
        _check_transform("T_rgb_from_irleft", self.T_rgb_from_irleft)
        _check_transform("T_base_from_cam", self.T_base_from_cam)
        if not (np.isfinite(self.baseline_m) and self.baseline_m > 0):
            raise InvalidFrameError(f"baseline_m must be positive, got {self.baseline_m}")
        g = np.asarray(self.gravity_base, dtype=float)
        if g.shape != (3,) or not np.all(np.isfinite(g)) or abs(float(np.linalg.norm(g)) - 1.0) > 1e-3:
            raise InvalidFrameError(f"gravity_base must be a finite unit 3-vector, got {self.gravity_base!r}")
        if self.depth_m is not None:
            depth = np.asarray(self.depth_m)
            if depth.shape != self.ir_left.shape[:2] or not np.all(np.isfinite(depth)):
                raise InvalidFrameError(f"depth_m must be finite with shape {self.ir_left.shape[:2]}, "
                                        f"got {depth.shape}")
