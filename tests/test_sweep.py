"""Sweeps: the same numbers as single simulations, the energy bookkeeping, files, bad input,
the Dask path, Ctrl-C and --resume."""

import json
import os
import signal
import subprocess
import sys

import h5py
import numpy as np
import pytest

from analysis import Friction, Model, Parameters, simulate, simulated_settling_time
from analysis.dissipation import dissipation, tallied_dissipation
from analysis.grid import GridAxis, GridError
from analysis.simulation import simulate_tally
from analysis.sweep import PointStatus, SweepResult, SweepSpec, run_sweep
from app.cli.commands.sweep import RESULT_FORMATS
from app.cli.main import main
from app.outputs import claim_new_file
from app.sweep_file import ParametersGiven, read_sweep, write_sweep
from tests.needs import need

SMALL = SweepSpec(Model.TMD, Parameters(),
                  (GridAxis("m_a", 0.04, 0.1, 2), GridAxis("k_a", 8.0, 14.0, 3)))


@pytest.fixture(scope="module")
def small_result():
    return run_sweep(SMALL)


def test_points_equal_single_simulations(small_result, capsys):
    for index in range(SMALL.size):
        p = SMALL.parameters_at(index)
        position = np.unravel_index(index, SMALL.shape)
        expected = simulated_settling_time(Model.TMD, p)
        assert small_result.settling_time_s[position] == pytest.approx(expected.time_s, abs=1e-9,
                                                                      nan_ok=True)
        status = PointStatus.SETTLED if expected.settled else PointStatus.NOT_SETTLED
        assert small_result.status[position] == status
        code = main(["simulate", "tmd", "--set", f"m_a={p.m_a!r}", "--set", f"k_a={p.k_a!r}",
                     "--json", "--stop-when-settled"])
        data = json.loads(capsys.readouterr().out)
        assert code == 0
        assert data["stick_slip_switches"] == small_result.switches[position]
        assert data["settled"] == expected.settled
        if expected.settled:
            assert data["settling_time_s"] == pytest.approx(expected.time_s, abs=1e-9)
    assert (small_result.status == PointStatus.SETTLED).sum() >= 4


def test_one_axis_etmd_and_free_equal_single_simulations():
    for model, axis in ((Model.ETMD, GridAxis("R_l", 1.0, 100.0, 3, log=True)),
                        (Model.FREE, GridAxis("m_e", 0.4, 0.6, 2))):
        result = run_sweep(SweepSpec(model, Parameters(), (axis,), z1_0=0.02, band=0.02))
        for k, value in enumerate(axis.values):
            expected = simulated_settling_time(model, Parameters().replace(**{axis.name: value}),
                                               z1_0=0.02, band=0.02)
            assert result.settling_time_s[k] == pytest.approx(expected.time_s, abs=1e-9)
    assert np.allclose(GridAxis("R_l", 1.0, 100.0, 3, log=True).values, [1.0, 10.0, 100.0])


@pytest.mark.parametrize(("model", "friction"), [
    (Model.FREE, Friction.EXACT), (Model.TMD, Friction.EXACT), (Model.ETMD, Friction.EXACT),
    (Model.TMD, Friction.REGULARISED),
])
def test_dissipated_energy_balances_the_energy_lost(model, friction):
    run = simulate(model, z1_0=0.03, duration=60.0, friction=friction)
    d = dissipation(run)
    assert d.lost_j > 0.5 * run.energy()[0]
    assert d.balance_error < 1e-4  # the quadratures against E(0) - E(end), computed apart


@pytest.mark.parametrize(("model", "friction", "duration"), [
    (Model.FREE, Friction.EXACT, 300.0), (Model.TMD, Friction.EXACT, 1200.0),
    (Model.TMD, Friction.EXACT, 60.0), (Model.ETMD, Friction.EXACT, 1200.0),
    (Model.TMD, Friction.REGULARISED, 30.0),
])
def test_tally_is_the_whole_run_without_its_samples(model, friction, duration):
    """A sweep's point keeps no samples: the same verdict, switches and energies, exactly, as
    the stored trajectory (settled and unsettled runs, with and without stick-slip)."""
    run = simulate(model, z1_0=-0.02, duration=duration, friction=friction, stop_band=0.04)
    tally = simulate_tally(model, z1_0=-0.02, band=0.04, duration=duration, friction=friction)
    assert tally.settling() == run.settling(0.04)
    assert tally.ends.switches == run.switches and tally.ends.status == run.status
    assert tallied_dissipation(tally) == dissipation(run)


def test_damper_share_limits():
    no_structure = Parameters(b_c=0.0, b_f=0.0)
    assert dissipation(simulate(Model.TMD, no_structure, duration=30.0)).damper_share == 1.0
    assert dissipation(simulate(Model.FREE, duration=30.0)).damper_share == 0.0
    frictionless = Parameters(b_a=0.0, mu=0.0)
    assert dissipation(simulate(Model.TMD, frictionless, duration=30.0)).damper_share == 0.0
    # ETMD with the coil as the only damper dissipation and no structural damping
    coil = Parameters(b_a=0.0, mu=0.0, b_c=0.0, b_f=0.0)
    assert dissipation(simulate(Model.ETMD, coil, duration=30.0)).damper_share == 1.0


def test_files_keep_every_number_and_the_nexus_layout(small_result, tmp_path):
    partial = SweepResult.empty(SMALL)
    for k in range(3):
        partial.store(_point(small_result, k))
    for name in ("s.h5", "s.csv"):
        path = new_sweep_file(tmp_path / name, partial, ParametersGiven("ident.json"))
        back, given = read_sweep(path)
        assert given == ParametersGiven("ident.json") and back.spec == SMALL
        np.testing.assert_array_equal(back.status, partial.status)
        np.testing.assert_array_equal(back.switches, partial.switches)
        np.testing.assert_array_equal(back.settling_time_s, partial.settling_time_s)
        np.testing.assert_array_equal(back.damper_share, partial.damper_share)
        assert back.pending.size == SMALL.size - 3
        back.store(_point(small_result, 3))  # what --resume does with it
        assert back.pending.size == SMALL.size - 4
    with h5py.File(tmp_path / "s.h5") as f:
        assert f.attrs["default"] == "entry" and f["entry"].attrs["default"] == "settling"
        data = f["entry/settling"]
        assert data.attrs["NX_class"] == "NXdata" and data.attrs["signal"] == "settling_time_s"
        assert list(data.attrs["axes"]) == ["m_a", "k_a"]
        assert data.attrs["k_a_indices"] == 1 and data["k_a"].attrs["units"] == "N/m"
        assert set(f["entry/parameters"]) == set(Parameters.names())
        assert f["entry/parameters/mu"][()] == 0.1


def new_sweep_file(path, result, given=None):
    return write_sweep(claim_new_file(path, "--out", RESULT_FORMATS), result, given)


def _point(result, k):
    from analysis.sweep import PointResult

    pos = np.unravel_index(k, result.spec.shape)
    return PointResult(k, float(result.settling_time_s[pos]), PointStatus(result.status[pos]),
                       int(result.switches[pos]), float(result.damper_share[pos]))


@pytest.mark.parametrize("argv", [
    ["tmd", "--grid", "foo=1:2:3"],
    ["tmd", "--grid", "R_l=1:2:3"],                     # not used by the TMD
    ["free", "--grid", "k_a=1:2:3"],
    ["tmd", "--grid", "g=9:10:3"],                      # not a design parameter
    ["tmd", "--grid", "k_a=5:5:3"],                     # empty
    ["tmd", "--grid", "k_a=6:5:3"],                     # inverted
    ["tmd", "--grid", "k_a=5:6:0"],
    ["tmd", "--grid", "k_a=5:6:1001"],
    ["tmd", "--grid", "k_a=5:6:900", "--grid", "m_a=0.01:0.1:900"],  # 810 000 points
    ["tmd", "--grid", "mu=-0.1:0.2:5"],                 # crosses mu >= 0
    ["tmd", "--grid", "k_a=5:1e9:3"],                   # a corner too stiff to integrate
    ["tmd", "--grid", "m_a=1e-4:0.2:3"],                # a corner too light
    ["tmd", "--grid", "b_a=0:1:5", "--log", "b_a"],     # log axis from 0
    ["tmd", "--grid", "k_a=5:6:3", "--log", "m_a"],
    ["tmd", "--grid", "k_a=5:6:3", "--grid", "k_a=7:8:3"],
    ["tmd", "--grid", "k_a=5:6:3", "--set", "k_a=5"],
    ["tmd", "--grid", "k_a=5:6"],
    ["tmd"],
    ["tmd", "--grid", "k_a=5:6:3", "--workers", "0"],
    ["tmd", "--grid", "k_a=5:6:3", "--band", "1.5"],
    ["tmd", "--grid", "k_a=5:6:3", "--duration", "1e6"],
    ["tmd", "--grid", "k_a=5:6:3", "--out", "x.txt"],
    ["tmd", "--grid", "k_a=5:6:3", "--out", "OLD.h5"],
    ["tmd", "--grid", "k_a=5:6:3", "--plot", "OLD.png"],
    ["--resume", "missing.h5"],
    ["--resume", "OLD.h5"],                              # not a sweep file
    ["tmd", "--resume", "OLD.h5"],
    ["--resume", "OLD.h5", "--band", "0.02"],
])
def test_bad_input_is_one_line_and_exit_2(argv, tmp_path, capsys, monkeypatch):
    def computed(*args, **kwargs):
        raise AssertionError("a point was computed before the refusal")

    for name in ("evaluate_point", "simulate_tally"):  # every simulation of a sweep
        monkeypatch.setattr(f"analysis.sweep.{name}", computed)
    for name in ("OLD.h5", "OLD.png"):
        (tmp_path / name).write_text("keep")
    argv = [str(tmp_path / a) if a.startswith("OLD") else a for a in argv]
    code = main(["sweep", *argv])
    err = capsys.readouterr().err
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and "error" in err
    for name in ("OLD.h5", "OLD.png"):
        assert (tmp_path / name).read_text() == "keep"


def test_a_point_too_costly_names_its_corner(capsys):
    """A corner of the grid that would need more than MAX_POINT_STEPS integration steps is refused
    with its values, before anything is computed: 1e9 N/m needs thousands of sub-steps a sample."""
    assert main(["sweep", "tmd", "--grid", "k_a=5:1e9:3", "--grid", "m_a=0.05:0.1:2"]) == 2
    err = capsys.readouterr().err
    assert "k_a=1e+09, m_a=0.05" in err and "integration steps" in err


def test_grid_axis_parse_errors():
    with pytest.raises(GridError):
        GridAxis.parse("k_a=1:x:3")
    assert GridAxis.parse("k_a=2:2:1").values.tolist() == [2.0]


def test_dask_cluster_gives_the_local_result(small_result):
    distributed = need("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        remote = run_sweep(SMALL, client.get_executor(), workers=2, points_per_task=2)
    np.testing.assert_array_equal(remote.settling_time_s, small_result.settling_time_s)
    np.testing.assert_array_equal(remote.status, small_result.status)
    np.testing.assert_array_equal(remote.switches, small_result.switches)
    np.testing.assert_array_equal(remote.damper_share, small_result.damper_share)


def test_process_pool_gives_the_local_result(small_result, capsys, tmp_path):
    out = tmp_path / "pool.h5"
    code = main(["sweep", "tmd", "--grid", "m_a=0.04:0.1:2", "--grid", "k_a=8:14:3",
                 "--workers", "2", "--out", str(out), "--plot", str(tmp_path / "p.png")])
    assert code == 0, capsys.readouterr().err
    back, _ = read_sweep(out)
    np.testing.assert_array_equal(back.settling_time_s, small_result.settling_time_s)
    np.testing.assert_array_equal(back.switches, small_result.switches)
    assert (tmp_path / "p.png").stat().st_size > 1000


def test_ctrl_c_keeps_the_partial_result_and_resume_completes_it(tmp_path):
    out = tmp_path / "cut.h5"
    grid = ["tmd", "--grid", "k_a=4:30:40", "--set", "m_a=0.05"]
    command = [sys.executable, "-m", "app.cli", "sweep", *grid, "--workers", "1",
               "--points-per-task", "1", "--progress", "--out", str(out)]
    proc = subprocess.Popen(command, stderr=subprocess.PIPE, stdout=subprocess.PIPE,
                            cwd=os.path.dirname(os.path.dirname(__file__)))
    seen = b""
    while b" 3/40 points" not in seen:  # wait until a few points are done
        chunk = proc.stderr.read1(4096)
        assert chunk, seen.decode(errors="replace")
        seen += chunk
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err.decode()
    assert b"--resume" in err
    partial, _ = read_sweep(out)
    done = 40 - partial.pending.size
    assert 3 <= done < 40
    assert main(["sweep", "--resume", str(out)]) == 0
    finished, _ = read_sweep(out)
    assert finished.complete
    whole = run_sweep(SweepSpec(Model.TMD, Parameters(m_a=0.05), (GridAxis("k_a", 4, 30, 40),)))
    np.testing.assert_array_equal(finished.settling_time_s, whole.settling_time_s)
    np.testing.assert_array_equal(finished.switches, whole.switches)
    np.testing.assert_array_equal(finished.damper_share, whole.damper_share)


@pytest.mark.parametrize(("command", "z0", "message"), [
    (["sweep", "tmd", "--grid", "k_a=4:40:3"], "10", "did you mean --z0 0.01, i.e. 10 mm?"),
    (["sweep", "tmd", "--grid", "k_a=4:40:3"], "0.2", "at most 0.15 m"),
    (["tune", "tmd", "--vary", "k_a", "--bounds", "k_a=4:40"], "30", "did you mean --z0 0.03"),
])
def test_z0_has_the_bound_and_the_mm_hint_of_simulate(command, z0, message, capsys):
    """One bound on a release for every command: the largest the bench applies (0.15 m)."""
    assert main([*command, "--z0", z0]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and message in err


def test_resuming_a_complete_sweep_prints_strict_json(small_result, tmp_path, capsys):
    """Nothing left to compute: no rate (not 'Infinity', which is not JSON)."""
    path = new_sweep_file(tmp_path / "done.h5", small_result)
    assert main(["sweep", "--resume", str(path), "--json"]) == 0

    def refuse(name):
        raise ValueError(f"{name} is not JSON")

    summary = json.loads(capsys.readouterr().out, parse_constant=refuse)
    assert summary["points_per_second"] is None
    assert main(["sweep", "--resume", str(path)]) == 0
    assert "inf" not in capsys.readouterr().out



@pytest.mark.parametrize("suffix", [".csv", ".h5"])
def test_a_resumed_sweep_keeps_the_time_of_its_earlier_runs(tmp_path, suffix):
    spec = SweepSpec(Model.TMD, Parameters(), (GridAxis("k_a", 8.0, 12.0, 3),), band=0.3,
                     duration=60.0)
    whole = run_sweep(spec, points_per_task=1)
    status = whole.status.copy()
    status[1:] = PointStatus.PENDING
    cut = SweepResult(spec, np.where(status == PointStatus.PENDING, np.nan,
                                     whole.settling_time_s), status, whole.switches,
                      whole.damper_share, 100.0)
    path = new_sweep_file(tmp_path / f"cut{suffix}", cut)
    partial, _ = read_sweep(path)
    assert partial.elapsed_s == 100.0
    assert run_sweep(spec, result=partial, points_per_task=1).elapsed_s > 100.0


FRAGILE = ["sweep", "tmd", "--grid", "k_a=10.39:10.39:1", "--grid", "b_a=0.183:0.183:1"]
"""Tune's old optimum: 0.93 s nominally, a long tail over the hold tolerance."""


def test_a_plain_sweeps_fragile_best_point_is_flagged(capsys):
    assert main(FRAGILE) == 0
    out = capsys.readouterr().out
    assert "warning: the best point: its p90 (" in out and "hides a long tail" in out
    assert main([*FRAGILE, "--json"]) == 0
    check = json.loads(capsys.readouterr().out)["tolerance_check"]
    assert check["distribution"]["n"] == 7 and "long tail" in check["warning"]
    assert check["distribution"]["p90"] > 10 * 0.93


def test_a_statistic_sweeps_fragile_best_point_is_flagged(capsys):
    assert main([*FRAGILE, "--over", "z0=0.027:0.033:5", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert "more than 10 times its nominal settling time (0.931 s)" in data["best_warning"]
    assert main([*FRAGILE, "--over", "z0=0.027:0.033:5"]) == 0
    assert "warning: the best point: its p90 (" in capsys.readouterr().out
