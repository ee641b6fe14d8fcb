"""The summary of a protocol run: JSON for machines, Markdown with plots for people."""

from __future__ import annotations

import json
from pathlib import Path

from app.plots import RepetitionCurves, plot_repetitions, plot_settling_comparison
from app.runner import RunSummary

MM = 1e3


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
                "title": p.protocol.title,
                "file": p.protocol.path,
                "sha256": p.protocol.sha256,
                "model": p.protocol.model.value,
                "parameters": p.protocol.parameters.as_dict(),
                "acceptance": p.protocol.acceptance.describe(),
                "simulated_settling_time_s": p.simulated_settling_time_s,
                "verdict": p.verdict.value,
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
                    }
                    for r in p.repetitions
                ],
            }
            for p in summary.protocols
        ],
    }


def _cell(value: float | None) -> str:
    return "—" if value is None else f"{value:.2f}"


def write_report(summary: RunSummary, out_dir: Path) -> Path:
    """Write summary.json, report.md and its PNGs into ``out_dir``; returns the report's path."""
    out_dir = Path(out_dir)
    report = out_dir / "report.md"
    names = [p.protocol.name for p in summary.protocols]
    most = max((p.protocol.repetitions for p in summary.protocols), default=0)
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
    lines += ["", "Settling: last time |z1 - z_eq| exceeds the band (a fraction of the release "
              "displacement), z_eq from the settled tail. Simulated: the protocol's parameters "
              "from the nominal release.", ""]
    if summary.protocols:
        chart = plot_settling_comparison(
            out_dir / "settling_times.png", names,
            [p.simulated_settling_time_s for p in summary.protocols],
            [[r.settling_time_s for r in p.repetitions] for p in summary.protocols],
        )
        lines += [f"![settling times]({chart.name})", ""]
    for p in summary.protocols:
        proto = p.protocol
        lines += [
            f"## {proto.name}: {proto.title}", "",
            f"- protocol file `{proto.path}`, sha256 `{proto.sha256}`",
            f"- model `{proto.model.value}`; acceptance: {proto.acceptance.describe()}",
            f"- verdict: **{p.verdict.value.upper()}**", "",
            "| test | recording | status | settling (s) | simulated (s) | RMS residual (mm) "
            "| verdict | why |",
            "|---|---|---|---|---|---|---|---|",
        ]
        rows = []
        for r in p.repetitions:
            rms = "—" if r.rms_residual_m is None else f"{r.rms_residual_m * MM:.3f}"
            lines.append(
                f"| {r.index} | `{Path(r.path).name}` | {r.status.value} | "
                f"{_cell(r.settling_time_s)} | {_cell(r.simulated_settling_time_s)} | {rms} | "
                f"{r.verdict.value} | {'; '.join(r.reasons)} |"
            )
            if r.decay is not None:
                rows.append(RepetitionCurves(
                    f"test {r.index}: {r.verdict.value}", r.decay.t, r.decay.z1 - r.decay.z_eq,
                    None if r.decay.z2 is None else r.decay.z2 - r.decay.z_eq, r.simulated_z1,
                    proto.release.band * (r.release_displacement_m or proto.release.displacement_m),
                ))
        if rows:
            figure = plot_repetitions(out_dir / f"{proto.name}.png", proto.title, rows)
            lines += ["", f"![{proto.name}]({figure.name})"]
        lines.append("")
    report.write_text("\n".join(lines), encoding="utf-8")
    (out_dir / "summary.json").write_text(
        json.dumps(summary_dict(summary, report), indent=2), encoding="utf-8"
    )
    return report
