"""Trial outcomes and the summary table / JSON of ``quadwbg eval pickup --planner oracle``."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np

from quadwbg_ms.eval.report import print_table, result_header


def validate_pickup_args(trials_per_object: int, categories, heights) -> tuple[str, ...]:
    """Checks a pick-up run's trial count, categories and heights; returns the categories (default: all 7)."""
    from quadwbg_ms.objects import CATEGORIES, names_in_category
    from quadwbg_ms.tasks.pickup import SUPPORT_HEIGHTS_M

    if trials_per_object < 1:
        raise ValueError(f"trials_per_object must be >= 1, got {trials_per_object}")
    categories = tuple(categories or CATEGORIES)
    for c in categories:
        names_in_category(c)
    for h in heights:
        if float(h) not in SUPPORT_HEIGHTS_M:
            raise ValueError(f"unknown height {h!r}; valid: {SUPPORT_HEIGHTS_M}")
    return categories


def with_rules(rec: dict, success_rule: str) -> dict:
    """``outcome_<rule>`` for both success rules (a trial that never lifted fails both alike) and
    ``outcome`` under ``success_rule``."""
    from quadwbg_ms.tasks.pickup import SUCCESS_RULES

    for rule in SUCCESS_RULES:
        rec.setdefault(f"outcome_{rule}", rec["outcome"])
    rec["outcome"] = rec[f"outcome_{success_rule}"]
    return rec


REASONS = ("no_grasp", "unreachable", "ik_failure", "collision", "missed", "slipped", "fallen")


def summarise(out: Path, cfg, done: dict, categories, heights, trials: int, seed: int, workers: int = 1,
              wall_s: float | None = None) -> dict:
    """Per category and height: success rate and failure counts under ``cfg.success_rule`` (``outcome``),
    and the success rate under each task success rule (``outcome_<rule>``; older logs have ``outcome``
    only, the ``tcp_distance`` rule); prints the table, writes the JSON (with ``workers`` and this
    invocation's wall time ``wall_s``, which covers only the trials it ran)."""
    from quadwbg_ms.tasks.pickup import SUCCESS_RULES

    def rule_outcome(r: dict, rule: str) -> str:
        return r.get(f"outcome_{rule}", r["outcome"] if rule == "tcp_distance" else "unknown")

    per, rows = {}, []
    for category in categories:
        for height in heights:
            recs = [r for (c, h, k), r in done.items() if c == category and h == float(height) and k < trials]
            # under the configured rule, also for a resumed log written under the other one
            outcomes = [rule_outcome(r, cfg.success_rule) for r in recs]
            rate = float(np.mean([o == "success" for o in outcomes])) if recs else 0.0
            fails = {o: outcomes.count(o) for o in REASONS}
            outs = {rule: [rule_outcome(r, rule) for r in recs] for rule in SUCCESS_RULES}
            by_rule = {rule: float(np.mean([o == "success" for o in outs[rule]])) if recs else 0.0
                       for rule in SUCCESS_RULES}
            per.setdefault(category, {})[f"{float(height):.2f}"] = dict(
                trials=len(recs), success_rate=rate, failures=fails,
                success_rate_by_rule=by_rule,
                failures_by_rule={rule: {o: outs[rule].count(o) for o in REASONS} for rule in SUCCESS_RULES})
            rows.append([category, f"{float(height):.2f}", len(recs)] + [f"{100 * by_rule[rule]:.1f}" for rule in
                                                                           SUCCESS_RULES]
                        + [" ".join(f"{k}={v}" for k, v in fails.items() if v) or "-"])
    print_table("pick-up success, oracle base (GORM, planner-checked), perception in the loop, legged, standing",
                ["category", "height_m", "trials"] + [f"success % ({rule})" for rule in SUCCESS_RULES]
                + [f"failures ({cfg.success_rule})"], rows)
    all_recs = [r for (c, h, k), r in done.items() if c in categories and h in map(float, heights) and k < trials]
    doc = dict(result_header("pickup_oracle", seeds=list(range(seed, seed + trials)), trials=trials,
                             settings=dict(asdict(cfg), categories=list(categories), heights=list(heights),
                                           workers=workers)),
               wall_s=wall_s,
               per_category=per,
               overall_success_rate=float(np.mean([rule_outcome(r, cfg.success_rule) == "success" for r in all_recs]))
               if all_recs else 0.0,
               overall_success_rate_by_rule={
                   rule: float(np.mean([rule_outcome(r, rule) == "success" for r in all_recs])) if all_recs else 0.0
                   for rule in SUCCESS_RULES},
               success_rule=cfg.success_rule,
               base_placement="GORM candidates for an oracle TCP pose at the object's true centre (top-down, else "
                              "side, else top-down at the top), the standable ones nearest the reset pose checked "
                              "by the planner on yaw variants of that pose; most plannable then nearest; further "
                              "bases (max_placements), scored on the detected grasps, when the planner finds none "
                              "of them feasible",
               issue_target=">= 90 % per category at floor and table heights, >= 30 trials per category")
    (out / "pickup_oracle.json").write_text(json.dumps(doc, indent=2) + "\n")
    return doc
