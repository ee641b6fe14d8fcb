"""``--seed`` of the Latin-hypercube draws (``--draws N``) of ``simulate`` and ``sweep``: the
draws are the seed's (default 0), kept in ``--json`` and in the sweep file; refused without a
distribution to seed."""

import json

import pytest

from analysis.settling_distribution import UncertainRange, Uncertainty
from app.cli.main import main
from app.sweep_file import read_sweep

RANGES = (UncertainRange("z0", 0.027, 0.033), UncertainRange("mu", 0.09, 0.11))
DRAWN = ["--over", "z0=0.027:0.033", "--over", "mu=0.09:0.11", "--draws", "4", "--band", "0.3"]


def worst_z0(capsys, argv: list[str]) -> tuple[float, int]:
    assert main(["simulate", "tmd", *DRAWN, "--stop-when-settled", "--json", *argv]) == 0
    data = json.loads(capsys.readouterr().out)
    return data["distribution"]["worst"]["z0"], data["seed"]


def test_simulate_draws_the_samples_of_its_seed(capsys):
    zeroes = {s["z0"] for s in Uncertainty(RANGES, draws=4, seed=0).samples()}
    fives = {s["z0"] for s in Uncertainty(RANGES, draws=4, seed=5).samples()}
    worst, seed = worst_z0(capsys, [])
    assert seed == 0 and worst in zeroes
    worst, seed = worst_z0(capsys, ["--seed", "5"])
    assert seed == 5 and worst in fives and worst not in zeroes


def test_a_statistic_sweep_keeps_its_seed_in_its_file(tmp_path, capsys):
    out = tmp_path / "seeded.h5"
    assert main(["sweep", "tmd", "--grid", "k_a=8:12:2", *DRAWN, "--duration", "60",
                 "--seed", "9", "--out", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["seed"] == 9
    assert read_sweep(out)[0].uncertainty == Uncertainty(RANGES, draws=4, seed=9)


@pytest.mark.parametrize("argv", [["simulate", "tmd"], ["sweep", "tmd", "--grid", "k_a=8:12:2"]])
def test_a_seed_without_a_distribution_is_refused(argv, capsys):
    assert main([*argv, "--seed", "3"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--seed: seeds the samples of a distribution" in err[0], err
