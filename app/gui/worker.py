"""The run in a plain worker thread, and what the window polls from it (no Qt).

The runner's progress callback runs in the worker thread; it only stores the latest progress and
queues finished repetitions under a lock. The window's timer takes them with ``poll``.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, field
from pathlib import Path

from app.run_setup import PreparedRun
from app.runner import RepetitionResult, RunnerProgress, RunnerStage, RunSummary
from daq.acquisition import Acquisition
from daq.run_log import RunLog


@dataclass
class WorkerSnapshot:
    stage: RunnerStage | None
    repetition: int
    repetitions: int
    acquisition: Acquisition | None
    finished: list[RepetitionResult] = field(default_factory=list)
    """Repetitions finished since the previous poll."""
    done: bool = False


class RunWorker:
    """Runs ``prepared.run_and_report`` into ``out_dir`` in a thread (the shunt check, when
    asked, in that thread too); ``summary``, ``report`` and ``error`` are set when it ends."""

    def __init__(self, prepared: PreparedRun, out_dir: Path):
        self.log = RunLog(out_dir)  # the same run log beside the recordings as ``run`` writes
        self.prepared = prepared
        self.runner = prepared.runner(out_dir, run_id=self.log.run_id,
                                      on_progress=self._progress)
        self.summary: RunSummary | None = None
        self.report: Path | None = None
        self.error: BaseException | None = None
        self._lock = threading.Lock()
        self._latest: RunnerProgress | None = None
        self._finished: list[RepetitionResult] = []
        self._thread = threading.Thread(target=self._run, name="protocol-run", daemon=True)

    def start(self) -> None:
        self._thread.start()

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def join(self, timeout: float | None = None) -> None:
        self._thread.join(timeout)

    def request_stop(self) -> None:
        self.runner.request_stop()

    def poll(self) -> WorkerSnapshot:
        with self._lock:
            latest, finished, self._finished = self._latest, self._finished, []
        return WorkerSnapshot(
            stage=latest.stage if latest else None,
            repetition=latest.repetition if latest else 0,
            repetitions=latest.repetitions if latest else 0,
            acquisition=self.runner.current_acquisition,
            finished=finished,
            done=not self._thread.is_alive(),
        )

    def _progress(self, p: RunnerProgress) -> None:
        with self._lock:
            if p.stage is not RunnerStage.FINISHED:
                self._latest = p
            if p.result is not None:
                self._finished.append(p.result)

    def _run(self) -> None:
        try:
            with self.log:
                self.summary, self.report = self.prepared.run_and_report(self.runner)
        except Exception as err:  # shown in the window and its log; the window goes on
            logging.getLogger(__name__).exception("the run failed")
            self.error = err
