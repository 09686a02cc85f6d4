"""Shards of an evaluation: seed ranges, and the serial / process / Ray (2-worker local cluster) runners."""

from __future__ import annotations

import os

import pytest

from quadwbg_ms.eval.shards import map_jobs, split_range


def _square_and_pid(x: int) -> tuple[int, int]:
    return x * x, os.getpid()


def test_split_range_covers_the_seeds_once():
    ranges = split_range(10, 11, 3)
    assert ranges == [(10, 4), (14, 4), (18, 3)]
    seeds = [s for first, n in ranges for s in range(first, first + n)]
    assert seeds == list(range(10, 21))
    assert split_range(0, 2, 5) == [(0, 1), (1, 1)]
    with pytest.raises(ValueError):
        split_range(0, 5, 0)


@pytest.mark.parametrize("backend", ["serial", "process"])
def test_map_jobs_returns_every_result_in_order(backend):
    seen = []
    out = map_jobs(_square_and_pid, list(range(6)), backend=backend, workers=2, on_result=seen.append)
    assert [r[0] for r in out] == [0, 1, 4, 9, 16, 25]
    assert sorted(r[0] for r in seen) == [0, 1, 4, 9, 16, 25]  # each reported once, as it finished
    pids = {r[1] for r in out}
    if backend == "serial":
        assert pids == {os.getpid()}
    else:
        assert os.getpid() not in pids  # ran in worker processes


def test_ray_backend_on_a_two_worker_local_cluster():
    """Ray workers import only installed modules (not this test file), so the job is a stdlib function."""
    import statistics

    seen = []
    out = map_jobs(statistics.mean, [[1, 2, 3], [4], [5, 7], [10, 20]], backend="ray", workers=2,
                   on_result=seen.append)
    assert out == [2, 4, 6, 15] and sorted(seen) == [2, 4, 6, 15]


def test_bad_backend():
    with pytest.raises(ValueError, match="unknown backend"):
        map_jobs(_square_and_pid, [1], backend="slurm")
