"""Running episodes in parallel: local processes or Ray tasks (local or an existing cluster).

Episodes are independent and seeded by identity, so the schedule never changes a byte.  A
worker that dies mid-episode leaves only a ``.tmp`` file; its episode is run again (local
pool: the pool is rebuilt and unfinished episodes resubmitted; Ray: task retries).
"""
from __future__ import annotations

import multiprocessing as mp
import queue as queue_mod
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool

__all__ = ["run_processes", "run_ray"]

MAX_ATTEMPTS = 3


def _worker(cfg, ep, out, q):
    from evgrasp.generation import run_episode

    last = [0.0]

    def progress(ms, n_new):
        q.put((ms - last[0], n_new))
        last[0] = ms

    return run_episode(cfg, ep, out, overwrite=True, progress=progress)


def _drain(q, bar, events_seen):
    while True:
        try:
            d_ms, n = q.get_nowait()
        except (queue_mod.Empty, OSError, EOFError):
            return
        bar.update(round(d_ms))
        events_seen[0] += n


def run_processes(cfg, todo, out, overwrite, workers, on_done, bar, events_seen):
    ctx = mp.get_context("spawn")  # fresh interpreters: no forked GL contexts or numba state
    manager = ctx.Manager()
    q = manager.Queue()
    pending = list(todo)
    attempts = {ep.episode_id: 0 for ep in todo}
    try:
        while pending:
            with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
                futures = {}
                for ep in pending:
                    attempts[ep.episode_id] += 1
                    futures[pool.submit(_worker, cfg, ep, out, q)] = ep
                pending = []
                broken = False
                while futures:
                    done, _ = wait(futures, timeout=0.5, return_when=FIRST_COMPLETED)
                    _drain(q, bar, events_seen)
                    for fut in done:
                        ep = futures.pop(fut)
                        try:
                            on_done(fut.result())
                        except BrokenProcessPool:
                            broken = True
                            pending.append(ep)
                    if broken:
                        pending.extend(futures.values())
                        break
            for ep in pending:
                if attempts[ep.episode_id] >= MAX_ATTEMPTS:
                    raise RuntimeError(f"episode {ep.episode_id} failed {MAX_ATTEMPTS} times (worker died each time)")
    finally:
        _drain(q, bar, events_seen)
        manager.shutdown()


def run_ray(cfg, todo, out, overwrite, address, on_done, bar, events_seen, num_cpus: int | None = None):
    import os

    import ray

    from evgrasp.generation import run_episode

    started = not ray.is_initialized()
    if started:
        if address in ("", "local", None):
            ray.init(num_cpus=num_cpus or os.cpu_count(), include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
    try:
        task = ray.remote(max_retries=MAX_ATTEMPTS, retry_exceptions=False)(
            lambda c, e, o: run_episode(c, e, o, overwrite=True))
        refs = {task.remote(cfg, ep, str(out)): ep for ep in todo}
        while refs:
            done, _ = ray.wait(list(refs), num_returns=1)
            for r in done:
                ep = refs.pop(r)
                res = ray.get(r)
                bar.update(round(res["sim_s"] * 1000))
                events_seen[0] += res["events"]
                on_done(res)
    finally:
        if started:
            ray.shutdown()
