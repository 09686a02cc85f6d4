"""Picture of GORM for one target, like the paper's GORM figure.

Red: the target gripper (on a 0.75 m table); blue arrows: GORM base-pose candidates (trunk
position, arrow = body x axis, i.e. heading and pitch); green cube: the candidate nearest to the
robot's current base pose (black arrow).
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np
import torch

from quadwbg_ms.reach import GORM, GORMConfig, RMConfig, SupportBoxes, load_or_build
from quadwbg_ms.reach.so3 import make_pose, rot_y, rot_z
from quadwbg_ms.robot import spec

logger = logging.getLogger(__name__)


def _gripper_lines(pose: np.ndarray) -> list[np.ndarray]:
    """Polylines of a parallel gripper at a TCP pose (x approach, y closing), in the world."""
    g = spec.GRIPPER
    half = g.max_opening_m / 2
    back = -(g.tcp_x_m - g.finger_x_m) - g.finger_size_m[0]  # finger roots, from the TCP
    local = [np.array([[back, -half, 0], [back, half, 0]]),                      # palm
             np.array([[back, half, 0], [0.02, half, 0]]),                       # left finger
             np.array([[back, -half, 0], [0.02, -half, 0]]),                     # right finger
             np.array([[back, 0, 0], [back - 0.08, 0, 0]])]                      # wrist
    return [p @ pose[:3, :3].T + pose[:3, 3] for p in local]


def _box_edges(lo: np.ndarray, hi: np.ndarray) -> list[np.ndarray]:
    c = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    pairs = [(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7)]
    return [c[[a, b]] for a, b in pairs]


def run(out_dir: Path, table_height_m: float = 0.75, num_candidates: int = 96, seed: int = 0) -> Path:
    """Builds GORM for a grasp on a table and writes ``gorm.png``; returns its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rm = load_or_build(RMConfig(), progress=False)
    # a grasp 10 cm behind the table's front edge (x = 0), approach tilted 0.5 rad from straight
    # down towards +x (away from a robot coming from -x)
    rot = rot_z(torch.tensor([0.0])) @ rot_y(torch.tensor([math.pi / 2 - 0.5]))
    target = make_pose(rot, torch.tensor([[0.1, 0.0, table_height_m + 0.05]]))
    table = SupportBoxes.table(torch.tensor([[0.3, 0.0]]), (0.6, 0.8), torch.tensor([table_height_m]))
    gorm = GORM.build(target, rm, table, GORMConfig(num_candidates=num_candidates),
                      generator=torch.Generator().manual_seed(seed))
    current = make_pose(rot_z(torch.tensor([0.4])), torch.tensor([[-1.6, -0.9, spec.NOMINAL_BASE_HEIGHT_M]]))
    idx, nearest = gorm.nearest(current)
    d_min = float(gorm.min_distance(current)[0])
    cand = gorm.candidates_world()[0, : int(gorm.num_valid[0])].numpy()
    tgt, near, cur = target[0].numpy(), nearest[0].numpy(), current[0].numpy()
    lo = (table.pose[0, 0, :3, 3] - table.half_extents_m[0, 0]).numpy()
    hi = (table.pose[0, 0, :3, 3] + table.half_extents_m[0, 0]).numpy()

    fig = plt.figure(figsize=(13, 6))
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    top = fig.add_subplot(1, 2, 2)
    for ax, dims in ((ax3, [0, 1, 2]), (top, [0, 1])):
        for e in _box_edges(lo, hi):
            ax.plot(*e[:, dims].T, color="0.5", lw=0.8)
        for line in _gripper_lines(tgt):
            ax.plot(*line[:, dims].T, color="red", lw=2.5)
        heading = cand[:, :3, 0] * 0.12
        ax.quiver(*cand[:, dims, 3].T, *heading[:, dims].T, color="tab:blue", alpha=0.7,
                  **({"angles": "xy", "scale_units": "xy", "scale": 1, "width": 0.003} if ax is top else {}))
        ax.scatter(*near[dims, 3][:, None], marker="s", s=120, color="limegreen", edgecolor="k", zorder=5,
                   label=f"nearest candidate (d = {d_min:.2f})")
        ax.quiver(*cur[dims, 3], *(cur[dims, 0] * 0.25), color="k",
                  **({"angles": "xy", "scale_units": "xy", "scale": 1, "width": 0.006} if ax is top else {}))
        ax.plot(*np.stack([cur[dims, 3], near[dims, 3]]).T, "k--", lw=0.8)
    ax3.set_title(f"GORM: {int(gorm.num_valid[0])} candidates (target on a {table_height_m} m table)")
    ax3.set_xlabel("x (m)"), ax3.set_ylabel("y (m)"), ax3.set_zlabel("z (m)")
    ax3.set_box_aspect((1, 1, 0.6))
    top.set_aspect("equal"), top.set_xlabel("x (m)"), top.set_ylabel("y (m)"), top.set_title("top view")
    top.legend(loc="upper right")
    fig.tight_layout()
    path = out_dir / "gorm.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    logger.info("wrote %s (nearest candidate %d, d = %.3f)", path, int(idx[0]), d_min)
    return path
