"""The ``quadwbg`` command.

    quadwbg build-assets              build the robot description and the object set
    quadwbg demo --out out/demo       stand-and-look images, a short pick-up per category (videos), the report
    quadwbg bench --out out/bench     speed benchmarks
    quadwbg export --out DIR          rendered dataset export (HDF5 shards, manifest, checksums)
    quadwbg report --out out/report   one page with every evaluation beside the paper
    quadwbg eval <name> ... --out DIR evaluations (``quadwbg eval --help`` lists them)
    quadwbg train planner ...         PPO on the batched base_5d twin (``--reward gorm|vbc --obs pose|masked_depth``)
    quadwbg train loco ...            5D locomotion: PPO teacher / GRU student (``--stage teacher|student``)

Bad input ends with a one-line ``error: ...`` and exit code 2.
"""

from __future__ import annotations

import logging
import shutil
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

logger = logging.getLogger("quadwbg")


@dataclass
class BuildAssets:
    """Build the processed robot description and the procedural object set (idempotent)."""

    force: bool = False
    """Rebuild even when the recorded input hash matches."""


def build_assets(cfg: BuildAssets) -> None:
    from quadwbg_ms.objects import build_object_set
    from quadwbg_ms.paths import robot_dir
    from quadwbg_ms.robot.description import build_description

    urdf = build_description(robot_dir(), force=cfg.force)
    catalog = build_object_set(force=cfg.force)
    print(f"robot description: {urdf}\nobject set: {catalog}")


@dataclass
class Bench:
    """Speed benchmarks; prints tables and writes JSON files to ``out``."""

    out: Path = Path("out/bench")
    """Output folder."""
    only: str | None = None
    """Run one suite: env, perception, reach, loco."""


def bench(cfg: Bench) -> None:
    from quadwbg_ms.eval.bench import run_benchmarks

    run_benchmarks(cfg.out, only=cfg.only)


def _demo(cfg) -> None:
    from quadwbg_ms.demo import run_demo

    summary = run_demo(cfg)
    print(f"demo written to {cfg.out}: object {summary['object_instance']}, base height "
          f"{summary['base_height_m']['end']:.3f} m, fallen={summary['fallen']}")
    if "pickup" in summary:
        print(f"pick-up (GORM planner, perception in the loop): {summary['pickup']['outcomes']}")
    if "report" in summary:
        print(f"report: {summary['report']}")


def _export(cfg) -> None:
    from quadwbg_ms.dataset.parts import run_export_job

    summary = run_export_job(cfg)
    print(f"exported {summary['frames']} frames to {cfg.out} ({summary['frames_per_s']:.2f} frames/s)")


def _report(cfg) -> None:
    from quadwbg_ms.eval.report_html import build_report

    print(f"report: {build_report(cfg)}")


def _commands() -> dict[str, tuple[type, Callable]]:
    from quadwbg_ms.dataset.parts import ExportJob
    from quadwbg_ms.demo import DemoConfig
    from quadwbg_ms.eval.report_html import ReportConfig

    return {
        "build-assets": (BuildAssets, build_assets),
        "demo": (DemoConfig, _demo),
        "bench": (Bench, bench),
        "export": (ExportJob, _export),
        "report": (ReportConfig, _report),
    }


def _train_planner(cfg) -> None:
    import shlex

    from quadwbg_ms.rl.train_planner import run_train

    run_train(cfg, command="quadwbg train planner " + " ".join(shlex.quote(a) for a in sys.argv[3:]))


def _train_loco(cfg) -> None:
    import shlex

    from quadwbg_ms.rl.train_loco import run_train

    run_train(cfg, command="quadwbg train loco " + " ".join(shlex.quote(a) for a in sys.argv[3:]))


def _train_commands() -> dict[str, tuple[type, Callable]]:
    from quadwbg_ms.rl.train_loco import TrainLocoConfig
    from quadwbg_ms.rl.train_planner import TrainPlannerConfig

    return {"planner": (TrainPlannerConfig, _train_planner), "loco": (TrainLocoConfig, _train_loco)}


def _eval_commands() -> dict[str, tuple[type, Callable]]:
    from quadwbg_ms.eval.registry import EVALUATIONS

    return EVALUATIONS


def _dispatch(commands: dict[str, tuple[type, Callable]], argv: list[str], prog: str) -> None:
    import tyro

    if not argv or argv[0] in ("-h", "--help") or argv[0] not in commands:
        names = ", ".join(commands)
        if argv and argv[0] not in ("-h", "--help"):
            raise SystemExit(_error(f"unknown command {argv[0]!r}; valid: {names}"))
        print(f"usage: {prog} {{{names}}} ...\n")
        for name, (cfg_type, _) in commands.items():
            print(f"  {name:14s} {(cfg_type.__doc__ or '').strip().splitlines()[0]}")
        return
    cfg_type, fn = commands[argv[0]]
    cfg = tyro.cli(cfg_type, args=argv[1:], prog=f"{prog} {argv[0]}")
    out = getattr(cfg, "out", None)
    created = _prepare_out(Path(out)) if out is not None else None
    try:
        fn(cfg)
    except BaseException:
        _remove_if_empty(created)
        raise


def _prepare_out(out: Path) -> Path | None:
    """Create the output folder before a run, so an unwritable one fails in one line at once.

    Returns the topmost folder this call created (None when ``out`` existed), so that a run
    that fails before writing anything leaves nothing behind.

    Raises:
        ValueError: If ``out`` is an existing file.
        PermissionError: If the folder cannot be created or written.
    """
    if out.is_file():
        raise ValueError(f"output folder {out} is a file")
    top = out
    while not top.parent.exists() and top.parent != top:
        top = top.parent
    created = None if out.exists() else top
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".quadwbg-write-probe"
        probe.touch()
        probe.unlink()
    except OSError as exc:
        _remove_if_empty(created)
        raise PermissionError(f"cannot write output folder {out}: {exc.strerror or exc}") from None
    return created


def _remove_if_empty(folder: Path | None) -> None:
    """Remove ``folder`` (created by :func:`_prepare_out`) if no file was written under it."""
    if folder is None or not folder.is_dir():
        return
    if any(p.is_file() for p in folder.rglob("*")):
        return
    shutil.rmtree(folder, ignore_errors=True)


def _error(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        if argv and argv[0] == "eval":
            _dispatch(_eval_commands(), argv[1:], "quadwbg eval")
        elif argv and argv[0] == "train":
            _dispatch(_train_commands(), argv[1:], "quadwbg train")
        else:
            commands = _commands()
            commands["eval"] = (type("Eval", (), {"__doc__": "Evaluations: quadwbg eval --help"}), None)
            commands["train"] = (type("Train", (), {"__doc__": "Training: quadwbg train --help"}), None)
            _dispatch(commands, argv, "quadwbg")
    except (ValueError, FileNotFoundError, PermissionError) as exc:
        raise SystemExit(_error(str(exc).splitlines()[0] if str(exc) else type(exc).__name__)) from None


if __name__ == "__main__":
    main()
