"""The executor interface: local in-process, local pool, Dask."""

from __future__ import annotations

import operator
import os

import pytest

from explorer.errors import ExplorerError
from explorer.executor import DaskExecutor, LocalExecutor, get_executor, reused_pools


@pytest.mark.parametrize("jobs", [1, 2])
def test_local_map_keeps_order(jobs):
    items = list(range(-6, 7))
    with get_executor(jobs) as ex:
        assert isinstance(ex, LocalExecutor) and ex.jobs == jobs
        assert list(ex.map(abs, items)) == [abs(i) for i in items]
        done = dict(ex.as_completed(operator.neg, items))
        assert done == {k: -i for k, i in enumerate(items)}


def _pid(_: int) -> int:
    return os.getpid()


def _worker_pids(count: int = 6) -> set[int]:
    with get_executor(2) as ex:
        return set(ex.map(_pid, range(count)))


def test_reused_pools_start_the_workers_once_per_block(monkeypatch):
    """Inside ``reused_pools()`` one pool serves every executor of its size (a run's steps
    start their workers once); outside, each executor starts and stops its own; the
    block's end stops the pool, an error inside it included."""
    from explorer import executor

    monkeypatch.setattr(executor, "_kept", False)  # as in a process that ran no Study
    monkeypatch.setattr(executor, "_shared_pools", None)
    separate = [_worker_pids(), _worker_pids()]
    assert os.getpid() not in separate[0] and not separate[0] & separate[1]
    with reused_pools():
        shared = [_worker_pids(), _worker_pids(), _worker_pids()]
        with reused_pools():  # nested: the outer block's pool
            shared.append(_worker_pids())
    assert len(set().union(*shared)) <= 2 and os.getpid() not in set().union(*shared)
    assert not _worker_pids() & set().union(*shared)  # that pool was shut down
    with pytest.raises(TypeError), reused_pools(), get_executor(2) as ex:
        list(ex.map(abs, [1, "x", 3]))
    assert not _worker_pids() & set().union(*shared)


KEPT = """
import os, sys
sys.path.insert(0, sys.argv[1])
from test_data_executor import _worker_pids
from explorer.executor import keep_pools, reused_pools
keep_pools()
first = _worker_pids()
with reused_pools():
    second = _worker_pids()
third = _worker_pids()
print(len(first | second | third), os.getpid() in first | second | third)
"""


def test_kept_pools_serve_every_later_executor_until_the_process_exits():
    """``keep_pools()`` (a notebook's Study): every later executor, inside a
    ``reused_pools()`` block or not, uses the same workers; the process exits cleanly."""
    import subprocess
    import sys
    from pathlib import Path

    done = subprocess.run([sys.executable, "-c", KEPT, str(Path(__file__).parent)],
                          capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    workers, parent_worked = done.stdout.split()
    assert int(workers) <= 2 and parent_worked == "False", done.stdout  # three executors


def test_local_errors_propagate():
    with get_executor(2) as ex, pytest.raises(TypeError):
        list(ex.map(abs, [1, "x", 3]))
    with pytest.raises(ExplorerError):
        LocalExecutor(0)


def test_unreachable_scheduler_is_a_clear_error():
    # how quickly it comes: benchmarks/bench_latency.py
    with pytest.raises(ExplorerError, match="cannot reach the Dask scheduler"):
        get_executor(scheduler="tcp://127.0.0.1:9")


def test_dask_executor_with_an_in_process_cluster():
    distributed = pytest.importorskip("distributed")
    with distributed.Client(
        processes=False, n_workers=1, threads_per_worker=2, dashboard_address=None
    ) as client, DaskExecutor(client) as ex:
        assert list(ex.map(abs, [-3, 2, -1])) == [3, 2, 1]
        assert sorted(ex.as_completed(abs, [-3, 2])) == [(0, 3), (1, 2)]
