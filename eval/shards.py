"""Independent shards of an evaluation or export, run serially, in local processes or on Ray.

A shard is one picklable job for a module-level function; results come back to the driver as
each shard finishes (``on_result``), so a driver that writes them at once loses at most the
shards in flight when it is stopped. Ray (``pip install -e ".[ray]"``) runs the same jobs across
the processes of a local cluster (``ray.init(num_cpus=workers)``) or, with ``RAY_ADDRESS`` set,
across the machines of an existing one (the package and its assets must be installed on each).
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

BACKENDS = ("serial", "process", "ray")


def split_range(start: int, count: int, shards: int) -> list[tuple[int, int]]:
    """``count`` consecutive seeds from ``start`` as ``shards`` contiguous ``(first, count)`` ranges."""
    if count < 0 or shards < 1:
        raise ValueError(f"need count >= 0 and shards >= 1, got {count}, {shards}")
    base, extra = divmod(count, shards)
    out, first = [], start
    for i in range(shards):
        n = base + (i < extra)
        if n:
            out.append((first, n))
        first += n
    return out


def map_jobs(fn: Callable[[Any], Any], jobs: Sequence[Any], backend: str = "process", workers: int = 1,
             on_result: Callable[[Any], None] | None = None) -> list:
    """Run ``fn(job)`` for every job; returns the results in job order.

    Args:
        fn: a module-level (picklable) function.
        jobs: its arguments, one per shard.
        backend: ``serial``, ``process`` (a local process pool) or ``ray``.
        workers: processes (``process``) or CPUs of the local Ray cluster (``ray`` without ``RAY_ADDRESS``).
        on_result: called in the driver with each result as soon as its shard finishes.
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; valid: {BACKENDS}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    results: list = [None] * len(jobs)

    def done(i: int, r: Any) -> None:
        results[i] = r
        if on_result is not None:
            on_result(r)

    if backend == "serial" or (backend == "process" and (workers == 1 or len(jobs) <= 1)):
        for i, job in enumerate(jobs):
            done(i, fn(job))
    elif backend == "process":
        # forkserver: a forked child of a process that already rendered (Vulkan) can hang
        with ProcessPoolExecutor(min(workers, len(jobs)), mp_context=multiprocessing.get_context("forkserver")) as pool:
            futures = {pool.submit(fn, job): i for i, job in enumerate(jobs)}
            for f in as_completed(futures):
                done(futures[f], f.result())
    else:
        _run_ray(fn, jobs, workers, done)
    return results


def _run_ray(fn, jobs, workers: int, done) -> None:
    try:
        import ray
    except ImportError as exc:
        raise ImportError('the ray backend needs Ray: pip install -e ".[ray]"') from exc
    started = not ray.is_initialized()
    if started:
        address = os.environ.get("RAY_ADDRESS")
        ray.init(address=address, **({} if address else dict(num_cpus=workers)), include_dashboard=False,
                 log_to_driver=False)
    try:
        remote = ray.remote(num_cpus=1)(fn)
        pending = {remote.remote(job): i for i, job in enumerate(jobs)}
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                done(pending.pop(ref), ray.get(ref))
    finally:
        if started:
            ray.shutdown()
