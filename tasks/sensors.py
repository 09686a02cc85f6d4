"""The wrist D415's observation handling, shared by every task that carries one.

``D415SensorMixin`` (mixed into a ManiSkill ``BaseEnv``) switches the IR dot projector on only
while the IR pair captures, and regroups the three cameras' textures into
``obs["sensor_data"]["wrist"]`` with greyscale IR images.
"""

from __future__ import annotations

import torch

from quadwbg_ms.robot.d415 import PROJECTOR_INTENSITY, WRIST_CAMERAS

IR_CAMERAS = ("wrist_ir_left", "wrist_ir_right")


def to_grey(rgb: torch.Tensor) -> torch.Tensor:
    """ITU-R 601 luma of an (N, H, W, 3) uint8 image, as (N, H, W, 1) uint8 (the IR intensity)."""
    weights = torch.tensor([0.299, 0.587, 0.114], device=rgb.device)
    return (rgb.float() @ weights).round().clamp(0, 255).to(torch.uint8).unsqueeze(-1)


class D415SensorMixin:
    """For envs with ``self.projector_lights`` (list of SAPIEN lights) and the three wrist cameras."""

    projector_lights: list = []

    def _set_projector(self, on: bool) -> None:
        for light in self.projector_lights:
            light.color = [PROJECTOR_INTENSITY if on else 0.0] * 3

    def capture_sensor_data(self):
        """Capture every sensor; the IR dot projector shines only while the IR pair captures
        (the D415's RGB camera has an IR-cut filter, and people cannot see the dots)."""
        for name, sensor in self._sensors.items():
            self._set_projector(name in IR_CAMERAS)
            sensor.capture()
        self._set_projector(False)

    def _get_obs_sensor_data(self, apply_texture_transforms: bool = True) -> dict:
        raw = super()._get_obs_sensor_data(apply_texture_transforms)
        if not apply_texture_transforms or not all(c in raw for c in WRIST_CAMERAS):
            return raw
        rgb_cam, left, right = (raw.pop(c) for c in WRIST_CAMERAS)
        wrist = {}
        if "rgb" in rgb_cam:
            wrist["rgb"] = rgb_cam["rgb"]
            wrist["ir_left"] = to_grey(left["rgb"])
            wrist["ir_right"] = to_grey(right["rgb"])
        if "depth" in left:
            wrist["depth"] = left["depth"]
        if "segmentation" in left:
            wrist["segmentation"] = left["segmentation"]
            wrist["segmentation_rgb"] = rgb_cam["segmentation"]
        raw["wrist"] = wrist
        return raw
