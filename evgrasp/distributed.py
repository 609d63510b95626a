"""Running independent tasks in parallel: in-process, local processes or Ray tasks (local or a cluster).

:func:`run_tasks` takes the function to run, so it knows nothing about what a task is (episodes,
dataset builds).  Tasks must be pure in their input (an episode is seeded by its identity), so the
schedule never changes a byte.  A worker that dies mid-task leaves only what the task left (a
``.tmp`` file for an episode); the task is run again (local pool: the pool is rebuilt and the
unfinished tasks resubmitted; Ray: task retries), at most ``max_attempts`` times in all.
"""
from __future__ import annotations

import multiprocessing as mp
import multiprocessing.managers
import os
import queue as queue_mod
import signal
import socket
import sys
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool

__all__ = ["run_tasks", "ClusterUnreachableError", "WorkerDiedError", "MAX_ATTEMPTS"]

MAX_ATTEMPTS = 3


class ClusterUnreachableError(ConnectionError):
    """No Ray cluster answers at the given address."""


class WorkerDiedError(RuntimeError):
    """A task's worker process died ``max_attempts`` times."""


def run_tasks(fn, tasks, *, workers: int = 1, ray_address: str | None = None, on_result=None, bar=None,
              max_attempts: int = MAX_ATTEMPTS, ray_connect_timeout_s: float = 30.0) -> None:
    """Run ``fn(task, progress)`` for every task; ``on_result(result)`` is called in this process as each finishes.

    fn: a picklable module-level function; ``progress(units)`` advances ``bar`` (a tqdm, optional) from any
    worker (under Ray, when the task finishes).  ``workers=1`` and ``ray_address=None``: in this process, in
    order; ``workers>1``: spawned local processes; ``ray_address``: ``"local"`` or ``"HOST:PORT"`` of a running
    cluster, which must answer within ``ray_connect_timeout_s`` seconds.  The first exception raised by a task is
    raised here (unfinished tasks are cancelled).
    """
    tasks = list(tasks)
    on_result = on_result or (lambda r: None)
    advance = bar.update if bar is not None else (lambda n: None)
    if max_attempts < 1:
        raise ValueError("max_attempts must be at least 1")
    if ray_address is not None:
        _run_ray(fn, tasks, ray_address, on_result, advance, max_attempts, ray_connect_timeout_s)
    elif workers > 1:
        _run_processes(fn, tasks, workers, on_result, advance, max_attempts)
    else:
        for task in tasks:
            on_result(fn(task, advance))


# -- local processes ------------------------------------------------------------------------------------

def die_with_parent(parent_pid: int) -> None:
    """Initializer of every local worker and of the progress queue's manager: on Linux the kernel ends the
    process when the run that started it dies (killed, not interrupted), so that no orphan goes on recording
    an episode nobody waits for, beside the resumed run; elsewhere nothing."""
    if sys.platform.startswith("linux"):
        import ctypes
        try:
            ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            return
    if os.getppid() != parent_pid:  # the run died before the line above
        os._exit(1)


def _report(q, index: int, units) -> None:
    q.put((index, units))


def _pool_call(fn, index: int, task, q):
    return fn(task, lambda units: _report(q, index, units))


def _drain(q, advance, done_units: dict) -> None:
    while True:
        try:
            index, units = q.get_nowait()
        except (queue_mod.Empty, OSError, EOFError):
            return
        done_units[index] = done_units.get(index, 0) + units
        advance(units)


def _run_processes(fn, tasks, workers, on_result, advance, max_attempts) -> None:
    ctx = mp.get_context("spawn")  # fresh interpreters: no forked GL contexts or numba state
    guard = dict(initializer=die_with_parent, initargs=(os.getpid(),))
    manager = mp.managers.SyncManager(ctx=ctx)
    manager.start(**guard)
    q = manager.Queue()
    pending = list(range(len(tasks)))
    attempts = [0] * len(tasks)
    done_units: dict = {}  # progress reported per task, taken back when a dead worker's task is rerun
    try:
        while pending:
            for i in pending:
                if attempts[i] >= max_attempts:
                    raise WorkerDiedError(f"task {tasks[i]!r} failed {max_attempts} times (its worker died each time)")
                attempts[i] += 1
                advance(-done_units.pop(i, 0))
            pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, **guard)
            try:
                futures = {pool.submit(_pool_call, fn, i, tasks[i], q): i for i in pending}
                pending = []
                while futures:
                    done, _ = wait(futures, timeout=0.5, return_when=FIRST_COMPLETED)
                    _drain(q, advance, done_units)
                    broken = False
                    for fut in done:
                        i = futures.pop(fut)
                        try:
                            result = fut.result()
                        except BrokenProcessPool:
                            broken = True
                            pending.append(i)
                            continue
                        _drain(q, advance, done_units)
                        on_result(result)
                    if broken:
                        pending.extend(futures.values())
                        break
            finally:
                pool.shutdown(wait=True, cancel_futures=True)
    finally:
        _drain(q, advance, done_units)
        manager.shutdown()


# -- Ray ------------------------------------------------------------------------------------------------

def _ray_call(fn, task):
    units = [0]

    def progress(n):
        units[0] += n

    return fn(task, progress), units[0]


def check_reachable(address: str, timeout_s: float) -> None:
    """Raise ClusterUnreachableError unless something listens at ``HOST:PORT`` (``ray://`` prefix allowed)."""
    hostport = address.split("://", 1)[-1]
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit():
        raise ValueError(f"--ray wants 'local' or HOST:PORT of a running cluster, got {address!r}")
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as e:
        raise ClusterUnreachableError(
            f"no Ray cluster answers at {address} within {timeout_s:g} s ({e.strerror or e}); start one with "
            f"`ray start --head` on that machine and pass its address, or use --ray without an address") from None


def _run_ray(fn, tasks, address, on_result, advance, max_attempts, connect_timeout_s) -> None:
    # Imported here, not at the top: Ray is needed only with --ray and importing it costs ~0.5 s.
    import ray

    started = not ray.is_initialized()
    if started:
        if address in ("", "local"):
            ray.init(num_cpus=os.cpu_count(), include_dashboard=False, log_to_driver=False)
        else:
            check_reachable(address, connect_timeout_s)
            ray.init(address=address, log_to_driver=False)
    try:
        remote = ray.remote(max_retries=max_attempts - 1, retry_exceptions=False)(_ray_call)
        refs = {remote.remote(fn, task): task for task in tasks}
        try:
            while refs:
                done, _ = ray.wait(list(refs), num_returns=1)
                for r in done:
                    refs.pop(r)
                    result, units = ray.get(r)
                    advance(units)
                    on_result(result)
        finally:
            for r in refs:
                ray.cancel(r)
    finally:
        if started:
            ray.shutdown()
