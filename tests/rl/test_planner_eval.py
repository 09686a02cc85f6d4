"""eval/reach_eval.py on the twin (tiny): the JSON payload and the stand-still reference."""

from __future__ import annotations

import json

import pytest

from quadwbg_ms.eval.reach_eval import run


def test_reach_eval_twin_only_writes_the_table(tmp_path, capsys):
    payload = run(tmp_path, trials=8, heights=(0.0, 0.75), policies=("stand_still",), maniskill_trials=0)
    saved = json.loads((tmp_path / "reach.json").read_text())
    assert saved["settings"]["trials_twin"] == 8 and saved["settings"]["heights_m"] == [0.0, 0.75]
    fig = payload["figures_percent"]["twin"]["stand_still"]
    # the object starts 1.5-3 m away, out of the arm's reach: standing still reaches nothing
    assert set(fig) == {"0.0", "0.75"} and all(v < 5.0 for v in fig.values())
    assert "paper: gorm" in capsys.readouterr().out
    from quadwbg_ms.eval.report_html import reach_table

    header, rows = reach_table(saved)  # the report's table: our rows, then the paper's
    assert header == ["policy", "0.00 m", "0.75 m"]
    assert rows[0][0] == "twin: stand_still (n=8)" and rows[0][1] == f"{fig['0.0']:.1f}"
    assert ["paper: gorm", "91.6", "79.4"] in rows and ["paper: masked_depth", "32.7", "37.4"] in rows
    # the IK-verified share of the same end poses: standing 1.5-3 m away, none is within the arm's reach
    ik = saved["ik_reachable_percent"]["twin"]["stand_still"]
    assert ik == {"0.0": 0.0, "0.75": 0.0}
    assert ["twin: stand_still, IK-verified share", "0.0", "0.0"] in rows
    assert saved["bin_reachability_percent"]["twin"]["stand_still"]["0.0"] < 5.0


def test_latch_statistics_on_a_hand_made_history():
    import torch

    from quadwbg_ms.eval.reach_eval import latch_statistics

    # 3 trials over 4 steps: one crosses 0.7 at step 2, one at step 4, one never
    history = torch.tensor([[0.1, 0.0, 0.5], [0.8, 0.2, 0.5], [0.6, 0.5, 0.6], [0.9, 0.75, 0.6]])
    stats = latch_statistics(history, thresholds=(0.7, 0.95))
    assert stats["0.7"]["share"] == pytest.approx(2 / 3) and stats["0.7"]["median_first_step"] in (2.0, 4.0)
    assert stats["0.95"] == dict(share=0.0, median_first_step=None)
    # standing still never reaches the switch (the reset places the robot 1.5-3 m away)
    payload = run_twin_latch()
    assert all(v["share"] == 0.0 for v in payload.values())


def run_twin_latch():
    from quadwbg_ms.eval.reach_eval import _policy_fn, twin_reachability
    from quadwbg_ms.paths import assets_dir
    from quadwbg_ms.reach import RMConfig, load_or_build

    rm = load_or_build(RMConfig(), progress=False)
    return twin_reachability(_policy_fn("stand_still", assets_dir()), 0.0, 8, 0, rm)["latch"]


def test_upper_bound_is_a_reachability_and_bounds_standing_still():
    from quadwbg_ms.eval.reach_eval import reachability_upper_bound

    ub = reachability_upper_bound(0.0, targets=4, proposals=512)
    # floor cups always have a feasible base pose (GORM docstring); the best is well above the threshold
    assert 0.65 <= ub["mean"] <= 1.0 and ub["targets"] == 4


def test_maniskill_shards_merge_in_seed_order(monkeypatch, tmp_path):
    """The ManiSkill table splits each policy and height into seed shards and merges them back in order
    (the episodes are replaced by a function of the seed: this checks the bookkeeping only)."""
    from quadwbg_ms.eval import reach_eval

    def fake(policy, height, trials, seed, rm):
        values = [0.01 * (s % 7) + height for s in range(seed, seed + trials)]
        return reach_eval._summary(values, list(range(seed, seed + trials)), 0.0, bin_values=values,
                                   ik_values=[s % 2 for s in range(seed, seed + trials)])

    monkeypatch.setattr(reach_eval, "maniskill_reachability", fake)
    monkeypatch.setattr(reach_eval, "MANISKILL_SHARD_TRIALS", 2)
    table = reach_eval.maniskill_table(("stand_still",), (0.0, 0.3), trials=5, seed=10, checkpoints=tmp_path,
                                       backend="serial")
    cell = table["stand_still"]["0.3"]
    assert cell["seeds"] == [10, 11, 12, 13, 14] and cell["trials"] == 5
    assert cell["values"] == [0.01 * (s % 7) + 0.3 for s in range(10, 15)]
    assert abs(cell["mean"] - sum(cell["values"]) / 5) < 1e-6
    assert cell["ik_values"] == [0, 1, 0, 1, 0] and abs(cell["ik_share"] - 0.4) < 1e-9


def test_unknown_planner_is_a_clear_error(tmp_path):
    import pytest

    with pytest.raises(ValueError, match="planner_nosuch"):
        run(tmp_path, trials=2, heights=(0.0,), policies=("nosuch",), maniskill_trials=0)


def test_maniskill_shards_resume_from_their_log(monkeypatch, tmp_path):
    """Finished shards are appended to the log as they end; a rerun runs only the shards missing from
    it (a line cut off by a crash is ignored) and gives the same table."""
    from quadwbg_ms.eval import reach_eval

    calls = []

    def fake(policy, height, trials, seed, rm):
        calls.append((height, seed))
        values = [0.02 * (s % 5) + height for s in range(seed, seed + trials)]
        return reach_eval._summary(values, list(range(seed, seed + trials)), 0.0, bin_values=values,
                                   ik_values=[1] * trials)

    monkeypatch.setattr(reach_eval, "maniskill_reachability", fake)
    monkeypatch.setattr(reach_eval, "MANISKILL_SHARD_TRIALS", 2)
    log = tmp_path / "shards.jsonl"
    args = (("stand_still",), (0.0, 0.3), 5, 10, tmp_path)
    full = reach_eval.maniskill_table(*args, backend="serial", shards_path=log)
    assert len(calls) == 6 and len(log.read_text().splitlines()) == 6
    calls.clear()
    assert reach_eval.maniskill_table(*args, backend="serial", shards_path=log) == full
    assert calls == []
    lines = log.read_text().splitlines()
    log.write_text("\n".join(lines[:4]) + "\n" + lines[4][:20] + "\n")  # two shards lost, one line cut
    assert reach_eval.maniskill_table(*args, backend="serial", shards_path=log) == full
    assert sorted(calls) == [(0.3, 12), (0.3, 14)]
    # a shard written before the IK check (no ik_values) is run again
    import json

    lines = log.read_text().splitlines()
    old = json.loads(lines[0])
    old.pop("ik_values"), old.pop("ik_share")
    log.write_text("\n".join([json.dumps(old)] + lines[1:]) + "\n")
    calls.clear()
    assert reach_eval.maniskill_table(*args, backend="serial", shards_path=log) == full
    assert calls == [(old["height"], old["seeds"][0])]
