"""The simulated bench's per-repetition variability: its draws, its bounds, and that the truth
recorded in the file is what the bench did (checked against independent measurements of the
recorded signals, not against the drawing code)."""

import json
import math
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from analysis import Model, Parameters, cables, simulate
from app.protocol import ProtocolError, load_protocol
from daq.acquisition import Acquisition, AcquisitionSettings
from daq.channels import load_channel_map
from daq.reader import open_recording, validate_recording
from daq.recording import RecordingWriter, RunMetadata
from daq.simulated import AS_FAST_AS_POSSIBLE, Sensors, SimulatedBench
from daq.variability import (
    BOUNDS,
    BenchVariability,
    VariabilityError,
    load_variability,
    parse_variability,
)

CHANNELS = load_channel_map()
P = Parameters()
DEFAULT = BenchVariability.default()


def draws(variability, n, repetition, displacement=0.03, hold=2.0):
    return [variability.draw(P, displacement, hold, seed=s, repetition=repetition)
            for s in range(n)]


# -- the draws ------------------------------------------------------------------------------


def test_same_seed_and_repetition_same_draw_whatever_else_was_drawn():
    a = DEFAULT.draw(P, 0.03, 2.0, seed=11, repetition=3)
    DEFAULT.draw(P, 0.03, 2.0, seed=99, repetition=1)  # other draws in between change nothing
    b = DEFAULT.draw(P, 0.03, 2.0, seed=11, repetition=3)
    assert a == b
    assert DEFAULT.draw(P, 0.03, 2.0, seed=12, repetition=3) != a
    assert DEFAULT.draw(P, 0.03, 2.0, seed=11, repetition=2) != a


def test_none_draws_the_nominal_bench():
    t = BenchVariability().draw(P, 0.03, 2.0, seed=5, repetition=7)
    assert (t.release_displacement_m, t.hold_s, t.mu, t.f_pt) == (0.03, 2.0, P.mu, P.f_pt)
    assert t.laser_drift_m_per_s == (0.0, 0.0) and t.load_cell_drift_n_per_s == (0.0,) * 4


def test_the_draws_follow_the_documented_distributions():
    """Over 2000 seeds: release normal with the stated SD (clipped at 3 SD), hold uniform over
    +-spread, log(mu) and log(f_pt) random walks whose SD grows as sqrt(k), drift rates with the
    stated SD. Tolerances ~5 standard errors of the estimates."""
    n = 2000
    first, fourth = draws(DEFAULT, n, 1), draws(DEFAULT, n, 4)
    release = np.array([t.release_displacement_m for t in first]) - 0.03
    assert np.std(release) == pytest.approx(DEFAULT.release_displacement_sd_m, rel=0.08)
    assert np.max(np.abs(release)) <= 3 * DEFAULT.release_displacement_sd_m + 1e-15
    hold = np.array([t.hold_s for t in first])
    assert 1.0 <= hold.min() < 1.01 and 2.99 < hold.max() <= 3.0
    assert np.mean(hold) == pytest.approx(2.0, abs=0.04)
    for k, reps in ((1, first), (4, fourth)):
        log_mu = np.log([t.mu / P.mu for t in reps])
        log_f = np.log([t.f_pt / P.f_pt for t in reps])
        assert np.std(log_mu) == pytest.approx(DEFAULT.mu_drift * math.sqrt(k), rel=0.08)
        assert np.std(log_f) == pytest.approx(DEFAULT.f_pt_drift * math.sqrt(k), rel=0.08)
    lasers = np.array([t.laser_drift_m_per_s for t in first])
    cells = np.array([t.load_cell_drift_n_per_s for t in first])
    assert np.std(lasers, axis=0) == pytest.approx([DEFAULT.laser_drift_sd_m_per_s] * 2, rel=0.1)
    assert np.std(cells, axis=0) == pytest.approx([DEFAULT.load_cell_drift_sd_n_per_s] * 4,
                                                  rel=0.1)


def test_a_drift_is_a_walk_consecutive_repetitions_are_close():
    """Repetitions k and k+1 share k steps: their log-difference has the SD of one step, while
    repetitions 1 and 9 are sqrt(8) steps apart."""
    n = 1000
    r1, r2, r9 = draws(DEFAULT, n, 1), draws(DEFAULT, n, 2), draws(DEFAULT, n, 9)
    one = np.log([b.mu / a.mu for a, b in zip(r1, r2, strict=True)])
    eight = np.log([b.mu / a.mu for a, b in zip(r1, r9, strict=True)])
    assert np.std(one) == pytest.approx(DEFAULT.mu_drift, rel=0.1)
    assert np.std(eight) == pytest.approx(DEFAULT.mu_drift * math.sqrt(8), rel=0.1)


@pytest.mark.parametrize("key", list(BOUNDS))
def test_every_key_is_bounded(key):
    with pytest.raises(VariabilityError, match=key):
        BenchVariability(**{key: -1e-12})
    with pytest.raises(VariabilityError, match=key):
        BenchVariability(**{key: BOUNDS[key].maximum * 1.01})
    with pytest.raises(VariabilityError, match=key):
        BenchVariability(**{key: math.nan})
    BenchVariability(**{key: BOUNDS[key].maximum})


def test_a_release_scatter_too_large_for_the_release_is_refused():
    with pytest.raises(VariabilityError, match=r"too large for a release of 0\.006"):
        BenchVariability(release_displacement_sd_m=0.0011).draw(P, 0.006, 2.0, seed=1,
                                                                repetition=1)
    with pytest.raises(VariabilityError, match="repetition 0"):
        DEFAULT.draw(P, 0.03, 2.0, seed=1, repetition=0)


def test_files_and_names(tmp_path):
    assert parse_variability("default") == DEFAULT
    assert parse_variability("none").is_none
    f = tmp_path / "v.toml"
    f.write_text('preset = "default"\nmu_drift = 0.2\n')
    v = load_variability(f)
    assert v.mu_drift == 0.2 and v.f_pt_drift == DEFAULT.f_pt_drift and v.name == str(f)
    f.write_text("mu_drift = 0.2\n")  # without a preset, unlisted keys do not scatter
    assert load_variability(f) == BenchVariability(mu_drift=0.2)
    f.write_text("mu_drfit = 0.2\n")
    with pytest.raises(VariabilityError, match="unknown key 'mu_drfit'"):
        load_variability(f)
    f.write_text("mu_drift = 0.9\n")
    with pytest.raises(VariabilityError, match=r"'mu_drift': 0\.9 is above the maximum 0\.5"):
        load_variability(f)
    with pytest.raises(VariabilityError, match="no such file"):
        parse_variability(str(tmp_path / "missing.toml"))


def test_protocols_opt_in_with_a_variability_table(tmp_path):
    base = (load_protocol("protocols/tmd.toml").text)
    assert load_protocol("protocols/tmd.toml").variability is None  # shipped: no scatter
    f = tmp_path / "p.toml"
    f.write_text(base + '\n[variability]\npreset = "default"\nhold_spread_s = 0.5\n')
    v = load_protocol(f).variability
    assert v.hold_spread_s == 0.5 and v.mu_drift == DEFAULT.mu_drift
    f.write_text(base + "\n[variability]\nf_pt_drift = -0.1\n")
    with pytest.raises(ProtocolError, match=r"'variability\.f_pt_drift': -0\.1 is below"):
        load_protocol(f)
    f.write_text(base.replace("displacement_m = 0.03", "displacement_m = 0.006")
                 + "\n[variability]\nrelease_displacement_sd_m = 0.002\n")
    with pytest.raises(ProtocolError, match=r"\[variability\]: .*too large"):
        load_protocol(f)


# -- the bench does what the truth says --------------------------------------------------------


def record(tmp_path, truth, model=Model.TMD, decay_s=30.0, name="run.h5"):
    channels = CHANNELS if model.has_damper else CHANNELS.without("z2")
    bench = SimulatedBench(model, P, truth=truth, speed=AS_FAST_AS_POSSIBLE, block_size=1000,
                           seed=3, decay_s=decay_s + 60)
    path = tmp_path / name

    def writer(device):
        return RecordingWriter.create(path, channels, RunMetadata("test", device, model, P))

    result = Acquisition(bench, channels, writer,
                         AcquisitionSettings(max_duration_s=decay_s)).run()
    assert result.status.value == "complete"
    return path, result


STRONG = BenchVariability(release_displacement_sd_m=0.001, hold_spread_s=1.0, mu_drift=0.2,
                          f_pt_drift=0.05, laser_drift_sd_m_per_s=5e-7,
                          load_cell_drift_sd_n_per_s=5e-4, name="strong")
"""Large scatter, so that each effect stands far above the noise of its measurement."""


def test_the_recorded_truth_is_what_the_bench_did(tmp_path):
    truth = STRONG.draw(P, 0.03, 2.0, seed=4, repetition=2)
    path, _ = record(tmp_path, truth)
    assert validate_recording(path).ok
    with open_recording(path) as rec:
        recorded = rec.bench_truth
        t0 = rec.release_index
        z1 = rec.signal("z1")
        z2 = rec.signal("z2")
        raw = {n: rec.signal(n, zeroed=False) for n in rec.channel_names}
        rate = rec.rate_hz
    assert recorded.values() == {**truth.values(), **{k: recorded.values()[k] for k in (
        "release_index", "release_z1_m", "release_z2_m")}}
    assert recorded.variability == STRONG and recorded.variability.name == "strong"
    # the engine finds the release where the bench let go, within one sample
    assert abs(t0 - recorded.release_index) <= 1
    # the operator rested 3 s (the at-rest window and the zero), displaced in 1 s and held for
    # the drawn time
    assert recorded.release_index == math.ceil((4.0 + truth.hold_s) * rate)
    # the measured release displacement is the true one within the lasers' noise and resolution
    # (and the fall of one sample at the release: |a| dt^2 / 2 < 0.02 mm at 30 mm)
    noise, res = Sensors().laser_noise_m, CHANNELS["z1"].resolution
    fall = 0.5 * 9.0 * (1 / rate) ** 2
    assert abs(z1[recorded.release_index] - recorded.release_z1_m) < 5 * noise + res
    assert abs(z1[t0] - recorded.release_z1_m) < 5 * noise + res + fall
    # it is the operator's aim plus at most the hand's tremor (20 um)
    assert abs(recorded.release_z1_m - truth.release_displacement_m) < 3e-5
    assert recorded.release_z2_m == recorded.release_z1_m
    # at rest before the displacement the lower load cells read two segments at the drawn f_pt
    rest = slice(0, int(0.5 * rate))
    for name in ("tension_3", "tension_4"):
        assert np.mean(raw[name][rest]) == pytest.approx(2 * truth.f_pt, abs=0.003)
    assert abs(truth.f_pt - P.f_pt) > 0.05  # the check above would fail with the nominal f_pt
    assert z2.size == z1.size


def test_the_drawn_parameters_reproduce_the_recorded_decay(tmp_path):
    """Simulating the drawn mu and f_pt from the true release matches the recording to the
    lasers' noise; the nominal parameters do not. The residual's slope is the laser's drift,
    the load cells' residual slope their drift."""
    truth = STRONG.draw(P, 0.03, 2.0, seed=8, repetition=3)
    assert abs(truth.mu / P.mu - 1) > 0.1
    path, _ = record(tmp_path, truth, decay_s=30.0)
    with open_recording(path) as rec:
        r = rec.bench_truth.release_index
        rate = rec.rate_hz
        z1 = rec.signal("z1")[r:]
        t = (r + np.arange(z1.size)) / rate  # time since the start of the acquisition
        cells = {n: rec.signal(n, zeroed=False)[r:] for n in ("tension_1", "tension_3")}
        z0 = rec.bench_truth.release_z1_m
    drawn = simulate(Model.TMD, truth.apply(P), z1_0=z0, z2_0=z0, duration=t.size / rate,
                     rate=rate)
    nominal = simulate(Model.TMD, P, z1_0=z0, z2_0=z0, duration=t.size / rate, rate=rate)
    n = min(z1.size, drawn.z1.size)
    residual = z1[:n] - drawn.z1[:n]
    slope, intercept = np.polyfit(t[:n], residual, 1)
    noise = Sensors().laser_noise_m
    # zeroed at rest near t = 2.25 s: the laser's drift since then is in the data
    assert abs(truth.laser_drift_m_per_s[0]) > 0.3 * STRONG.laser_drift_sd_m_per_s
    assert slope == pytest.approx(truth.laser_drift_m_per_s[0],
                                  abs=0.02 * STRONG.laser_drift_sd_m_per_s)
    detrended = residual - (slope * t[:n] + intercept)
    assert np.sqrt(np.mean(detrended**2)) < 1.5 * noise
    assert np.sqrt(np.mean((z1[:n] - nominal.z1[:n]) ** 2)) > 20 * noise
    p = truth.apply(P)
    tensions = cables.corner_tensions(drawn.z1[:n], drawn.v1[:n], p.k_c, p.b_c, p.T_w, p.l_o,
                                      p.f_pt)
    for corner, name in ((0, "tension_1"), (2, "tension_3")):
        cell = cells[name][:n] - tensions[corner]
        cell_slope, cell_intercept = np.polyfit(t[:n], cell, 1)
        assert abs(truth.load_cell_drift_n_per_s[corner]) > 0.3 * STRONG.load_cell_drift_sd_n_per_s
        assert cell_slope == pytest.approx(truth.load_cell_drift_n_per_s[corner],
                                           abs=0.1 * STRONG.load_cell_drift_sd_n_per_s)
        assert abs(cell_intercept) < 0.01  # the drift starts at 0 with the acquisition


def test_without_variability_nothing_changes(tmp_path):
    path, _ = record(tmp_path, None, model=Model.FREE, decay_s=12.0)
    with open_recording(path) as rec:
        assert rec.bench_truth is None
    assert validate_recording(path).ok


def test_a_damaged_truth_block_is_reported(tmp_path):
    truth = DEFAULT.draw(P, 0.03, 2.0, seed=1, repetition=1)
    path, _ = record(tmp_path, truth, model=Model.FREE, decay_s=12.0)
    with open_recording(path) as rec:
        assert math.isnan(rec.bench_truth.release_z2_m)  # no damper: no z2 at the release
    with h5py.File(path, "r+") as f:
        del f["entry/bench_truth/mu"]
    verdict = validate_recording(path)
    assert not verdict.ok and "damaged bench_truth block" in verdict.verdict


# -- identification against the truth ---------------------------------------------------------


def test_identification_of_each_repetition_finds_its_drawn_truth(tmp_path):
    """Three TMD repetitions with the default variability. Fitted alone, with each run's f_pt
    from its own load cells, every repetition's mu lies within 4 standard errors of the mu the
    bench drew for it, and k_c, b_c, b_a (which do not scatter) within 4 of Table 1; the load
    cells' f_pt is the drawn one within 5 mN. The joint fit's single mu cannot represent the
    drift; the scatter between the separate fits can, and the mean drawn mu lies within 3
    standard errors of that mean."""
    paths, truths = [], []
    for k in (1, 2, 3):
        truth = DEFAULT.draw(P, 0.03, 2.0, seed=1, repetition=k)
        path, _ = record(tmp_path, truth, decay_s=90.0, name=f"tmd_rep{k}.h5")
        paths.append(path)
        truths.append(truth)
    assert np.ptp([t.mu for t in truths]) > 0.004  # the drift is far above any stderr below
    done = subprocess.run(
        [sys.executable, "-m", "app.cli", "identify", *map(str, paths), "--fit", "k_c,b_c,mu,b_a",
         "--f-pt-from-load-cells", "--per-run", "--json"],
        capture_output=True, text=True, check=False, timeout=600,
        cwd=Path(__file__).parent.parent)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert out["bench_truth"]["tmd_rep2"]["mu"] == truths[1].mu
    for truth, one in zip(truths, out["per_run"], strict=True):
        fitted = one["parameters"]
        assert out["f_pt_by_run"][one["name"]] == pytest.approx(truth.f_pt, abs=0.005)
        assert abs(fitted["mu"]["value"] - truth.mu) < 4 * fitted["mu"]["stderr"]
        for name in ("k_c", "b_c", "b_a"):
            assert abs(fitted[name]["value"] - getattr(P, name)) < 4 * fitted[name]["stderr"]
        assert one["rms_residual_m"] < 1.5 * Sensors().laser_noise_m
    between = out["between_runs"]["mu"]
    mean_truth = np.mean([t.mu for t in truths])
    assert abs(between["mean"] - mean_truth) < 3 * between["sem"]
    assert between["sd"] == pytest.approx(np.std([t.mu for t in truths], ddof=1), rel=0.05)


# -- the command line ---------------------------------------------------------------------------


def cli(*argv, timeout=300):
    return subprocess.run([sys.executable, "-m", "app.cli", *argv], capture_output=True,
                          text=True, timeout=timeout, check=False,
                          cwd=Path(__file__).parent.parent)


def test_run_with_variability_scatters_and_reports_the_spread(tmp_path):
    plain = cli("run", "protocols/tmd.toml", "--simulated-hardware", "--json",
                "--out", str(tmp_path / "plain"))
    varied = cli("run", "protocols/tmd.toml", "--simulated-hardware", "--json",
                 "--bench-variability", "default", "--out", str(tmp_path / "varied"))
    assert plain.returncode in (0, 1) and varied.returncode in (0, 1), varied.stderr
    before = json.loads(plain.stdout)["protocols"][0]
    after = json.loads(varied.stdout)["protocols"][0]
    assert before["bench_variability"] == "none" and after["bench_variability"] == "default"
    assert before["settling_spread"]["range_s"] < 0.5  # the nominal bench repeats itself
    spread = after["settling_spread"]
    times = [r["settling_time_s"] for r in after["repetitions"]]
    assert spread["n"] == 3 and spread["min_s"] == min(times) and spread["max_s"] == max(times)
    assert spread["std_s"] == pytest.approx(np.std(times, ddof=1))
    assert spread["range_s"] > 2.0
    for k, rep in enumerate(after["repetitions"], start=1):
        truth = rep["bench_truth"]
        assert truth["repetition"] == k and truth["seed"] == 1
        assert truth["mu"] == DEFAULT.draw(P.replace(m_a=0.067, k_a=12.0, b_a=0.4, mu=0.1),
                                           0.03, 2.0, seed=1, repetition=k).mu
        assert rep["bench_truth"]["release_z1_m"] == pytest.approx(
            rep["release_displacement_m"], abs=2e-5)
    report = (tmp_path / "varied" / "report.md").read_text()
    assert "| Tests: mean ± std |" in report and "What the simulated bench did" in report


def test_run_and_record_refuse_bad_variability(tmp_path):
    bad = tmp_path / "v.toml"
    bad.write_text("mu_drift = 2\n")
    for argv in (["run", "protocols/tmd.toml", "--simulated-hardware", "--out",
                  str(tmp_path / "o")],
                 ["record", "--simulated-hardware", "--out", str(tmp_path / "r.h5")]):
        done = cli(*argv, "--bench-variability", str(bad))
        assert done.returncode == 2 and done.stderr.count("\n") == 1
        assert "'mu_drift': 2 is above the maximum 0.5" in done.stderr
    done = cli("run", "protocols/tmd.toml", "--backend", "ni", "--bench-variability", "default",
               "--out", str(tmp_path / "o"))
    assert done.returncode == 2 and "simulated bench only" in done.stderr
    assert not (tmp_path / "o").exists() and not (tmp_path / "r.h5").exists()


def test_record_draws_the_repetition_it_is_told_and_records_its_seed(tmp_path):
    done = cli("record", "--simulated-hardware", "--model", "free", "--speed", "max",
               "--duration", "15", "--bench-variability", "default", "--seed", "3",
               "--repetition", "2", "--json", "--out", str(tmp_path / "a.h5"))
    assert done.returncode == 0, done.stderr
    truth = json.loads(done.stdout)["bench_truth"]
    expected = DEFAULT.draw(P, 0.03, 2.0, seed=3, repetition=2)
    assert (truth["seed"], truth["repetition"], truth["mu"]) == (3, 2, expected.mu)
    assert truth["release_z2_m"] is None  # no damper
    unseeded = cli("record", "--simulated-hardware", "--model", "free", "--speed", "max",
                   "--duration", "15", "--bench-variability", "default", "--json",
                   "--out", str(tmp_path / "b.h5"))
    drawn = json.loads(unseeded.stdout)["bench_truth"]
    again = DEFAULT.draw(P, 0.03, 2.0, seed=drawn["seed"], repetition=1)
    assert drawn["f_pt"] == again.f_pt  # the recorded seed reproduces the run's draw
    assert validate_recording(tmp_path / "b.h5").ok
