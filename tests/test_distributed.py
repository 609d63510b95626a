"""The task executor: every task run once, results handed back in the parent, progress summed, errors raised."""
import pytest
from evgrasp.distributed import run_tasks


class Counter:
    """What run_tasks needs of a progress bar: ``update(n)``."""

    n = 0

    def update(self, k):
        self.n += k


def square(task, progress):
    """A module-level (picklable) task: reports ``task`` progress units in two parts, returns task**2."""
    progress(task // 2)
    progress(task - task // 2)
    if task < 0:
        raise ValueError(f"negative task {task}")
    return task * task


@pytest.mark.parametrize("workers", [1, 2])
def test_every_task_runs_once_and_progress_adds_up(workers):
    tasks = list(range(7))
    results = []
    bar = Counter()
    run_tasks(square, tasks, workers=workers, on_result=results.append, bar=bar)
    assert bar.n == sum(tasks)
    assert sorted(results) == [t * t for t in tasks]
    if workers == 1:
        assert results == [t * t for t in tasks]  # in-process: in order


@pytest.mark.parametrize("workers", [1, 2])
def test_a_failing_task_raises_its_error(workers):
    with pytest.raises(ValueError, match="negative task -3"):
        run_tasks(square, [1, -3, 2], workers=workers)


def kill_and_list_survivors(proc, pid_dir, n: int, wait_s: float = 10.0) -> list:
    """Wait for ``n`` pid* files in ``pid_dir`` (each holding a child's pid), SIGKILL ``proc``; the children still
    running (not zombies) ``wait_s`` later, killed so none is left."""
    import os
    import signal
    import time
    deadline = time.time() + 60
    while sum(p.stat().st_size > 0 for p in pid_dir.glob("pid*")) < n and time.time() < deadline:
        time.sleep(0.1)
    pids = [int(p.read_text()) for p in pid_dir.glob("pid*")]
    assert len(pids) == n and proc.poll() is None
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()

    def alive(pid):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        with open(f"/proc/{pid}/stat") as f:  # a zombie has ended
            return f.read().split(")")[-1].split()[0] != "Z"

    deadline = time.time() + wait_s
    while any(alive(p) for p in pids) and time.time() < deadline:
        time.sleep(0.1)
    left = [p for p in pids if alive(p)]
    for p in left:
        os.kill(p, signal.SIGKILL)
    return left


def test_workers_end_when_the_run_is_killed(tmp_path):
    """A run killed with SIGKILL (no clean-up in it) leaves no worker running: each worker writes its pid and
    sleeps; once the parent is killed, every pid is gone within seconds."""
    import os
    import subprocess
    import sys
    import textwrap

    script = textwrap.dedent(f"""
        import os, time
        from evgrasp.distributed import run_tasks
        def sleeper(task, progress):
            open(os.path.join({str(tmp_path)!r}, f"pid{{task}}"), "w").write(str(os.getpid()))
            time.sleep(120)
        if __name__ == "__main__":
            run_tasks(sleeper, [0, 1], workers=2)
    """)
    (tmp_path / "run.py").write_text(script)
    env = {**os.environ, "PYTHONPATH": os.getcwd()}
    proc = subprocess.Popen([sys.executable, str(tmp_path / "run.py")], cwd=tmp_path, env=env)
    left = kill_and_list_survivors(proc, tmp_path, 2)
    assert not left, f"workers {left} outlived their run"
