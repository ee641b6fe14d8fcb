"""``sweep ... --over ... --statistic S --out FILE``: the sweep file keeps the nominal sweep and
each point's distribution with the uncertainty; read back it is what was printed; ``--plot``
draws the nominal map beside the statistic's."""

import json
import math

import numpy as np
import pytest

from analysis import Model, Parameters
from analysis.distribution_sweep import DistributionSweep
from analysis.grid import GridAxis
from analysis.sweep import PointResult, PointStatus, SweepResult, SweepSpec, evaluate_point
from app.cli.main import main
from app.design_plots import sweep_figure
from app.sweep_file import read_sweep

GRID = ["--grid", "k_a=8:14:3", "--grid", "b_a=0.1:0.4:3"]
OVER = ["--over", "z0=0.028:0.032:3", "--band", "0.3", "--duration", "20", "--workers", "1"]


def _sweep(tmp_path, capsys, name: str, *extra: str) -> dict:
    out = tmp_path / name
    assert main(["sweep", "tmd", *GRID, *OVER, "--out", str(out), "--json", *extra]) == 0
    return json.loads(capsys.readouterr().out)


def _plain(values: np.ndarray) -> list:
    return np.where(np.isfinite(values), values, None).tolist()


@pytest.mark.parametrize("name", ["s.h5", "s.csv"])
def test_a_statistic_sweep_file_reads_back_as_printed(tmp_path, capsys, name):
    printed = _sweep(tmp_path, capsys, name, "--statistic", "p90")
    back, given = read_sweep(tmp_path / name)
    assert isinstance(back, DistributionSweep) and given is None
    assert printed["out"] == str(tmp_path / name)
    assert _plain(back.statistics["p90"]) == printed["settling_time_s"]
    assert _plain(back.nominal.settling_time_s) == printed["nominal_settling_time_s"]
    assert back.nominal.complete and back.spec.band == 0.3 and back.spec.duration == 20.0
    assert [(r.name, r.low, r.high, r.n) for r in back.uncertainty.ranges] == [
        ("z0", 0.028, 0.032, 3)]
    assert set(back.worst) == {"z0"} and set(back.statistics) == {"min", "median", "p90",
                                                                  "max"}
    # independently: the three releases of the grid's first point, one at a time
    p = Parameters().replace(k_a=8.0, b_a=0.1)
    times = []
    for z0 in (0.028, 0.030, 0.032):
        point = evaluate_point(Model.TMD, p, z1_0=z0, band=0.3, duration=20.0)
        times.append(point.settling_time_s if point.status is PointStatus.SETTLED
                     else math.inf)
    assert back.statistics["min"][0, 0] == min(times)
    assert back.statistics["median"][0, 0] == np.median(times)
    assert back.statistics["p90"][0, 0] == pytest.approx(np.percentile(times, 90), rel=1e-12)
    assert back.statistics["max"][0, 0] == max(times)
    assert back.worst["z0"][0, 0] == (0.028, 0.030, 0.032)[int(np.argmax(times))]
    assert back.not_settled[0, 0] == np.mean(~np.isfinite(times))
    assert back.nominal.settling_time_s[0, 0] == times[1]  # the nominal release is z0 30 mm


@pytest.mark.parametrize("name", ["never.h5", "never.csv"])
def test_never_settled_statistics_are_kept_infinite(tmp_path, capsys, name):
    out = tmp_path / name
    assert main(["sweep", "tmd", "--grid", "k_a=8:14:3", "--over", "z0=0.028:0.032:3",
                 "--duration", "3", "--workers", "1", "--statistic", "median", "--out",
                 str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["settling_time_s"] == [None, None, None]
    back, _ = read_sweep(out)
    for s in ("min", "median", "p90", "max"):
        assert back.statistics[s].tolist() == [math.inf] * 3
    assert back.not_settled.tolist() == [1.0] * 3
    assert back.worst["z0"].tolist() == [0.028] * 3  # the first of equals
    assert (back.nominal.status == PointStatus.NOT_SETTLED).all()


def test_a_statistic_sweep_resumed_takes_its_uncertainty_from_its_file(tmp_path, capsys):
    _sweep(tmp_path, capsys, "s.h5")
    path = tmp_path / "s.h5"
    before = path.read_bytes()
    for extra, words in ((["--over", "z0=0.028:0.032:3"], "takes the uncertainty from its file"),
                         (["--seed", "4"], "--seed 4: this sweep was computed with --seed 0"),
                         (["--band", "0.2"], "--band 0.2: this sweep was computed with --band")):
        assert main(["sweep", "--resume", str(path), *extra]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and words in err[0], err
    assert path.read_bytes() == before
    assert main(["sweep", "--resume", str(path), "--statistic", "max", "--json"]) == 0
    resumed = json.loads(capsys.readouterr().out)
    assert resumed["statistic"] == "max" and resumed["counts"]["pending"] == 0


Z0 = '{"name": "z0", "low": 0.028, "high": 0.032, "n": 3}'


@pytest.mark.parametrize("column, value, words", [
    ("p90_s", "nan", "p90_s: not a number"),
    ("min_s", "99", "not min <= median <= p90 <= max"),
    ("not_settled_share", "1.5", "not_settled_share: not a share"),
    ("worst_z0", "", "worst_z0: not a number"),
    (None, Z0.replace('"n": 3', '"n": 0'), "--over z0=0.028:0.032:0: N must be from 2"),
    (None, Z0.replace('"n": 3', '"n": "3"'), "uncertainty n '3': not an integer"),
])
def test_a_hand_edited_statistic_csv_is_refused_in_one_line(tmp_path, capsys, column, value,
                                                            words):
    _sweep(tmp_path, capsys, "s.csv")
    path = tmp_path / "s.csv"
    first, header, row, *rest = path.read_text().splitlines(keepends=True)
    assert Z0 in first
    if column is None:  # the uncertainty's range in the header line
        first = first.replace(Z0, value)
    else:  # the first point's value in the column
        cells = row.rstrip("\n").split(",")
        cells[header.rstrip("\n").split(",").index(column)] = value
        row = ",".join(cells) + "\n"
    path.write_text(first + header + row + "".join(rest))
    edited = path.read_bytes()
    assert main(["sweep", "--resume", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a readable sweep file" in err[0] and words in err[0], err
    assert path.read_bytes() == edited


def _result(spec: SweepSpec, times: list[float]) -> SweepResult:
    result = SweepResult.empty(spec)
    for k, t in enumerate(times):
        status = PointStatus.SETTLED if math.isfinite(t) else PointStatus.NOT_SETTLED
        result.store(PointResult(k, t if math.isfinite(t) else math.nan, status, 0, 0.5))
    return result


def test_the_plot_sets_the_nominal_map_beside_the_statistics_on_one_colour_scale():
    spec = SweepSpec(Model.TMD, Parameters(), (GridAxis("k_a", 4.0, 30.0, 3),
                                               GridAxis("m_a", 0.01, 0.1, 2)))
    nominal = _result(spec, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    p90 = _result(spec, [2.0, 3.0, 4.0, 5.0, 9.0, math.inf])
    fig = sweep_figure(p90, "TMD", nominal, "p90 over 3 samples of z0")
    left, right, bar = fig.axes
    assert left.get_title() == "nominal (one release)"
    assert right.get_title() == "p90 over 3 samples of z0"
    assert left.collections[0].get_clim() == right.collections[0].get_clim() == (1.0, 9.0)
    np.testing.assert_allclose(bar.get_ylim(), (1.0, 9.0))
    line = SweepSpec(Model.TMD, Parameters(), (GridAxis("k_a", 4.0, 30.0, 3),))
    fig = sweep_figure(_result(line, [2.0, 3.0, 4.0]), "TMD", _result(line, [1.0, 2.0, 3.0]),
                       "p90")
    (ax,) = fig.axes
    labels = ax.get_legend_handles_labels()[1]
    assert "nominal (one release)" in labels and "p90" in labels
