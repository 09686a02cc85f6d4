"""``quadwbg report``: one page with every evaluation's table beside the paper, plots and frames.

Reads the ``<name>.json`` files that ``quadwbg eval ...`` and ``make bench`` wrote (it runs no
evaluation itself, so each figure keeps the trial counts and seeds of the run that made it),
renders a sample perception frame (RGB, IR-left, stereo depth, tracked mask, detected grasps
drawn), and writes ``OUT/index.html`` and ``OUT/report.md`` with the commands to reproduce.
"""

from __future__ import annotations

import html
import json
import logging
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from quadwbg_ms.eval.reach_eval import PAPER_PERCENT as PAPER_REACH

logger = logging.getLogger(__name__)

PAPER_PICKUP = {"Ball": 91.66, "Long Box": 89.67, "Square Box": 90.67, "Bottle": 81.33, "Cup": 89.67,
                "Bowl": 84.33, "Drill": 88.00}
"""The paper's simulated pick-up success per category (Table: Ours; std 3.46)."""
PAPER_PICKUP_ROWS = {
    "gorm": (PAPER_PICKUP, 3.46),
    "vbc": ({"Ball": 57.09, "Long Box": 55.85, "Square Box": 56.47, "Bottle": 50.66, "Cup": 55.85, "Bowl": 52.52,
             "Drill": 54.81}, 2.16),
    "masked_depth": ({"Ball": 55.40, "Long Box": 28.57, "Square Box": 80.00, "Bottle": 56.57, "Cup": 68.01,
                      "Bowl": 58.96, "Drill": 53.33}, 14.53),
}
"""The paper's row beside each planner: Ours, Ours w/o GORM, and VBC beside the masked-depth planner (the
package's stand-in for it: VBC's rewards on the masked depth image); (per category, std)."""


@dataclass
class ReportConfig:
    """Build the report from existing evaluation outputs."""

    out: Path = Path("out/report")
    """Output folder: index.html, report.md, images."""
    inputs: tuple[Path, ...] = field(default_factory=lambda: (Path("out"),))
    """Folders searched (recursively) for grasp.json, loco.json, workspace.json, reach.json,
    pickup_oracle.json, env.json, perception.json and their plots."""
    sample_frame: bool = True
    """Render and annotate one perception frame (about 10 s)."""
    seed: int = 0
    """Seed of the sample frame."""


def _find(inputs, name: str) -> Path | None:
    hits = [p for root in inputs if Path(root).exists() for p in Path(root).rglob(name)]
    return max(hits, key=lambda p: p.stat().st_mtime) if hits else None


def _table(columns: list[str], rows: list[list]) -> tuple[str, str]:
    """The same table as HTML and as Markdown."""
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in columns)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>" for r in rows)
    md = ["| " + " | ".join(map(str, columns)) + " |", "|" + "---|" * len(columns)]
    md += ["| " + " | ".join(map(str, r)) + " |" for r in rows]
    return f"<table><tr>{head}</tr>{body}</table>", "\n".join(md)


def _grasp_section(doc: dict) -> tuple[list[str], list[list]]:
    variants = list(doc["per_category"])
    rows = []
    for cat in sorted(doc["per_category"][variants[0]]):
        row = [cat]
        for v in variants:
            x = doc["per_category"][v].get(cat)
            row.append("–" if x is None else f"{100 * x['success_rate']:.1f} ({x['trials']})")
        row.append(PAPER_PICKUP.get(cat, "–"))
        rows.append(row)
    rows.append(["mean / std"] + [f"{doc['summary'][v]['mean_success_pct']:.1f} / "
                                  f"{doc['summary'][v]['std_across_categories_pct']:.1f}" for v in variants]
                + ["87.9 / 3.46"])
    return ["category", *[f"{v} % (trials)" for v in variants], "paper pick-up %"], rows


def _pickup_section(doc: dict) -> tuple[list[str], list[list]]:
    rows = []
    for cat, by_height in sorted(doc.get("per_category", {}).items()):
        for height, x in sorted(by_height.items()):
            fails = ", ".join(f"{k} {v}" for k, v in x.get("failures", {}).items() if v)
            rows.append([cat, height, f"{100 * x['success_rate']:.1f} ({x['trials']})", fails or "–",
                         PAPER_PICKUP.get(cat, "–")])
    rule = doc.get("settings", {}).get("success_rule", "tcp_distance")
    return ["category", "height (m)", f"success % ({rule}; trials)", "failures", "paper %"], rows


def _planner_pickup_section(doc: dict) -> tuple[list[str], list[list]]:
    rows = []
    for planner, per_cat in doc.get("per_planner", {}).items():
        paper, paper_std = PAPER_PICKUP_ROWS.get(planner, ({}, None))
        for cat, x in per_cat.items():
            fails = ", ".join(f"{k} {v}" for k, v in x.get("failures", {}).items() if v)
            rows.append([planner, cat, f"{100 * x['success_rate']:.1f} ({x['trials']})", fails or "–",
                         paper.get(cat, "–")])
        o = doc.get("overall", {}).get(planner, {})
        if o:
            paper_mean = f"{sum(paper.values()) / len(paper):.1f} ({paper_std})" if paper else "–"
            rows.append([planner, "mean (std)", f"{100 * o['mean_success_rate']:.1f} "
                         f"({100 * o['std_across_categories']:.1f})", "", paper_mean])
    rule = doc.get("settings", {}).get("success_rule", "tcp_distance")
    return ["planner", "category", f"success % ({rule}; trials)", "failures", "paper %"], rows


def reach_table(doc: dict) -> tuple[list[str], list[list]]:
    """reach.json as (header, rows): one row per simulator and policy, then the paper's rows."""
    heights = [str(h) for h in doc["settings"]["heights_m"]]
    paper_heights = [str(h) for h in (0.0, 0.3, 0.75, 1.0)]
    rows = []
    for where, per_policy in doc["figures_percent"].items():
        for name, per_h in per_policy.items():
            n = doc["settings"]["trials_twin" if where == "twin" else "trials_maniskill"]
            rows.append([f"{where}: {name} (n={n})"] + [f"{per_h[h]:.1f}" if h in per_h else "–" for h in heights])
    for where, per_policy in doc.get("ik_reachable_percent", {}).items():  # runs since session 11
        for name, per_h in per_policy.items():
            rows.append([f"{where}: {name}, IK-verified share"]
                        + [f"{per_h[h]:.1f}" if per_h.get(h) is not None else "–" for h in heights])
    for name, vals in PAPER_REACH.items():
        paper = dict(zip(paper_heights, vals))
        rows.append([f"paper: {name}"] + [f"{paper[h]:.1f}" if h in paper else "–" for h in heights])
    return ["policy"] + [f"{float(h):.2f} m" for h in heights], rows


def _generic_rows(doc: dict, keys) -> list[list]:
    return [[k, doc[k]] for k in keys if k in doc]


def sample_frame(out: Path, seed: int = 0) -> Path:
    """Render one GraspEval view, run the pipeline, draw mask and grasps; returns the PNG."""
    import gymnasium as gym
    import imageio.v2 as imageio

    import quadwbg_ms  # noqa: F401
    from quadwbg_ms.demo import colourise_depth
    from quadwbg_ms.perception import Annotation, Perception
    from quadwbg_ms.perception.camera import project_points
    from quadwbg_ms.perception_io import frame_from_obs, target_mask

    env = gym.make("QuadWBG-GraspEval-v1", obs_mode="rgb+depth+segmentation", object_id="mustard",
                   camera_resolution="424x240")
    try:
        obs, _ = env.reset(seed=seed)
        actor = int(env.unwrapped.object._objs[0].per_scene_id)
        frame = frame_from_obs(obs)
        perception = Perception()
        mask, grasps = perception.reset(frame, Annotation.from_mask(target_mask(obs, actor, "rgb")))
    finally:
        env.close()
    overlay = perception.last_output.rgb_in_depth_view.copy()
    overlay[mask] = (0.5 * overlay[mask] + 0.5 * np.array([0, 255, 0])).astype(np.uint8)
    for g in range(min(len(grasps), 5)):
        R, t, w = grasps.rotation_matrices[g], grasps.translations[g], grasps.widths[g]
        tips = np.array([t + R[:, 1] * w / 2, t - R[:, 1] * w / 2, t - R[:, 0] * 0.05])
        uv = project_points(tips, frame.K_ir)[0].astype(int)
        colour = np.array([255, 0, 0]) if g == 0 else np.array([255, 200, 0])
        for a, b in ((0, 1), (2, 2)):
            for s in np.linspace(0, 1, 40):
                u, v = (uv[a] * (1 - s) + uv[b] * s).astype(int)
                if 0 <= v < overlay.shape[0] and 0 <= u < overlay.shape[1]:
                    overlay[max(v - 1, 0):v + 2, max(u - 1, 0):u + 2] = colour
    ir = np.repeat(frame.ir_left[..., None], 3, axis=2)
    depth = colourise_depth(perception.last_output.depth_m, max_m=1.5)
    panel = np.concatenate([np.concatenate([frame.rgb, ir], 1), np.concatenate([depth, overlay], 1)], 0)
    path = out / "sample_frame.png"
    imageio.imwrite(path, panel)
    return path


def build_report(cfg: ReportConfig) -> Path:
    cfg.out.mkdir(parents=True, exist_ok=True)
    sections_html, sections_md = [], []

    def add(title: str, intro: str, table=None, image: Path | None = None, command: str = ""):
        h = [f"<h2>{html.escape(title)}</h2><p>{html.escape(intro)}</p>"]
        m = [f"## {title}", "", intro, ""]
        if table is not None:
            t_html, t_md = _table(*table)
            h.append(t_html)
            m += [t_md, ""]
        if image is not None and image.exists():
            dst = cfg.out / image.name
            if image.resolve() != dst.resolve():
                shutil.copy(image, dst)
            h.append(f'<img src="{html.escape(dst.name)}" style="max-width:100%">')
            m += [f"![{title}]({dst.name})", ""]
        if command:
            h.append(f"<pre>{html.escape(command)}</pre>")
            m += ["```", command, "```", ""]
        sections_html.append("".join(h))
        sections_md.append("\n".join(m))

    found = {name: _find(cfg.inputs, name) for name in
             ("pickup.json", "grasp.json", "pickup_oracle.json", "reach.json", "workspace.json", "loco.json",
              "env.json", "track.json")}
    if found["pickup.json"]:
        doc = json.loads(found["pickup.json"].read_text())
        videos = sorted((found["pickup.json"].parent / "videos").glob("*.mp4"))
        add("Mobile pick-up benchmark (planner, perception in the loop)",
            f"Per planner and category, {doc['trials']} trials per category and height, heights "
            f"{doc['settings']['heights']}; 'vbc' = the VBC-reward planner (the paper's w/o GORM), 'masked_depth' = "
            f"VBC's rewards on the masked wrist depth (beside the paper's VBC row). "
            f"Videos: {', '.join(v.name for v in videos) or 'none'} (in {found['pickup.json'].parent / 'videos'}).",
            _planner_pickup_section(doc),
            command="quadwbg eval pickup --planner gorm --trials-per-object N --workers 2 --out DIR")
    if found["pickup_oracle.json"]:
        doc = json.loads(found["pickup_oracle.json"].read_text())
        add("Pick-up with an oracle base (perception in the loop)",
            "Robot standing at the GORM-nearest base pose; success per category and support height.",
            _pickup_section(doc), command="quadwbg eval pickup --planner oracle --trials-per-object N --out DIR")
    if found["grasp.json"]:
        doc = json.loads(found["grasp.json"].read_text())
        add("Top-1 grasp success (free-floating gripper)",
            f"Per category, {doc['trials']} trials per variant; the paper column is its whole-system pick-up rate.",
            _grasp_section(doc), command="quadwbg eval grasp --trials 30 --out DIR")
    if found["track.json"]:
        doc = json.loads(found["track.json"].read_text())
        rows = [[c, st["trajectories"], st["frames_scored"], "–" if st["mean_iou"] is None else f"{st['mean_iou']:.3f}",
                 st["losses"]] for c, st in [*doc["per_category"].items(), ("all", doc["overall"])]]
        add("Mask tracking on rendered trajectories",
            f"IoU of the tracked mask vs the renderer's segmentation, {doc['settings']['frames']}-frame approach "
            f"trajectories, seeds {doc['seeds']}, heights {doc['settings']['heights']}; a lost target scores 0 "
            f"from then on. The issue's goal: mean IoU >= {doc['target_mean_iou']}.",
            (["category", "trajectories", "frames", "mean IoU", "losses"], rows),
            found["track.json"].parent / "track_iou.png",
            "quadwbg eval track --trajectories-per-category 3 --out DIR")
    if found["workspace.json"]:
        doc = json.loads(found["workspace.json"].read_text())
        ours, paper = doc.get("figures", doc), doc.get("paper", {})
        keys = ["arm_volume_m3", "arm_area_m2", "whole_body_volume_m3", "whole_body_area_m2", "volume_gain",
                "area_gain"]
        rows = [[k, f"{ours[k]:.2f}" if k in ours else "–", paper.get(k, "–")] for k in keys]
        add("Whole-body workspace", "Convex hulls of reachable grasp-target positions.",
            (["figure", "ours", "paper"], rows), found["workspace.json"].parent / "workspace.png",
            "quadwbg eval workspace --out DIR")
    if found["reach.json"]:
        doc = json.loads(found["reach.json"].read_text())
        add("Reachability after step 150", "Mean RM reachability (%) of the target grasp relative to the body, "
            "Cup; n = trials per height. IK-verified: share of trials (%) whose target the arm reaches "
            "(limits, body collision) from the final body pose.", reach_table(doc),
            command="quadwbg eval reach --trials N --out DIR")
    if found["loco.json"]:
        add("5D locomotion", "Command tracking of the low-level controller.", None,
            found["loco.json"].parent / "loco_traces.png", "quadwbg eval loco --episodes 20 --out DIR")
    if found["env.json"]:
        doc = json.loads(found["env.json"].read_text())
        rows = [[r["env_id"], r["obs_mode"], " ".join(f"{k}={v}" for k, v in r.get("kwargs", {}).items()) or "–",
                 f"{r['steps_per_s']:.1f}"] for r in doc["rows"]]
        add("Env speed (CPU)", "One env, random actions.", (["env", "obs", "options", "steps/s"], rows),
            command="make bench")
    if cfg.sample_frame:
        try:
            add("Sample perception frame", "RGB, IR-left with the dot pattern, stereo depth, tracked mask and the "
                "top grasps (red: executed).", image=sample_frame(cfg.out, cfg.seed))
        except Exception as exc:  # the report must still be written; say why the frame is missing
            logger.warning("sample frame failed: %s", exc)
    if not sections_html:
        raise FileNotFoundError(f"no evaluation outputs found under {', '.join(map(str, cfg.inputs))}; "
                                "run `quadwbg eval ...` first")
    page = ("<html><head><meta charset='utf-8'><title>QuadWBG-MS report</title><style>body{font-family:sans-serif;"
            "max-width:1100px;margin:auto}table{border-collapse:collapse}td,th{border:1px solid #999;padding:3px 8px}"
            "</style></head><body><h1>QuadWBG-MS report</h1>" + "".join(sections_html) + "</body></html>")
    (cfg.out / "index.html").write_text(page)
    (cfg.out / "report.md").write_text("# QuadWBG-MS report\n\n" + "\n".join(sections_md))
    return cfg.out / "index.html"
