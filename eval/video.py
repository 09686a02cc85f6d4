"""Episode videos: the third-person view following robot and object, with the wrist RGB as an inset."""

from __future__ import annotations

from pathlib import Path

import numpy as np


class EpisodeVideo:
    """Collects frames of one env (``render_mode="rgb_array"``) and writes an MP4.

    The human render camera is mounted on the task's kinematic ``camera_rig``; before each frame
    the rig is moved to the midpoint of the trunk and the object, so both stay in view while the
    robot walks.

    Args:
        env: the gym env (its ``unwrapped`` has ``camera_rig``, ``base_pose`` and ``object``).
        path: MP4 to write.
        every: capture every this many calls of :meth:`step`.
        fps: frame rate of the file.
    """

    def __init__(self, env, path: Path, every: int = 4, fps: int = 12):
        self.env, self.path, self.every, self.fps = env, Path(path), every, fps
        self.frames: list[np.ndarray] = []
        self.wrist: np.ndarray | None = None
        self._calls = 0

    def set_wrist(self, rgb: np.ndarray) -> None:
        """The latest wrist RGB frame (H, W, 3) uint8, drawn as an inset."""
        self.wrist = np.asarray(rgb)

    def step(self) -> None:
        """Count one env step; capture a frame every ``every`` steps."""
        self._calls += 1
        if (self._calls - 1) % self.every == 0:
            self.capture()

    def capture(self) -> None:
        import cv2
        from mani_skill.utils.structs.pose import Pose

        u = self.env.unwrapped
        mid = (u.base_pose.p[:1] + u.object.pose.p[:1]) / 2
        mid[:, 2] = 0.0
        u.camera_rig.set_pose(Pose.create_from_pq(mid))
        if u.gpu_sim_enabled:
            u.scene._gpu_apply_all()
        frame = u.render()
        frame = np.asarray(frame[0].cpu().numpy() if hasattr(frame, "cpu") else frame[0]).copy()
        if self.wrist is not None:
            h, w = frame.shape[:2]
            iw = w // 3
            ih = int(round(self.wrist.shape[0] * iw / self.wrist.shape[1]))
            inset = cv2.resize(self.wrist[..., :3], (iw, ih), interpolation=cv2.INTER_AREA)
            frame[4:4 + ih, w - iw - 4:w - 4] = inset
        self.frames.append(frame)

    def close(self) -> Path | None:
        """Write the file (nothing when no frame was captured); returns its path."""
        import imageio.v2 as imageio

        if not self.frames:
            return None
        self.path.parent.mkdir(parents=True, exist_ok=True)
        imageio.mimwrite(self.path, self.frames, fps=self.fps, macro_block_size=8)
        self.frames = []
        return self.path
