"""eval/reach_eval.py on the twin (tiny): the JSON payload and the stand-still reference."""

from __future__ import annotations

import json

from quadwbg_ms.eval.reach_eval import run


def test_reach_eval_twin_only_writes_the_table(tmp_path, capsys):
    payload = run(tmp_path, trials=8, heights=(0.0, 0.75), policies=("stand_still",), maniskill_trials=0)
    saved = json.loads((tmp_path / "reach.json").read_text())
    assert saved["settings"]["trials_twin"] == 8 and saved["settings"]["heights_m"] == [0.0, 0.75]
    fig = payload["figures_percent"]["twin"]["stand_still"]
    # the object starts 1.5-3 m away, out of the arm's reach: standing still reaches nothing
    assert set(fig) == {"0.0", "0.75"} and all(v < 5.0 for v in fig.values())
    assert "paper: gorm" in capsys.readouterr().out


def test_upper_bound_is_a_reachability_and_bounds_standing_still():
    from quadwbg_ms.eval.reach_eval import reachability_upper_bound

    ub = reachability_upper_bound(0.0, targets=4, proposals=512)
    # floor cups always have a feasible base pose (GORM docstring); the best is well above the threshold
    assert 0.65 <= ub["mean"] <= 1.0 and ub["targets"] == 4
