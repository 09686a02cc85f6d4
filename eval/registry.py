"""The evaluations behind ``quadwbg eval <name>``: name -> (config dataclass, function)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass
class WorkspaceEval:
    """Arm-only vs whole-body workspace (convex hulls) beside the paper's figures."""

    out: Path = Path("out/eval")
    """Output folder; writes workspace.json and the hull plot."""


def _workspace(cfg: WorkspaceEval) -> None:
    from quadwbg_ms.eval.workspace import run

    run(cfg.out)


def _grasp(cfg) -> None:
    from quadwbg_ms.eval.grasp import run

    run(cfg)


def _grasp_config():
    from quadwbg_ms.eval.grasp import GraspEvalConfig

    return GraspEvalConfig


EVALUATIONS = {
    "workspace": (WorkspaceEval, _workspace),
    "grasp": (_grasp_config(), _grasp),
}
