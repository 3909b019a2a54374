"""Run shard tasks: in this process (1 worker) or a local process pool (one decode thread
each). Tasks run longest first; the output never depends on the worker count."""

from __future__ import annotations

import multiprocessing
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from contextlib import contextmanager
from typing import Any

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


def longest_first(shards: list[ShardTask]) -> list[ShardTask]:
    return sorted(shards, key=lambda s: (-s.est_bytes, s.index))


def run_local(shards: list[ShardTask], ctx: ExecContext, workers: int, on_done: OnDone) -> None:
    ordered = longest_first(shards)
    if workers <= 1 or len(ordered) <= 1:
        for shard in ordered:
            on_done(shard, run_shard(shard, ctx))
        return
    spawn = multiprocessing.get_context("spawn")
    with _importable_main(), ProcessPoolExecutor(
        workers, mp_context=spawn, initializer=_init_worker, initargs=(os.getpid(),)
    ) as pool:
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
