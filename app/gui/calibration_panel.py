"""The calibration panel: the calibration in use (method and date per channel, the too-old ones
marked) and the real bench's load-cell tare, two-point laser calibration and shunt check,
through ``daq.calibration`` (the same functions as ``cdpr-bench calibrate``). A measurement runs
off the GUI thread, with the idle monitor paused (the hardware is the measurement's). As in the
command, the bench's lease and the hardware's identity are checked before the operator is asked
to slacken the cables or to start: a bench in use is refused at once."""

from __future__ import annotations

import concurrent.futures
from collections.abc import Callable
from html import escape
from pathlib import Path

from PySide6 import QtCore, QtWidgets

from app.gui.builders import button
from app.gui.formats import MM
from app.run_setup import BenchChoice, ni_backend_for
from daq import calibration
from daq.calibration_age import calibration_status
from daq.channels import ChannelKind, ChannelMap
from daq.errors import ConfigurationError, DaqError

STALE = "#a05a00"


class CalibrationPanel(QtWidgets.QGroupBox):
    """``message(text, error=...)`` reports; ``pause``/``resume`` stop and restart the idle
    monitor; ``on_saved(channels)`` hands over the bench file's new channel map. The window's
    timer calls ``poll`` (True when a measurement just ended)."""

    def __init__(self, pool: concurrent.futures.Executor, choice: BenchChoice | None,
                 bench_path: Path | None, channels: ChannelMap, *,
                 message: Callable[..., None], pause: Callable[[], None],
                 resume: Callable[[], None], on_saved: Callable[[ChannelMap], None],
                 parent: QtWidgets.QWidget | None = None):
        super().__init__("Calibration", parent)
        self._pool, self._choice, self._bench_path = pool, choice, bench_path
        self.channels = channels
        self._message, self._pause, self._resume, self._on_saved = (
            message, pause, resume, on_saved)
        self._job: concurrent.futures.Future | None = None
        self._then: tuple[str, Callable] | None = None
        self._allowed = False
        layout = QtWidgets.QVBoxLayout(self)
        self.label = QtWidgets.QLabel()
        self.label.setObjectName("calibration")
        self.label.setWordWrap(True)
        self.label.setTextFormat(QtCore.Qt.TextFormat.RichText)
        layout.addWidget(self.label)
        self.warning = QtWidgets.QLabel()
        self.warning.setObjectName("calibration_warning")
        self.warning.setTextFormat(QtCore.Qt.TextFormat.PlainText)
        self.warning.setWordWrap(True)
        self.warning.setStyleSheet(f"color: {STALE};")
        layout.addWidget(self.warning)
        row = QtWidgets.QHBoxLayout()
        self.tare_button = button("Tare…", "tare", self.tare)
        self.laser_button = button("Laser two-point…", "laser_calibration", self.laser)
        self.shunt_button = button("Shunt check", "shunt_check", self.shunt)
        self.buttons = (self.tare_button, self.laser_button, self.shunt_button)
        for b in self.buttons:
            b.setToolTip(self.unavailable or "measures through the NI backend and writes the "
                         f"result, dated, into {bench_path} (the previous file kept as a backup)")
            row.addWidget(b)
        layout.addLayout(row)
        self.show_status()

    @property
    def real(self) -> bool:
        """The NI backend (not the simulated bench, not review only)."""
        return self._choice is not None and not self._choice.simulated

    @property
    def unavailable(self) -> str:
        """Why the actions cannot run here ('' when they can)."""
        if self._choice is None:
            return ("review only, no backend: nothing to measure (start with --backend ni "
                    "--bench FILE.toml to calibrate)")
        if self._choice.simulated:
            return "the simulated bench reads in SI: nothing to calibrate (the NI backend can)"
        if self._bench_path is None:
            return "start with --bench FILE.toml: the calibration is written into that file"
        return ""

    @property
    def busy(self) -> bool:
        return self._job is not None

    def set_allowed(self, allowed: bool) -> None:
        """The run state allows calibrating (connected, not running)."""
        self._allowed = allowed
        for b in self.buttons:
            b.setEnabled(allowed and not self.busy and not self.unavailable)

    def show_status(self) -> None:
        """The calibration in use, channels of the same calibration on one line; the too-old
        ones (and the warning) marked on the NI backend."""
        status = calibration_status(self.channels)
        stale = {c.channel for c in status.stale}
        groups: dict[tuple[str, bool], list[str]] = {}
        for c in status.channels:
            oldest = f"; {c.oldest} of {c.oldest_date[:10]}" if c.oldest else ""
            when = "nominal, never calibrated" if c.age_days is None else (
                f"{c.method}, {c.date[:10]}{oldest} (dated {-c.age_days:.0f} days in the "
                "future: not current)" if c.future
                else f"{c.method}, {c.date[:10]}{oldest} ({c.age_days:.0f} days)")
            groups.setdefault((when, c.channel in stale), []).append(c.channel)
        lines = []
        for (when, old), names in groups.items():
            line = escape(f"{', '.join(names)}: {when}")
            lines.append(f"<span style='color:{STALE}'>{line}</span>" if old and self.real
                         else line)
        shunt, passed = self._last_shunt_check()
        if shunt:
            lines.append(escape(shunt) if passed
                         else f"<span style='color:{STALE}'>{escape(shunt)}</span>")
        self.label.setText(escape(self._head()) + "<br>" + "<br>".join(lines))
        self.warning.setText(status.warning() if self.real else "")

    def _head(self) -> str:
        source = self.channels.source
        if self._choice is None:
            return "review only (no backend); the bench file's calibration:"
        if self._choice.simulated:
            return "simulated bench, its sensors read in SI; the bench file's calibration:"
        return f"in use ({Path(source).name if source else 'bench'}):"

    def _last_shunt_check(self) -> tuple[str, bool]:
        """The bench file's newest shunt check and whether it passed ('' when there is none,
        or no bench file)."""
        if self._bench_path is None:
            return "", True
        try:
            entries = calibration.history(self._bench_path)
        except (ConfigurationError, OSError):
            return "", True  # the channel map read it: a later edit is the next load's to refuse
        checks = [e for e in entries if e.method == "shunt check"]
        if not checks:
            return "", True
        date = checks[-1].date
        failed = [e.channel for e in checks
                  if e.date == date and not e.values.get("passed", False)]
        said = f"FAILED ({', '.join(failed)})" if failed else "passed"
        return f"last shunt check: {date[:10]} {date[11:16]} UTC, {said}", not failed

    # -- measuring ----------------------------------------------------------------------------

    def _measure(self, what: str, measure, then, *, doing: str = "measuring") -> None:
        """Pause the monitor, run ``measure(source)`` in the pool, then ``then(result)`` in
        ``poll``; nothing measured when the bench file does not read whole or could not be
        saved into (its folder, or a layout a save could not update)."""
        assert self._choice is not None
        if self._bench_path is not None:
            try:
                calibration.load_bench(self._bench_path)
                calibration.check_writable(self._bench_path)
            except (DaqError, ValueError, OSError) as err:
                self._message(f"{what}: not measured: {err}", error=True)
                return
        self._pause()
        source = ni_backend_for(self._choice)

        def job():
            try:
                return measure(source)
            finally:
                source.close()

        self._job = self._pool.submit(job)
        self._then = (what, then)
        self.set_allowed(self._allowed)
        self._message(f"{what}: {doing}…")

    def poll(self) -> bool:
        job = self._job
        if job is None or not job.done():
            return False
        assert self._then is not None
        what, then = self._then
        self._job = self._then = None
        try:
            then(job.result())
        except (DaqError, ValueError, OSError) as err:
            self._message(f"{what}: {err}; nothing written", error=True)
        if self._job is None:  # ``then`` did not start the next measurement
            self._resume()
        self.set_allowed(self._allowed)
        return True

    def _checked_then(self, what: str, ask: Callable[[], None]) -> None:
        """Check the bench (its lease, the hardware's identity), then ``ask`` the operator
        (who starts the measurement); a refusal of the check comes before the question."""
        channels = self.channels
        self._measure(what, lambda source: source.check_identity(channels),
                      lambda _reports: ask(), doing="checking the bench")

    def _save(self, result: calibration.CalibrationResult) -> None:
        assert self._bench_path is not None
        saved = calibration.save(self._bench_path, result)
        self.channels = calibration.load_bench(self._bench_path)
        self._on_saved(self.channels)
        self.show_status()
        backup = f" (previous file kept as {saved.backup.name})" if saved.backup else ""
        self._message(f"calibration written into {saved.path}{backup}", success=True)

    @QtCore.Slot()
    def tare(self) -> None:
        channels = self.channels

        def then(result: calibration.TareResult) -> None:
            shifts = ", ".join(f"{z.channel} {z.shift_n:+.3f} N" for z in result.zeros)
            self._message(f"tare: new zeros measured (readings shift by {shifts})")
            self._save(result)

        def slack() -> None:
            answer = QtWidgets.QMessageBox.question(
                self, "Tare the load cells",
                "Slacken every cable (no load on the load cells), then press Yes to measure "
                "their new zeros.")
            if answer != QtWidgets.QMessageBox.StandardButton.Yes:
                self._message("tare cancelled: nothing written")
                return
            self._measure("tare", lambda source: calibration.tare(source, channels), then)

        self._checked_then("tare", slack)

    @QtCore.Slot()
    def laser(self) -> None:
        channels = self.channels
        lasers = [c.name for c in channels.channels if c.kind is ChannelKind.LASER]
        name, ok = QtWidgets.QInputDialog.getItem(self, "Laser two-point calibration",
                                                  "laser:", lasers, 0, False)
        if not ok:
            return
        points: list[calibration.LaserPoint] = []

        def ask_point() -> None:
            k = len(points) + 1
            position, ok = QtWidgets.QInputDialog.getDouble(
                self, "Laser two-point calibration",
                f"{name}: put the target at a known position ({k} of 2) and enter it in mm; "
                "OK measures:", -50.0 if k == 1 else 50.0, -1000.0, 1000.0, 3)
            if not ok:
                self._message("laser calibration cancelled: nothing written")
                return
            self._measure(f"laser {name} point {k}", lambda source: calibration.laser_point(
                source, channels, name, position / MM), got_point)

        def got_point(point: calibration.LaserPoint) -> None:
            points.append(point)
            self._message(f"laser {name}: {point.reading.mean:.6f} V at "
                          f"{point.position_m * MM:+.3f} mm")
            if len(points) < 2:
                QtCore.QTimer.singleShot(0, ask_point)
                return
            result = calibration.laser_two_point(channels, name, points[0], points[1])
            self._message(f"laser {name}: slope {result.scale.slope * MM:.4f} mm/V, offset "
                          f"{result.scale.offset * MM:+.4f} mm")
            self._save(result)

        self._checked_then(f"laser {name}", ask_point)

    @QtCore.Slot()
    def shunt(self) -> None:
        channels = self.channels

        def then(result: calibration.ShuntResult) -> None:
            checks = ", ".join(f"{c.channel} {c.error:+.2%}" for c in result.checks)
            self._message(f"shunt check {'passed' if result.passed else 'FAILED'}: {checks}",
                          error=not result.passed)
            self._save(result)

        self._measure("shunt check", lambda source: calibration.shunt_check(source, channels),
                      then)
