"""``quadwbg export``: a rendered, sharded, resumable dataset of ``QuadWBG-PickUp-v1`` frames.

Per frame: wrist RGB, IR pair, stereo (SGBM) and ideal depth, both segmentations, the three
cameras' intrinsics/extrinsics, object and robot poses, and detector-made grasp labels in the
IR-left frame (layout: :mod:`quadwbg_ms.dataset.schema`). Episode ``e`` resets with seed
``seed + e``; shard ``s`` holds frames ``[s * shard_size, (s + 1) * shard_size)`` and episodes
``s * E ...`` (``E`` = ceil(shard_size / frames_per_episode)), so every shard can be made
alone and a rerun with the same ``--out`` skips the shards whose sha256 matches the manifest.
A shard in progress is ``shard_XXXXX.h5.partial`` until it is complete.
"""

from __future__ import annotations

import logging
import math
import shutil
import tempfile
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np

from quadwbg_ms.dataset import manifest as mf
from quadwbg_ms.dataset.grasp_labels import GraspLabelConfig, cached_object_grasp_labels
from quadwbg_ms.dataset.schema import grasp_label_name, shard_name
from quadwbg_ms.dataset.scripted_views import ViewScript
from quadwbg_ms.dataset.writer import ShardWriter

logger = logging.getLogger(__name__)


@dataclass
class ExportConfig:
    """Rendered dataset export of QuadWBG-PickUp-v1 (sharded HDF5, manifest with sha256, resumable)."""

    out: Path = Path("out/export")
    """Output folder; a rerun with the same settings resumes (finished shards are skipped)."""
    frames: int = 1000
    """Frames to export in total (>= 1)."""
    shard_size: int = 100
    """Frames per HDF5 shard (>= 1)."""
    seed: int = 0
    """Episode e resets QuadWBG-PickUp-v1 with seed + e."""
    object_category: str | None = None
    """Ball, Long Box, Square Box, Bottle, Cup, Bowl, Drill; None: any of the 34 instances."""
    support_height: str = "random"
    """0, 0.3, 0.75, 1.0 (m) or random per episode."""
    resolution: str = "424x240"
    """Wrist camera resolution: 424x240, 640x360 or 1280x720."""
    frames_per_episode: int = 20
    """Frames per episode; each episode draws a new object instance and scene."""
    frames_per_viewpoint: int = 4
    """Frames between two new arm viewpoints."""
    steps_between_frames: int = 3
    """Control steps (50 Hz) simulated without rendering before each frame."""
    max_grasps_per_frame: int = 64
    """Grasp label rows stored per frame (G)."""
    grasp_label_views: int = 8
    """Virtual viewpoints per elevation used to make each instance's grasp labels."""
    record_episodes: int = 0
    """Also record this many episodes in ManiSkill's RecordEpisode format (state obs) into OUT/episodes/."""
    compression_level: int = 4
    """gzip level of the image datasets (0: none)."""

    def content(self) -> dict:
        """The settings that define the dataset's content (all but ``out``)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "out"}

    @property
    def num_shards(self) -> int:
        return math.ceil(self.frames / self.shard_size)

    def shard_frames(self, shard: int) -> int:
        return min(self.shard_size, self.frames - shard * self.shard_size)

    @property
    def episodes_per_shard(self) -> int:
        return math.ceil(self.shard_size / self.frames_per_episode)

    def view_script(self) -> ViewScript:
        return ViewScript(frames_per_episode=self.frames_per_episode, frames_per_viewpoint=self.frames_per_viewpoint,
                          steps_between_frames=self.steps_between_frames)


_POSITIVE = ("frames", "shard_size", "frames_per_episode", "frames_per_viewpoint", "steps_between_frames",
             "max_grasps_per_frame", "grasp_label_views")


def _check_writable(out: Path) -> None:
    """PermissionError unless ``out`` (or its nearest existing parent) accepts a new folder."""
    probe = out if out.exists() else next(p for p in out.parents if p.exists())
    if not probe.is_dir():
        raise ValueError(f"--out {out}: {probe} is not a folder")
    try:
        tempfile.TemporaryDirectory(dir=probe, prefix=".quadwbg-probe-").cleanup()
    except OSError as exc:
        raise PermissionError(f"--out {out}: cannot write in {probe} ({exc.strerror or exc})") from None


def validate_export_config(cfg: ExportConfig) -> dict | None:
    """Check every setting before anything is written; returns the folder's existing manifest.

    Raises:
        ValueError: A bad count, category, support height or resolution, or an ``out`` that holds
            something else (a file, a non-empty folder without a manifest, an export with other
            settings).
        PermissionError: If ``out`` cannot be created or written.
    """
    from quadwbg_ms.objects import names_in_category
    from quadwbg_ms.robot.d415 import parse_resolution
    from quadwbg_ms.tasks.pickup import SUPPORT_HEIGHTS_M

    for name in _POSITIVE:
        if getattr(cfg, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(cfg, name)}")
    if cfg.record_episodes < 0:
        raise ValueError(f"--record-episodes must be >= 0, got {cfg.record_episodes}")
    if not 0 <= cfg.compression_level <= 9:
        raise ValueError(f"--compression-level must be in 0..9, got {cfg.compression_level}")
    if cfg.object_category is not None:
        names_in_category(cfg.object_category)
    if cfg.support_height != "random":
        try:
            ok = float(cfg.support_height) in SUPPORT_HEIGHTS_M
        except ValueError:
            ok = False
        if not ok:
            raise ValueError(f"unknown --support-height {cfg.support_height!r}; valid: random, "
                             f"{', '.join(map(str, SUPPORT_HEIGHTS_M))}")
    parse_resolution(cfg.resolution)
    out = Path(cfg.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file, not a folder")
    _check_writable(out)
    existing = mf.load_manifest(out) if out.exists() else None
    if existing is None and out.exists() and any(out.iterdir()):
        raise ValueError(f"--out {out} is not empty and holds no export manifest; choose an empty folder")
    if existing is not None and existing["config"] != _jsonable(cfg.content()):
        diff = [k for k, v in _jsonable(cfg.content()).items() if existing["config"].get(k) != v]
        raise ValueError(f"--out {out} holds an export with other settings ({', '.join(diff)}); "
                         "use the same settings to resume, or another --out")
    return existing


def _jsonable(d: dict) -> dict:
    return {k: (str(v) if isinstance(v, Path) else v) for k, v in d.items()}


@dataclass
class _Exporter:
    """State of one export run (the env, the labels, the manifest)."""

    cfg: ExportConfig
    manifest: dict
    env: object = None
    labels: dict = field(default_factory=dict)
    sampler: object = None
    stereo: object = None
    visible: list = field(default_factory=list)

    @property
    def root(self) -> Path:
        return Path(self.cfg.out)

    def env_kwargs(self) -> dict:
        support = self.cfg.support_height if self.cfg.support_height == "random" else float(self.cfg.support_height)
        return dict(object_category=self.cfg.object_category, support_height=support,
                    camera_resolution=self.cfg.resolution, control_mode="pd_joint_pos")

    def open(self) -> None:
        import gymnasium as gym

        import quadwbg_ms  # noqa: F401  (registers the task)
        from quadwbg_ms.dataset.scripted_views import ArmViewSampler
        from quadwbg_ms.perception import StereoDepth

        self.env = gym.make("QuadWBG-PickUp-v1", obs_mode="rgb+depth+segmentation", **self.env_kwargs())
        self.sampler = ArmViewSampler()
        self.stereo = StereoDepth()

    def grasp_labels(self, instance: str):
        """Object-frame labels of ``instance``: from the folder if intact, else made and recorded."""
        from quadwbg_ms.paths import objects_dir

        if instance in self.labels:
            return self.labels[instance]
        relative = grasp_label_name(instance)
        entries = {e["instance"]: e for e in self.manifest["grasp_labels"]}
        if instance in entries and not mf.entry_is_intact(self.root, entries[instance]):
            (self.root / relative).unlink(missing_ok=True)
        cfg = GraspLabelConfig(azimuths=self.cfg.grasp_label_views, max_grasps=self.cfg.max_grasps_per_frame)
        mesh = objects_dir() / instance / "visual.obj"
        labels = cached_object_grasp_labels(instance, mesh, self.root / relative, cfg)
        if instance not in entries or not mf.entry_is_intact(self.root, entries[instance]):
            self.manifest["grasp_labels"] = [e for e in self.manifest["grasp_labels"] if e["instance"] != instance]
            self.manifest["grasp_labels"].append(mf.file_entry(self.root, relative, instance=instance,
                                                               count=len(labels)))
            self.manifest["grasp_labels"].sort(key=lambda e: e["instance"])
            mf.save_manifest(self.root, self.manifest)
        self.labels[instance] = labels
        return labels

    def write_shard(self, shard: int, bar) -> dict:
        """Render and write one shard; returns its manifest entry."""
        from quadwbg_ms.dataset.frames import build_frame
        from quadwbg_ms.dataset.scripted_views import episode_actions, place_robot_facing_object
        from quadwbg_ms.objects import load_catalog

        cfg, u = self.cfg, self.env.unwrapped
        catalog = load_catalog()
        n = cfg.shard_frames(shard)
        first = shard * cfg.shard_size
        relative = shard_name(shard)
        script = cfg.view_script()
        width, height = (int(v) for v in cfg.resolution.split("x"))
        attrs = dict(shard_index=shard, first_frame=first, resolution=cfg.resolution, seed=cfg.seed)
        with ShardWriter(self.root / relative, n, height, width, cfg.max_grasps_per_frame, attrs,
                         cfg.compression_level) as writer:
            episode = shard * cfg.episodes_per_shard
            while writer.frames_written < n:
                self.env.reset(seed=cfg.seed + episode, options=dict(reconfigure=True))
                if writer.frames_written == 0:
                    writer.set_attr("segmentation_ids", {int(k): v.name for k, v in u.segmentation_id_map.items()})
                rng = np.random.default_rng(cfg.seed + episode)
                place_robot_facing_object(u, rng, script)
                instance = u.object_instance[0]
                labels = self.grasp_labels(instance)
                step = 0
                for action, render in episode_actions(u, rng, script, self.sampler):
                    _step_without_obs(u, action)
                    step += 1
                    if not render:
                        continue
                    obs = u.get_obs()
                    frame = build_frame(u, obs, self.stereo, labels, catalog[instance]["category"],
                                        first + writer.frames_written, episode, step, action[12:18])
                    writer.add_frame(frame)
                    self.visible.append(frame["object/pixels_ir_left"] > 0)
                    bar.update(1)
                    if writer.frames_written == n:
                        break
                episode += 1
        return mf.file_entry(self.root, relative, index=shard, first_frame=first, frames=n)

    def close(self) -> None:
        if self.env is not None:
            self.env.close()


def _step_without_obs(u, action: np.ndarray) -> None:
    """One control step with no observation (rendering only happens for exported frames)."""
    from quadwbg_ms.tasks.base import step_without_obs

    step_without_obs(u, action)


def run_export(cfg: ExportConfig) -> dict:
    """Export (or resume exporting) the dataset; returns a summary.

    Raises:
        ValueError, PermissionError: Bad settings or output folder, before anything is written.
    """
    from tqdm import tqdm

    from quadwbg_ms.dataset.episodes import record_episodes
    from quadwbg_ms.eval.report import result_header

    existing = validate_export_config(cfg)
    root = Path(cfg.out)
    created = not root.exists()
    start = time.perf_counter()
    content = _jsonable(cfg.content())
    header = result_header("export", seeds=[cfg.seed], settings=_jsonable(asdict(cfg)))
    manifest = existing or mf.new_manifest(header, content)
    exporter = _Exporter(cfg, manifest)
    done = {e["index"]: e for e in manifest["shards"] if mf.entry_is_intact(root, e)}
    todo = [s for s in range(cfg.num_shards) if s not in done]
    written = []
    try:
        root.mkdir(parents=True, exist_ok=True)
        removed = mf.remove_stale_temporaries(root)
        if removed:
            logger.info("removed %d partial file(s) of an interrupted export", len(removed))
        manifest["shards"] = sorted(done.values(), key=lambda e: e["index"])
        manifest["complete"] = False
        mf.save_manifest(root, manifest)
        (root / "export.yaml").write_text(_yaml(asdict(cfg)))
        if done:
            logger.info("resuming %s: %d of %d shards intact, skipped", root, len(done), cfg.num_shards)
        if todo or (cfg.record_episodes and not _episodes_intact(root, manifest, cfg.record_episodes)):
            exporter.open()
        with tqdm(total=cfg.frames, initial=sum(e["frames"] for e in done.values()), unit="frame",
                  desc="export") as bar:
            for shard in todo:
                entry = exporter.write_shard(shard, bar)
                manifest["shards"] = sorted([*manifest["shards"], entry], key=lambda e: e["index"])
                mf.save_manifest(root, manifest)
                written.append(shard)
        if cfg.record_episodes and not _episodes_intact(root, manifest, cfg.record_episodes):
            manifest["episodes"] = record_episodes(root, exporter.env_kwargs(), cfg.seed, cfg.record_episodes,
                                                   cfg.view_script(), exporter.sampler)
        manifest["total_frames"] = sum(e["frames"] for e in manifest["shards"])
        manifest["complete"] = manifest["total_frames"] == cfg.frames
        manifest["header"] = header
        mf.save_manifest(root, manifest)
    except BaseException:
        if created and not manifest["shards"]:
            shutil.rmtree(root, ignore_errors=True)  # nothing finished: leave nothing behind
        else:
            mf.remove_stale_temporaries(root)
        raise
    finally:
        exporter.close()
    seconds = time.perf_counter() - start
    total_bytes = sum(e["bytes"] for e in manifest["shards"])
    new_frames = sum(cfg.shard_frames(s) for s in written)
    return dict(out=str(root), frames=manifest["total_frames"], shards=len(manifest["shards"]),
                shards_written=written, shards_skipped=sorted(done), bytes=total_bytes, seconds=seconds,
                frames_per_s=new_frames / seconds if new_frames else None,
                object_visible_fraction=float(np.mean(exporter.visible)) if exporter.visible else None,
                grasp_label_instances=len(manifest["grasp_labels"]),
                episodes=(manifest["episodes"] or {}).get("count", 0), complete=manifest["complete"])


def _episodes_intact(root: Path, manifest: dict, count: int) -> bool:
    episodes = manifest.get("episodes")
    return bool(episodes) and episodes["count"] == count and all(mf.entry_is_intact(root, e) for e in episodes["files"])


def _yaml(d: dict) -> str:
    import yaml

    return yaml.safe_dump(_jsonable(d), sort_keys=False)


__all__ = ["ExportConfig", "run_export", "validate_export_config"]

