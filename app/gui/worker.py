"""The run in a plain worker thread, and what the window polls from it (no Qt).

The runner's progress callback runs in the worker thread; it only stores the latest progress and
queues finished repetitions under a lock. The window's timer takes them with ``poll``. After a
device or DAQ error the runner's thread waits for the operator's answer (``answer``); stopping
answers STOP. After the run, ``repeat`` runs one repetition again in a new thread.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, field
from pathlib import Path

from app.catalogue.hook import CatalogueWriter
from app.run_setup import PreparedRun
from app.runner import Decision, RepetitionResult, RunnerProgress, RunnerStage, RunSummary
from daq.acquisition import Acquisition, Progress
from daq.checklist import Checklist
from daq.run_log import RunLog


@dataclass
class WorkerSnapshot:
    stage: RunnerStage | None
    repetition: int
    repetitions: int
    acquisition: Acquisition | None
    progress: Progress | None = None
    """The current acquisition's latest progress (its ``rest`` while it waits for the bench to
    come to rest); None before its first."""
    question: RepetitionResult | None = None
    """A repetition that ended in a device or DAQ error, waiting for the operator's answer."""
    finished: list[RepetitionResult] = field(default_factory=list)
    """Repetitions finished since the previous poll."""
    done: bool = False


class RunWorker:
    """Runs ``prepared.run_and_report`` into ``out_dir`` in a thread (the shunt check, when
    asked, in that thread too); ``summary``, ``report`` and ``error`` are set when it ends. The
    window's runner waits for the bench to come to rest without a bound (its operator sees why
    and can abort) and asks after a device or DAQ error."""

    def __init__(self, prepared: PreparedRun, out_dir: Path,
                 catalogue: CatalogueWriter | None = None):
        self.log = RunLog(out_dir)  # the same run log beside the recordings as ``run`` writes
        self.prepared = prepared
        self.runner = prepared.runner(out_dir, run_id=self.log.run_id,
                                      on_progress=self._progress, on_device_error=self._ask,
                                      bounded_rest_wait=False, catalogue=catalogue)
        self.summary: RunSummary | None = None
        self.report: Path | None = None
        self.error: BaseException | None = None
        self._lock = threading.Lock()
        self._latest: RunnerProgress | None = None
        self._acquiring: Progress | None = None
        self._finished: list[RepetitionResult] = []
        self._question: RepetitionResult | None = None
        self._decision = Decision.STOP
        self._answered = threading.Event()
        self._stopping = False
        self._thread = threading.Thread(target=self._run, name="protocol-run", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def repeat(self, protocol: str, k: int, checklist: Checklist) -> None:
        """After the run ended: repetition ``k`` of ``protocol`` again into a new file (with
        the pre-run ``checklist`` judged for it), then the report anew
        (``PreparedRun.repeat_and_report``), in a new thread."""
        if self._thread.is_alive():
            raise RuntimeError("the run has not ended")
        with self._lock:
            self._stopping = False
            self._latest = self._acquiring = None
        self.error = None
        self._thread = threading.Thread(target=self._repeat, args=(protocol, k, checklist),
                                        name="protocol-repeat", daemon=True)
        self._thread.start()

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def join(self, timeout: float | None = None) -> None:
        self._thread.join(timeout)

    def request_stop(self) -> None:
        """Abort the current recording and skip the rest; a pending question is answered
        STOP."""
        with self._lock:
            self._stopping = True
            self._decision = Decision.STOP
            self._answered.set()
        self.runner.request_stop()

    def answer(self, decision: Decision) -> None:
        """The operator's answer to the pending question (none pending: nothing happens)."""
        with self._lock:
            if self._question is None or self._answered.is_set():
                return
            self._decision = decision
            self._answered.set()

    def poll(self) -> WorkerSnapshot:
        with self._lock:
            latest, finished, self._finished = self._latest, self._finished, []
            acquiring = self._acquiring
            question = None if self._answered.is_set() else self._question
        return WorkerSnapshot(
            stage=latest.stage if latest else None,
            repetition=latest.repetition if latest else 0,
            repetitions=latest.repetitions if latest else 0,
            acquisition=self.runner.current_acquisition,
            progress=acquiring,
            question=question,
            finished=finished,
            done=not self._thread.is_alive(),
        )

    def _progress(self, p: RunnerProgress) -> None:
        with self._lock:
            if p.stage is not RunnerStage.FINISHED:
                self._latest = p
            if p.stage is RunnerStage.REPETITION_STARTED:
                self._acquiring = None
            if p.acquisition is not None:
                self._acquiring = p.acquisition
            if p.result is not None:
                self._finished.append(p.result)

    def _ask(self, failed: RepetitionResult) -> Decision:
        """The runner's ``on_device_error``, in its thread: wait for ``answer`` or a stop."""
        with self._lock:
            if self._stopping:
                return Decision.STOP
            self._question = failed
            self._answered.clear()
        self._answered.wait()
        with self._lock:
            self._question = None
            return self._decision

    def _run(self) -> None:
        try:
            with self.log:
                self.summary, self.report = self.prepared.run_and_report(self.runner)
        except Exception as err:  # shown in the window and its log; the window goes on
            logging.getLogger(__name__).exception("the run failed")
            self.error = err

    def _repeat(self, protocol: str, k: int, checklist: Checklist) -> None:
        try:
            with self.log:
                self.summary, self.report = self.prepared.repeat_and_report(
                    self.runner, protocol, k, checklist)
        except Exception as err:
            logging.getLogger(__name__).exception("the repeat failed")
            self.error = err
