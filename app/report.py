"""The summary of a protocol run: JSON for machines, Markdown with plots for people."""

from __future__ import annotations

import json
from pathlib import Path

from app.outputs import create
from app.plots import RepetitionCurves, plot_repetitions, plot_settling_comparison
from app.protocol import SETTLING_CHART, Protocol
from app.runner import ProtocolResult, RunSummary, SettlingSpread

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


def summary_dict(summary: RunSummary, report_path: Path | None = None) -> dict[str, object]:
    return {
        "status": "aborted" if summary.aborted else "complete",
        "all_passed": summary.all_passed,
        "software_version": summary.software_version,
        "operator": summary.operator,
        "note": summary.note,
        "started": summary.started,
        "finished": summary.finished,
        "report": str(report_path) if report_path else None,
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
                "simulated_settling_time_s": p.simulated_settling_time_s,
                "verdict": p.verdict.value,
                "settling_spread": _spread_dict(p.spread),
                "bench_variability": _variability_name(p),
                "repetitions_not_run": p.protocol.repetitions - len(p.repetitions),
                "repetitions": [
                    {
                        "index": r.index,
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


def _skipped(summary: RunSummary) -> int:
    return sum(p.protocol.repetitions - len(p.repetitions) for p in summary.protocols)


def write_report(summary: RunSummary, out_dir: Path) -> Path:
    """Write summary.json, report.md and its PNGs into ``out_dir``; returns the report's path."""
    out_dir = Path(out_dir)
    report = out_dir / "report.md"
    names = [p.protocol.name for p in summary.protocols]
    most = max((len(p.repetitions) for p in summary.protocols), default=0)
    lines = [
        "# Release tests", "",
        f"cdpr-bench {summary.software_version}; started {summary.started}, finished "
        f"{summary.finished}; **{'ABORTED' if summary.aborted else 'complete'}**, "
        f"{'all passed' if summary.all_passed else 'not all passed'}.", "",
        f"Operator: {summary.operator or 'not given'}. Note: {summary.note or 'none'}.", "",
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
        lines += ["", f"{_skipped(summary)} repetitions not run (the run was stopped)."]
    lines += ["", "Settling: last time |z1 - z_eq| exceeds the band (a fraction of the release "
              "displacement), z_eq from the settled tail. Simulated: the protocol's parameters "
              "from the nominal release. Std: sample standard deviation of the tests that "
              "settled.", ""]
    if summary.protocols:
        chart = plot_settling_comparison(
            out_dir / f"{SETTLING_CHART}.png", names,
            [p.simulated_settling_time_s for p in summary.protocols],
            [[r.settling_time_s for r in p.repetitions] for p in summary.protocols],
        )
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
            "| test | recording | status | settling (s) | simulated (s) | RMS residual (mm) "
            "| verdict | why |",
            "|---|---|---|---|---|---|---|---|",
        ]
        rows = []
        for r in p.repetitions:
            rms = "—" if r.rms_residual_m is None else f"{r.rms_residual_m * MM:.3f}"
            recording = f"`{Path(r.path).name}`" if r.path else "none"
            lines.append(
                f"| {r.index} | {recording} | {r.status.value} | "
                f"{_cell(r.settling_time_s)} | {_cell(r.simulated_settling_time_s)} | {rms} | "
                f"{r.verdict.value} | {_inline('; '.join(r.reasons))} |"
            )
            if r.decay is not None:
                rows.append(RepetitionCurves(
                    f"test {r.index}: {r.verdict.value}", r.decay.t, r.decay.z1 - r.decay.z_eq,
                    None if r.decay.z2 is None else r.decay.z2 - r.decay.z_eq, r.simulated_z1,
                    proto.release.band * (r.release_displacement_m or proto.release.displacement_m),
                ))
        lines += _truth_table(p)
        if len(p.repetitions) < proto.repetitions:
            lines += ["", f"{proto.repetitions - len(p.repetitions)} of {proto.repetitions} "
                      "repetitions not run."]
        if rows:
            figure = plot_repetitions(out_dir / f"{proto.name}.png", proto.heading, rows)
            lines += ["", f"![{proto.name}]({figure.name})"]
        lines.append("")
    with create(report, text=True) as f:
        f.write("\n".join(lines))
    with create(out_dir / "summary.json", text=True) as f:
        f.write(json.dumps(summary_dict(summary, report), indent=2))
    return report
