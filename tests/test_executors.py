"""Where independent work runs: in this process, on a local pool, the same results in order."""

import operator

import pytest

from app.executors import MAX_WORKERS, ExecutorChoice, open_executor


def test_one_local_worker_runs_in_this_process():
    with open_executor(ExecutorChoice(1)) as workers:
        assert workers.executor is None and workers.count == 1
        assert list(workers.map(operator.sub, [5, 7, 9], [1, 2, 3])) == [4, 5, 6]


def test_a_pool_gives_the_same_results_in_the_order_given():
    with open_executor(ExecutorChoice(2)) as workers:
        assert workers.executor is not None and workers.count == 2
        assert list(workers.map(pow, range(20), [2] * 20)) == [k * k for k in range(20)]


@pytest.mark.parametrize("count", [0, -1, MAX_WORKERS + 1])
def test_worker_counts_out_of_bounds_are_refused(count):
    with pytest.raises(ValueError, match="workers"):
        ExecutorChoice(count)
