"""One function over many items in worker processes: one worker-count rule, and no orphans.

Used by the features, retarget and dance_range stages. A stopped run leaves nothing behind:
* `terminate_cleanly` turns SIGTERM (what `kill`, DVC and CI send) into SystemExit in the main
  process, so every `finally` runs: temporary files and folders (`mdlt.fileio`) are removed and the
  pool below shuts its workers down;
* each worker asks the kernel (Linux `prctl(PR_SET_PDEATHSIG)`) for SIGKILL when its parent dies,
  so even a parent killed with SIGKILL leaves no worker running.
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import signal
import sys
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from typing import Any, TypeVar

T = TypeVar("T")
_PR_SET_PDEATHSIG = 1

# What a run of mdlt wants of its process, each unless the user set it: applied by `configure_process`,
# which the `mdlt` command and the stages call before anything loads torch, numba or MuJoCo (each reads
# its variable when it loads), never by importing a module.
PROCESS_ENVIRONMENT = {
    # OpenMP threads (torch's) that wait at a barrier sleep instead of spinning: with spinning, one process
    # on another core made a 2-thread training step 3x slower, with sleeping 1.9x (bench/train.py --load).
    "OMP_WAIT_POLICY": "PASSIVE",
    # numba's workqueue threads sleep between calls; OpenMP's spin and fight torch's under load.
    "NUMBA_THREADING_LAYER": "workqueue",
    # Rendering is headless: MuJoCo through EGL (`osmesa` is the other headless choice).
    "MUJOCO_GL": "egl",
}


def configure_process() -> None:
    """Set PROCESS_ENVIRONMENT's variables that the environment does not already set. Call it first
    thing, before torch, numba or MuJoCo load: the command-line entries do."""
    for name, value in PROCESS_ENVIRONMENT.items():
        os.environ.setdefault(name, value)


def resolve_jobs(jobs: Any, key: str = "jobs") -> int:
    """Worker processes for `jobs` (0 or None: all cores available to this process); `key` names the
    setting in the error."""
    if jobs is None or (jobs == 0 and not isinstance(jobs, bool)):
        count = getattr(os, "process_cpu_count", None)  # Python 3.13+
        return (count() if count else len(os.sched_getaffinity(0))) or 1
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 0:
        raise ValueError(f"{key} must be 0 (all cores) or a positive number, got {jobs!r}")
    return jobs


@contextmanager
def terminate_cleanly() -> Iterator[None]:
    """While inside (in the main thread), SIGTERM raises SystemExit(143) instead of ending the process
    on the spot, so that cleanups run."""

    def stop(signum: int, frame: Any) -> None:
        raise SystemExit(128 + signum)

    try:
        previous = signal.signal(signal.SIGTERM, stop)
    except ValueError:  # not the main thread: leave signals alone
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _die_with_parent(initializer: Callable[[], None] | None) -> None:
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
        except (OSError, AttributeError):  # no prctl in this libc: the parent's cleanup still stops us
            pass
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # a forked worker must not inherit the handler above
    if initializer is not None:
        initializer()


def one_torch_thread() -> None:
    """An `initializer` for `parallel_map`: torch on one thread, as each worker has a core of its own."""
    import torch

    torch.set_num_threads(1)


def parallel_map(
    function: Callable[..., T],
    calls: Sequence[tuple],
    workers: int,
    start: str = "fork",
    initializer: Callable[[], None] | None = None,
) -> Iterator[tuple[int, T]]:
    """(index, function(*calls[index])) in order of completion, over `workers` processes (in this
    process when 1). `start` is the multiprocessing start method ("spawn" for work that runs torch,
    whose thread pool does not survive a fork); `initializer` runs once in each worker process (never
    in this one). Any error, interrupt or SIGTERM stops and reaps the workers before it propagates."""
    if workers <= 1:
        yield from ((i, function(*args)) for i, args in enumerate(calls))
        return
    context = multiprocessing.get_context(start)
    with terminate_cleanly():
        pool = ProcessPoolExecutor(workers, mp_context=context, initializer=_die_with_parent, initargs=(initializer,))
        try:
            futures = {pool.submit(function, *args): i for i, args in enumerate(calls)}
            for future in as_completed(futures):
                yield futures[future], future.result()
        except BaseException:
            running = list((getattr(pool, "_processes", None) or {}).values())  # before shutdown forgets them
            pool.shutdown(wait=False, cancel_futures=True)
            for process in running:  # stop the work already running, rather than wait for it
                process.terminate()
                process.join(5)
            raise
        finally:
            pool.shutdown(wait=True)
