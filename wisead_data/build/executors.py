"""Run shard tasks: in this process (1 worker), a local process pool (one decode thread each)
or as Ray tasks. The same `run_shard` runs everywhere; tasks run longest first; the output
never depends on the worker count or the executor."""

from __future__ import annotations

import multiprocessing
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from contextlib import contextmanager
from itertools import repeat
from pathlib import Path
from typing import Any

from ..sources.base import ClipScan, Source, SourceOptions
from .execute import ExecContext, run_shard
from .plan import ShardTask

OnDone = Callable[[ShardTask, dict[str, Any]], None]


def _init_worker(parent: int) -> None:
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"
    import cv2

    cv2.setNumThreads(1)
    threading.Thread(target=_exit_with_parent, args=(parent,), daemon=True).start()


def _exit_with_parent(parent: int) -> None:
    """A killed build (kill -9) must not leave its workers behind: they leave with it."""
    while True:
        time.sleep(0.5)
        if os.getppid() != parent:
            os._exit(1)


@contextmanager
def _importable_main() -> Iterator[None]:
    """Spawned workers re-run the parent's main script by its `__file__`; a script read from
    stdin (`python - < build.py`) names `<stdin>`, which they cannot open. Such a `__file__` is
    hidden while the workers start; workers need nothing from the script (`run_shard` is
    importable)."""
    main = sys.modules.get("__main__")
    path = getattr(main, "__file__", None)
    if main is None or path is None or os.path.isfile(path):
        yield
        return
    del main.__file__
    try:
        yield
    finally:
        main.__file__ = path


def _scan_unit(src: Source, raw: Path, options: SourceOptions, unit: Any) -> list[ClipScan]:
    return src.scan_unit(raw, options, unit)


def scan_all(src: Source, raw: Path, options: SourceOptions, workers: int) -> list[ClipScan]:
    """Every ClipScan of the source; its units (e.g. CARLA routes) on `workers` processes when
    it has them. The result does not depend on the worker count (the planner sorts it)."""
    units = src.scan_units(raw, options) if workers > 1 else None
    if not units or len(units) < 2 * workers:
        return list(src.scan(raw, options))
    spawn = multiprocessing.get_context("spawn")
    chunk = max(1, len(units) // (8 * workers))
    with (
        _importable_main(),
        ProcessPoolExecutor(
            workers, mp_context=spawn, initializer=_init_worker, initargs=(os.getpid(),)
        ) as pool,
    ):
        calls = pool.map(
            _scan_unit, repeat(src), repeat(raw), repeat(options), units, chunksize=chunk
        )
        return [scan for part in calls for scan in part]


def longest_first(shards: list[ShardTask]) -> list[ShardTask]:
    return sorted(shards, key=lambda s: (-s.est_bytes, s.index))


def run_local(shards: list[ShardTask], ctx: ExecContext, workers: int, on_done: OnDone) -> None:
    ordered = longest_first(shards)
    if workers <= 1 or len(ordered) <= 1:
        for shard in ordered:
            on_done(shard, run_shard(shard, ctx))
        return
    spawn = multiprocessing.get_context("spawn")
    with (
        _importable_main(),
        ProcessPoolExecutor(
            workers, mp_context=spawn, initializer=_init_worker, initargs=(os.getpid(),)
        ) as pool,
    ):
        queue = list(ordered)
        running: dict[Any, ShardTask] = {}
        try:
            # keep at most 2 tasks per worker in flight, so memory stays bounded
            while queue or running:
                while queue and len(running) < 2 * workers:
                    shard = queue.pop(0)
                    running[pool.submit(run_shard, shard, ctx)] = shard
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                for fut in done:
                    on_done(running.pop(fut), fut.result())
        except BaseException:
            for fut in running:
                fut.cancel()
            raise


def run_ray(shards: list[ShardTask], ctx: ExecContext, workers: int, on_done: OnDone) -> None:
    """Shard tasks as Ray tasks (one CPU each), on the cluster of `RAY_ADDRESS` or, without
    one, on a local Ray instance of `workers` CPUs. Raw and corpus paths must be visible to
    every node (a shared file system)."""
    try:
        import ray
    except ImportError:
        from ..errors import UsageError

        raise UsageError(
            "--executor ray needs Ray, which is not installed; install it with "
            "pip install 'wisead-data[ray]', or use --executor local"
        ) from None
    started_here = not ray.is_initialized()
    if started_here:
        _ray_init(ray, os.environ.get("RAY_ADDRESS") or None, workers)
    try:
        remote = ray.remote(num_cpus=1, max_retries=2)(_ray_shard)
        queue = longest_first(shards)
        running: dict[Any, ShardTask] = {}
        limit = 2 * max(workers, int(ray.cluster_resources().get("CPU", workers)))
        while queue or running:
            while queue and len(running) < limit:  # bounded: the object store stays small
                shard = queue.pop(0)
                running[remote.remote(shard, ctx)] = shard
            done, _ = ray.wait(list(running), num_returns=1)
            for ref in done:
                on_done(running.pop(ref), ray.get(ref))
    finally:
        if started_here:
            ray.shutdown()


def _ray_init(ray: Any, address: str | None, workers: int) -> None:
    """Connect to the cluster at `address`, or start a private local Ray of `workers` CPUs
    ("local": never an unrelated cluster this node happens to know of)."""
    import logging

    from ..errors import UsageError

    try:
        ray.init(
            address=address or "local",
            num_cpus=None if address else workers,
            include_dashboard=False,
            log_to_driver=False,
            logging_level=logging.WARNING,
        )
    except (ConnectionError, ValueError, RuntimeError, TimeoutError) as exc:
        where = f"the Ray cluster at RAY_ADDRESS={address}" if address else "a local Ray"
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise UsageError(
            f"--executor ray could not start or reach {where} ({first}); check the address "
            "(`ray status`), or unset RAY_ADDRESS for a local run"
        ) from None


def _ray_shard(shard: ShardTask, ctx: ExecContext) -> dict[str, Any]:
    import cv2

    cv2.setNumThreads(1)
    return run_shard(shard, ctx)


EXECUTORS = {"local": run_local, "ray": run_ray}
