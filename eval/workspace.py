"""Whole-body workspace vs arm workspace (paper §IV-A, Fig. "combined"): hull volumes and areas.

``run(out_dir, **settings)`` prints the figures beside the paper's, writes ``workspace.json``
(figures, settings, seed, package version) and ``workspace.png`` (both hulls).
Settings are the fields of :class:`quadwbg_ms.reach.workspace.WorkspaceConfig`.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

import quadwbg_ms
from quadwbg_ms.reach.workspace import WorkspaceConfig, WorkspaceResult, compute_workspace

logger = logging.getLogger(__name__)

PAPER = {"arm_volume_m3": 1.4, "arm_area_m2": 6.4, "whole_body_volume_m3": 2.15, "whole_body_area_m2": 8.54,
         "volume_gain": 0.54, "area_gain": 0.33}
"""The paper's figures (§IV-A: +54 % volume, +33 % area)."""


def _table(ours: dict) -> str:
    rows = [("arm volume (m^3)", "arm_volume_m3", "{:.2f}"), ("arm area (m^2)", "arm_area_m2", "{:.2f}"),
            ("whole-body volume (m^3)", "whole_body_volume_m3", "{:.2f}"),
            ("whole-body area (m^2)", "whole_body_area_m2", "{:.2f}"),
            ("volume gain", "volume_gain", "{:+.0%}"), ("area gain", "area_gain", "{:+.0%}")]
    lines = [f"{'workspace (convex hull)':<26}{'ours':>10}{'paper':>10}", "-" * 46]
    for label, key, fmt in rows:
        lines.append(f"{label:<26}{fmt.format(ours[key]):>10}{fmt.format(PAPER[key]):>10}")
    return "\n".join(lines)


def plot_hulls(result: WorkspaceResult, path: Path) -> Path:
    """Both hulls in 3D (arm: blue, whole body: orange) and their side view (x-z)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy.spatial import ConvexHull

    fig = plt.figure(figsize=(12, 5.5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    side = fig.add_subplot(1, 2, 2)
    for pts, colour, label in ((result.whole_body_points_m, "tab:orange", "whole body"),
                               (result.arm_points_m, "tab:blue", "arm at nominal pose")):
        hull = ConvexHull(pts)
        ax.plot_trisurf(pts[:, 0], pts[:, 1], pts[:, 2], triangles=hull.simplices, color=colour, alpha=0.25,
                        edgecolor=colour, linewidth=0.2)
        hull2 = ConvexHull(pts[:, [0, 2]])
        loop = np.append(hull2.vertices, hull2.vertices[0])
        side.fill(pts[loop, 0], pts[loop, 2], color=colour, alpha=0.3, label=label)
        side.plot(pts[loop, 0], pts[loop, 2], color=colour)
    ax.set_xlabel("x (m)"), ax.set_ylabel("y (m)"), ax.set_zlabel("z (m)")
    ax.set_title(f"arm {result.arm_volume_m3:.2f} m³, whole body {result.whole_body_volume_m3:.2f} m³")
    ax.set_box_aspect((1, 1, 0.7))
    side.axhline(0.0, color="k", lw=0.8)
    side.set_aspect("equal"), side.set_xlabel("x forward (m)"), side.set_ylabel("z up (m)")
    side.set_title("side view (floor at z = 0)")
    side.legend(loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def run(out_dir: Path, **settings) -> dict:
    """Computes both workspaces, prints the table, writes ``workspace.json`` and ``workspace.png``.

    Args:
        out_dir: output folder (created).
        **settings: overrides of :class:`WorkspaceConfig` fields (e.g. ``num_samples=100_000``).

    Returns:
        The JSON payload (figures, paper figures, settings, version, paths).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    config = WorkspaceConfig(**settings)
    t0 = time.perf_counter()
    result = compute_workspace(config)
    ours = {"arm_volume_m3": result.arm_volume_m3, "arm_area_m2": result.arm_area_m2,
            "whole_body_volume_m3": result.whole_body_volume_m3, "whole_body_area_m2": result.whole_body_area_m2,
            "volume_gain": result.volume_gain, "area_gain": result.area_gain}
    print(_table(ours))  # the eval's table output
    png = plot_hulls(result, out_dir / "workspace.png")
    payload = {"figures": ours, "paper": PAPER, "settings": asdict(config), "seed": config.seed,
               "num_valid_samples": result.num_valid_samples, "time_s": time.perf_counter() - t0,
               "quadwbg_ms_version": quadwbg_ms.__version__, "plot": str(png)}
    (out_dir / "workspace.json").write_text(json.dumps(payload, indent=2))
    logger.info("wrote %s", out_dir / "workspace.json")
    return payload
