"""The summary of a protocol run: JSON for machines, Markdown with plots for people."""

from __future__ import annotations

import json
import os
import secrets
from collections.abc import Callable
from pathlib import Path

from app.outputs import create
from app.plots import RepetitionCurves, plot_repetitions, plot_settling_comparison
from app.protocol import SETTLING_CHART, Protocol
from app.runner import COUNTING_RULE, ProtocolResult, RepetitionResult, RunSummary, SettlingSpread
from daq.checklist import Checklist

MM = 1e3
UM_PER_H = 1e6 * 3600.0


def _spread_dict(spread: SettlingSpread | None) -> dict[str, float | int | None] | None:
    if spread is None:
        return None
    std = None if spread.n < 2 else spread.std_s
    return {"n": spread.n, "mean_s": spread.mean_s, "std_s": std, "min_s": spread.min_s,
            "max_s": spread.max_s, "range_s": spread.range_s}


def _variability_name(p: ProtocolResult) -> str:
    names = {r.truth.variability.name for r in p.repetitions if r.truth is not None}
    return ", ".join(sorted(names)) or "none"


def _attempt_dict(r: RepetitionResult, counts: bool) -> dict[str, object]:
    return {"attempt": r.attempt, "counts": counts, "path": r.path, "status": r.status.value,
            "verdict": r.verdict.value, "reasons": list(r.reasons),
            "device_error": r.device_error, "settling_time_s": r.settling_time_s}


def _not_run_reason(p: ProtocolResult) -> str | None:
    return (p.not_run_reason or None) if p.not_run else None


def summary_dict(summary: RunSummary, report_path: Path | None = None) -> dict[str, object]:
    return {
        "status": summary.status,
        "stopped_by": summary.stopped_by or None,
        "counting_rule": COUNTING_RULE,
        "all_passed": summary.all_passed,
        "software_version": summary.software_version,
        "operator": summary.operator,
        "note": summary.note,
        "started": summary.started,
        "finished": summary.finished,
        "report": str(report_path) if report_path else None,
        "checklist": summary.checklist.as_json() if summary.checklist is not None else None,
        "repeat_checklists": [{"protocol": r.protocol, "repetition": r.repetition,
                               "attempt": r.attempt, "checklist": r.checklist.as_json()}
                              for r in summary.repeat_checklists],
        "protocols": [
            {
                "name": p.protocol.name,
                "title": p.protocol.heading,
                "file": p.protocol.path,
                "sha256": p.protocol.sha256,
                "model": p.protocol.model.value,
                "parameters": p.protocol.parameters.as_dict(),
                "adjustments": [a.as_json() for a in p.protocol.changes],
                "acceptance": p.protocol.acceptance.describe(),
                "at_rest": p.protocol.at_rest.as_dict(),
                "pretension_tolerance": p.protocol.pretension_tolerance,
                "simulated_settling_time_s": p.simulated_settling_time_s,
                "verdict": p.verdict.value,
                "settling_spread": _spread_dict(p.spread),
                "bench_variability": _variability_name(p),
                "repetitions_not_run": len(p.not_run),
                "not_run": list(p.not_run),
                "not_run_reason": _not_run_reason(p),
                "repetitions": [
                    {
                        "index": r.index,
                        "attempt": r.attempt,
                        "attempts": [_attempt_dict(a, a is r) for a in p.attempts_of(r.index)],
                        "path": r.path,
                        "status": r.status.value,
                        "verdict": r.verdict.value,
                        "reasons": list(r.reasons),
                        "settling_time_s": r.settling_time_s,
                        "simulated_settling_time_s": r.simulated_settling_time_s,
                        "rms_residual_m": r.rms_residual_m,
                        "release_displacement_m": r.release_displacement_m,
                        "bench_truth": r.truth.as_json() if r.truth is not None else None,
                    }
                    for r in p.repetitions
                ],
            }
            for p in summary.protocols
        ],
    }


def _cell(value: float | None) -> str:
    return "—" if value is None else f"{value:.2f}"


def _truth_table(p: ProtocolResult) -> list[str]:
    """What the simulated bench drew for each repetition, beside what was measured."""
    reps = [r for r in p.repetitions if r.truth is not None]
    if not reps:
        return []
    lines = ["", "What the simulated bench did (its drawn variability, from each file's "
             "bench_truth; seed " + ", ".join(sorted({str(r.truth.seed) for r in reps})) + "):",
             "", "| test | release aim (mm) | release true (mm) | release measured (mm) | hold (s) "
             "| mu | f_pt (N) | laser drift z1 (µm/h) |", "|---|---|---|---|---|---|---|---|"]
    for r in reps:
        t = r.truth
        measured = ("—" if r.release_displacement_m is None
                    else f"{r.release_displacement_m * MM:.3f}")
        lines.append(
            f"| {r.index} | {t.release_displacement_m * MM:.3f} | {t.release_z1_m * MM:.3f} | "
            f"{measured} | {t.hold_s:.2f} | {t.mu:.4f} | {t.f_pt:.3f} | "
            f"{t.laser_drift_m_per_s[0] * UM_PER_H:+.1f} |")
    return lines


def _adjustments(protocol: Protocol) -> str:
    """The operator's changes to the protocol file, or that there were none."""
    if not protocol.changes:
        return "adjustments: none (the parameters are the protocol file's)"
    return ("adjusted for this run (the parameters used differ from the protocol file's): "
            + ", ".join(a.describe() for a in protocol.changes))


def _inline(text: str) -> str:
    """``text`` as one line of Markdown that cannot end a table cell or start a heading."""
    return " ".join(text.split()).replace("|", "\\|")


def _checklist_lines(summary: RunSummary) -> list[str]:
    """The pre-run checklist at Start and before each repeat after the run, and whether the
    operator started anyway."""
    lines = []
    if summary.checklist is not None:
        lines += [_checklist_line("Pre-run checklist at Start", summary.checklist), ""]
    for r in summary.repeat_checklists:
        lines += [_checklist_line(f"Pre-run checklist before the repeat of {r.protocol} "
                                  f"test {r.repetition} (attempt {r.attempt})", r.checklist), ""]
    return lines


def _checklist_line(head: str, checklist: Checklist) -> str:
    if checklist.started_anyway:
        failed = ", ".join(i.name for i in checklist.failed)
        head += f" (**started anyway** with {len(checklist.failed)} not ok: {failed})"
    return f"{head}: " + "; ".join(_inline(i.describe()) for i in checklist.items) + "."


def _skipped(summary: RunSummary) -> int:
    return sum(len(p.not_run) for p in summary.protocols)


def _attempt_cell(p: ProtocolResult, r: RepetitionResult) -> str:
    """The attempt's number, and whether it counts when its repetition has several."""
    if len(p.attempts_of(r.index)) == 1:
        return str(r.attempt)
    return f"{r.attempt} ({'counts' if p.counting(r.index) is r else 'does not count'})"


def _not_run_line(p: ProtocolResult) -> str:
    which = ", ".join(str(k) for k in p.not_run)
    return (f"{len(p.not_run)} of {p.protocol.repetitions} repetitions not run (repetition"
            f"{'s' if len(p.not_run) > 1 else ''} {which}): "
            f"{_inline(p.not_run_reason or 'the run was stopped')}.")


def _written(path: Path, replace: bool, write: Callable[[Path], object]) -> Path:
    """``write(target)`` a new file ``path``; with ``replace``, into a temporary beside it that
    then replaces ``path`` atomically (``os.replace``): a reader sees the old file or the new
    one, never half of one."""
    if not replace:
        write(path)
        return path
    temporary = path.with_name(f".{path.stem}.{os.getpid()}.{secrets.token_hex(4)}"
                               f"{path.suffix}")
    try:
        write(temporary)
        os.replace(temporary, path)
    finally:
        temporary.unlink(missing_ok=True)
    return path


def _write_text(text: str) -> Callable[[Path], None]:
    def write(path: Path) -> None:
        with create(path, text=True) as f:
            f.write(text)
    return write


def write_report(summary: RunSummary, out_dir: Path, *, replace: bool = False) -> Path:
    """Write summary.json, report.md and its PNGs into ``out_dir``; returns the report's path.

    They must be new, unless ``replace`` (after a repeated repetition): then each replaces its
    old version atomically. This is the one place where a file is replaced: these are the
    run's own index of its recordings, which themselves are never overwritten."""
    out_dir = Path(out_dir)
    report = out_dir / "report.md"
    names = [p.protocol.name for p in summary.protocols]
    most = max((max((r.index for r in p.repetitions), default=0) for p in summary.protocols),
               default=0)
    state = {"aborted": "ABORTED", "stopped": "STOPPED"}.get(summary.status, "complete")
    lines = [
        "# Release tests", "",
        f"cdpr-bench {summary.software_version}; started {summary.started}, finished "
        f"{summary.finished}; **{state}**, "
        f"{'all passed' if summary.all_passed else 'not all passed'}.", "",
        f"Operator: {summary.operator or 'not given'}. Note: {summary.note or 'none'}.", "",
        *_checklist_lines(summary),
        "## Settling times (s)", "",
        "| | " + " | ".join(names) + " |",
        "|---|" + "---|" * len(names),
        "| Simulated | " + " | ".join(_cell(p.simulated_settling_time_s)
                                    for p in summary.protocols) + " |",
    ]
    for k in range(1, most + 1):
        cells = []
        for p in summary.protocols:
            rep = next((r for r in p.repetitions if r.index == k), None)
            if rep is None:
                cells.append("not run")
            elif rep.settling_time_s is None:
                cells.append(rep.verdict.value)
            else:
                cells.append(f"{rep.settling_time_s:.2f}")
        lines.append(f"| Test {k} | " + " | ".join(cells) + " |")
    spreads = [p.spread for p in summary.protocols]
    lines.append("| Tests: mean ± std | " + " | ".join(
        "—" if s is None else f"{s.mean_s:.2f} ± {_cell(s.std_s if s.n > 1 else None)}"
        for s in spreads) + " |")
    lines.append("| Tests: min to max (range) | " + " | ".join(
        "—" if s is None else f"{s.min_s:.2f} to {s.max_s:.2f} ({s.range_s:.2f})"
        for s in spreads) + " |")
    if _skipped(summary):
        why = summary.stopped_by or "the run was stopped"
        lines += ["", f"{_skipped(summary)} repetitions not run ({_inline(why)})."]
    lines += ["", "Settling: last time |z1 - z_eq| exceeds the band (a fraction of the release "
              "displacement), z_eq from the settled tail. Simulated: the protocol's parameters "
              "from the nominal release. Std: sample standard deviation of the tests that "
              f"settled. A repetition run again lists every attempt: {COUNTING_RULE}.", ""]
    if summary.protocols:
        chart = _written(out_dir / f"{SETTLING_CHART}.png", replace, lambda path: (
            plot_settling_comparison(
                path, names, [p.simulated_settling_time_s for p in summary.protocols],
                [[r.settling_time_s for r in p.repetitions] for p in summary.protocols])))
        lines += [f"![settling times]({chart.name})", ""]
    for p in summary.protocols:
        proto = p.protocol
        lines += [
            f"## {proto.name}: {_inline(proto.heading)}", "",
            f"- protocol file `{proto.path}`, sha256 `{proto.sha256}`",
            f"- {_adjustments(proto)}",
            f"- model `{proto.model.value}`; acceptance: {proto.acceptance.describe()}",
            f"- simulated bench variability: {_variability_name(p)}",
            f"- verdict: **{p.verdict.value.upper()}**", "",
            "| test | attempt | recording | status | settling (s) | simulated (s) "
            "| RMS residual (mm) | verdict | why |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        rows = []
        for r in sorted(p.attempts, key=lambda a: (a.index, a.attempt)):
            rms = "—" if r.rms_residual_m is None else f"{r.rms_residual_m * MM:.3f}"
            recording = f"`{Path(r.path).name}`" if r.path else "none"
            lines.append(
                f"| {r.index} | {_attempt_cell(p, r)} | {recording} | {r.status.value} | "
                f"{_cell(r.settling_time_s)} | {_cell(r.simulated_settling_time_s)} | {rms} | "
                f"{r.verdict.value} | {_inline('; '.join(r.reasons))} |"
            )
            if r.decay is not None:
                attempt = "" if len(p.attempts_of(r.index)) == 1 else f" attempt {r.attempt}"
                rows.append(RepetitionCurves(
                    f"test {r.index}{attempt}: {r.verdict.value}", r.decay.t,
                    r.decay.z1 - r.decay.z_eq,
                    None if r.decay.z2 is None else r.decay.z2 - r.decay.z_eq, r.simulated_z1,
                    proto.release.band * (r.release_displacement_m or proto.release.displacement_m),
                ))
        lines += _truth_table(p)
        if p.not_run:
            lines += ["", _not_run_line(p)]
        if rows:
            figure = _written(out_dir / f"{proto.name}.png", replace,
                              lambda path, rows=rows, proto=proto: plot_repetitions(
                                  path, proto.heading, rows))
            lines += ["", f"![{proto.name}]({figure.name})"]
        lines.append("")
    _written(report, replace, _write_text("\n".join(lines)))
    _written(out_dir / "summary.json", replace,
             _write_text(json.dumps(summary_dict(summary, report), indent=2)))
    return report
