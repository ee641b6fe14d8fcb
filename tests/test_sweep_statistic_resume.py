"""A sweep under uncertainty (``--over ... --statistic``) keeps what was computed as a plain
sweep does: a real Ctrl-C writes the points whose distribution is complete, and ``--resume``
finishes the file into the uninterrupted sweep, array for array."""

import signal

import numpy as np

from app.cli.main import main
from app.sweep_file import read_sweep
from tests.test_sweep_exits import finish, last_lines, points_at_least, read_until, sweep

STUDY = ["tmd", "--grid", "k_a=4:30:12", "--grid", "m_a=0.02:0.1:4", "--over",
         "z0=0.028:0.032:3", "--statistic", "p90", "--band", "0.3", "--duration", "60"]
"""48 points of four releases each."""


def test_an_interrupted_statistic_sweep_resumes_to_the_uninterrupted_result(tmp_path):
    out = tmp_path / "cut.h5"
    proc = sweep(*STUDY, "--workers", "2", "--points-per-task", "1", "--progress",
                 "--out", str(out))
    read_until(proc, points_at_least(3))
    proc.send_signal(signal.SIGINT)
    err = finish(proc)
    assert proc.returncode == 130, err
    assert last_lines(err)[-1].startswith("cdpr-bench sweep: interrupted after "), err
    assert f"complete it with: cdpr-bench sweep --resume {out}" in last_lines(err)[-1]
    partial, _ = read_sweep(out)
    done = partial.spec.size - partial.pending.size
    assert 3 <= done < partial.spec.size
    computed = partial.nominal.status.ravel() != 0
    assert np.isfinite(partial.statistics["p90"].ravel()[computed]).all()  # whole points

    assert main(["sweep", "--resume", str(out), "--workers", "1"]) == 0
    whole = tmp_path / "whole.h5"
    assert main(["sweep", *STUDY, "--workers", "1", "--out", str(whole)]) == 0
    resumed, alone = read_sweep(out)[0], read_sweep(whole)[0]
    assert resumed.complete and resumed.uncertainty == alone.uncertainty
    for name in ("status", "settling_time_s", "switches", "damper_share"):
        np.testing.assert_array_equal(getattr(resumed.nominal, name),
                                      getattr(alone.nominal, name))
    for name, values in alone.statistics.items():
        np.testing.assert_array_equal(resumed.statistics[name], values)
    np.testing.assert_array_equal(resumed.not_settled, alone.not_settled)
    np.testing.assert_array_equal(resumed.worst["z0"], alone.worst["z0"])
