"""Where independent work runs: in this process, on a local pool, the same results in order."""

import operator
import os
import signal

import pytest

from app.cli.executor_options import executor_choice
from app.cli.main import build_parser, main
from app.cli.terminal import stop_on_signals
from app.errors import TERMINATION_SIGNALS
from app.executors import MAX_WORKERS, ExecutorChoice, local_worker_limit, open_executor


def test_one_local_worker_runs_in_this_process():
    with open_executor(ExecutorChoice(1)) as workers:
        assert workers.executor is None and workers.count == 1
        assert list(workers.map(operator.sub, [5, 7, 9], [1, 2, 3])) == [4, 5, 6]


def test_a_pool_gives_the_same_results_in_the_order_given():
    with open_executor(ExecutorChoice(2)) as workers:
        assert workers.executor is not None and workers.count == 2
        assert list(workers.map(pow, range(20), [2] * 20)) == [k * k for k in range(20)]


def test_pool_workers_end_at_a_termination_signal_whatever_the_parent_had():
    """Forked while the command stops on SIGTERM and SIGHUP cooperatively, a worker still ends
    at them (the pool's terminate, the parent's death, a hang-up) and ignores Ctrl-C."""
    with stop_on_signals(lambda: None), open_executor(ExecutorChoice(2)) as workers:
        handlers = list(workers.map(signal.getsignal, [*TERMINATION_SIGNALS, signal.SIGINT]))
    assert handlers == [signal.SIG_DFL] * len(TERMINATION_SIGNALS) + [signal.SIG_IGN]


@pytest.mark.parametrize("count", [0, -1, MAX_WORKERS + 1])
def test_worker_counts_out_of_bounds_are_refused(count):
    with pytest.raises(ValueError, match="workers"):
        ExecutorChoice(count)


def _machine(monkeypatch, tmp_path, cores: int, available_kb: int | None) -> None:
    """This machine as ``cores`` usable cores and ``available_kb`` of MemAvailable."""
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(cores)))
    meminfo = tmp_path / "meminfo"
    meminfo.write_text("MemTotal:       32000000 kB\n"
                       + ("" if available_kb is None else f"MemAvailable: {available_kb} kB\n"))
    monkeypatch.setattr("app.executors.MEMINFO", meminfo)


@pytest.mark.parametrize(("cores", "available_kb", "most", "why"), [
    (2, 64_000_000, 8, "4 a core, 2 cores"),          # the cores bound
    (64, 1_000_000, 11, "1.0 GB of memory available"),  # the memory bound (90 MB a worker)
    (2, None, 8, "4 a core, 2 cores"),                 # no MemAvailable: the cores alone
])
def test_local_workers_are_bounded_by_cores_and_memory(cores, available_kb, most, why,
                                                       monkeypatch, tmp_path, capsys):
    _machine(monkeypatch, tmp_path, cores, available_kb)
    assert local_worker_limit().count == most
    for command, flag in (("sweep", "--workers"), ("tune", "--workers"), ("analyze", "--workers")):
        args = {"sweep": ["tmd", "--grid", "k_a=5:6:3"], "tune": ["tmd", "--vary", "k_a"],
                "analyze": [str(tmp_path)]}[command]
        assert main([command, *args, flag, str(most + 1)]) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1, err
        assert f"{flag} {most + 1}: this machine runs at most {most} local workers" in err
        assert why in err


def test_the_bound_is_met_and_the_default_keeps_within_it(monkeypatch, tmp_path):
    _machine(monkeypatch, tmp_path, 64, 1_000_000)
    parser = build_parser(["sweep"])
    at_most = parser.parse_args(["sweep", "tmd", "--grid", "k_a=5:6:3", "--workers", "11"])
    assert executor_choice(at_most).workers == 11
    default = parser.parse_args(["sweep", "tmd", "--grid", "k_a=5:6:3"])
    assert executor_choice(default).workers == 11       # one per core, but memory for 11
    _machine(monkeypatch, tmp_path, 3, 64_000_000)
    assert executor_choice(default).workers == 3


def test_a_remote_cluster_is_not_bounded_by_this_machine(monkeypatch, tmp_path):
    _machine(monkeypatch, tmp_path, 1, 100_000)
    args = build_parser(["sweep"]).parse_args(
        ["sweep", "tmd", "--grid", "k_a=5:6:3", "--workers", "64",
         "--scheduler", "tcp://10.0.0.5:8786"])
    assert executor_choice(args).workers == 64
