"""identify under extreme --fix values and its budget (issue 18): every fitted parameter stays
in its range, every fit ends within its budget of model evaluations, in one line, never a
traceback; Ctrl-C and SIGTERM during a fit end it cleanly."""

import dataclasses
import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from analysis import Model, Parameters, simulate
from analysis.identification import DecayRecord, FitFailedError, identify, lower_bound
from analysis.identification_budget import MAX_EVALUATIONS
from app.cli.main import main

ROOT = Path(__file__).resolve().parent.parent
TMD = ROOT / "fixtures" / "recordings" / "tmd.h5"  # 3 s of decay: two one-second windows
BUDGET = 80  # evaluations: a fit of this fixture from Table 1 takes 60 to 66
STEP_CAP = 2_000_000  # integration steps, instead of MAX_FIT_STEPS: keeps each case short


@pytest.fixture
def counted(monkeypatch):
    """Counts the model evaluations (calls of the residuals) and the integration steps of
    every fit, independently of identify's own count."""
    from analysis import identification

    seen = {"evaluations": 0, "steps": 0, "first": None}
    fitter, integrate = identification.least_squares, identification.integrator.integrate

    def least_squares(fun, *args, **kwargs):
        def counted_fun(x):  # one refused for the budget raises before integrating
            before = seen["steps"]
            out = fun(x)
            seen["evaluations"] += 1
            if seen["first"] is None:
                seen["first"] = seen["steps"] - before
            return out
        return fitter(counted_fun, *args, **kwargs)

    def integrate_counted(state, mode, c, dt, n_sub, stop, out):
        seen["steps"] += n_sub * out.shape[1]
        return integrate(state, mode, c, dt, n_sub, stop, out)

    monkeypatch.setattr(identification, "least_squares", least_squares)
    monkeypatch.setattr(identification.integrator, "integrate", integrate_counted)
    monkeypatch.setattr(identification, "MAX_FIT_STEPS", STEP_CAP)
    return seen


def outcome(capsys, argv):
    """identify's exit code and its outcome: the JSON report, or the one line of a refusal or
    a failed fit (notes aside)."""
    code = main(["identify", str(TMD), *argv, "--json"])
    out, err = capsys.readouterr()
    lines = [line for line in err.strip().splitlines() if not line.startswith("note:")]
    assert "Traceback" not in err
    if code == 0:
        return code, json.loads(out)
    assert code in (1, 2) and out == "" and len(lines) == 1, (code, out, err)
    assert lines[0].startswith("cdpr-bench identify: ")
    return code, lines[0]


NOMINAL = Parameters()


@pytest.mark.parametrize("name", Parameters.names())
def test_every_parameter_fixed_at_extreme_values_ends_within_the_budget(name, counted, capsys):
    """0, 1e-6 and 1e6 times Table 1 for each parameter (m_e ... g): refused (exit 2: out of
    range, or too costly before fitting), a report (exit 0), or a failed fit (exit 1: over
    its budget, or a parameter on its bound), each within BUDGET evaluations of at most
    BUDGET times the first's steps and STEP_CAP in all."""
    for factor in (0.0, 1e-6, 1e6):
        value = f"{factor * getattr(NOMINAL, name):g}"
        counted.update(evaluations=0, steps=0, first=None)
        code, said = outcome(capsys, ["--fix", f"{name}={value}",
                                      "--max-evaluations", str(BUDGET)])
        case = f"{name}={value}: exit {code}, {said}"
        assert counted["evaluations"] <= BUDGET, case
        assert counted["steps"] <= min(STEP_CAP, BUDGET * (counted["first"] or 0)), case
        if code == 0:
            fitted = said["parameters"]
            assert all(v["value"] >= 0 for v in fitted.values()), case
            assert fitted["k_c"]["value"] > 0 if "k_c" in fitted else True, case
        elif code == 1:
            assert "stopped after" in said or "to the bound of the range" in said, case
            assert f"set by --fix: {name}={value}; nothing written" in said, case
        if factor == 0.0 and name in ("m_e", "k_c", "l_o", "m_a", "k_a", "R_e", "g"):
            assert code == 2 and "out of range" in said, case


@pytest.mark.parametrize(("fix", "words"), [
    ("m_a=1e6", "the joint fit stopped after"),  # was a ParameterError traceback: k_c = 0.0
    ("mu=5", "the joint fit drove b_a to the bound of the range"),  # ran until killed
])
def test_the_reviewed_cases_end_in_one_line_within_the_default_budget(fix, words, counted,
                                                                       capsys, monkeypatch):
    from analysis import identification

    monkeypatch.setattr(identification, "MAX_FIT_STEPS", 1_000_000_000)
    code, said = outcome(capsys, ["--fix", fix])
    assert code == 1 and words in said and f"set by --fix: {fix}; nothing written" in said
    assert counted["evaluations"] <= MAX_EVALUATIONS


def record(duration=2.0, **changes):
    run = simulate(Model.TMD, NOMINAL.replace(**changes), duration=duration)
    return DecayRecord(Model.TMD, NOMINAL, run.t, run.z1, run.z2, "tmd")


def test_the_fit_stops_at_its_budget_of_evaluations(counted):
    """Started from b_a = 50 (17 sub-steps a sample) towards the truth's 0.4 (one): the steps
    of 40 evaluations at the start would allow more there; the count stops it at 40."""
    records = [dataclasses.replace(record(k_c=21_000.0), parameters=NOMINAL.replace(b_a=50.0))]
    counted.update(steps=0)  # the simulation of the record aside
    with pytest.raises(FitFailedError, match="stopped after 40 model evaluations") as err:
        identify(records, ("k_c", "b_c", "mu", "b_a"), max_evaluations=40)
    assert err.value.evaluations == 40 == counted["evaluations"]
    assert err.value.steps == counted["steps"]


def test_the_fit_stops_before_the_steps_of_its_budget(counted, monkeypatch):
    from analysis import identification

    monkeypatch.setattr(identification, "MAX_FIT_STEPS", 30_000)
    records = [record(k_c=21_000.0)]
    counted.update(steps=0)  # the simulation of the record aside
    with pytest.raises(FitFailedError, match=r"beyond the budget \(2000 evaluations or 3e\+04"):
        identify(records, ("k_c", "b_c", "mu", "b_a"))
    assert counted["steps"] <= 30_000


def test_too_small_a_budget_is_refused_before_fitting(counted, capsys):
    code, said = outcome(capsys, ["--max-evaluations", "5"])
    assert code == 2 and "a budget of 5 model evaluations is below the least" in said
    code, said = outcome(capsys, ["--max-evaluations", "0"])
    assert code == 2 and "--max-evaluations 0: must be at least 1" in said
    assert counted["evaluations"] == 0


def test_the_bounds_are_the_parameters_ranges():
    assert lower_bound("mu", 0.1) == 0.0 and lower_bound("b_c", 90.0) == 0.0
    assert lower_bound("k_c", 25_000.0) == pytest.approx(0.025)


def test_ctrl_c_during_a_fit_ends_it_in_one_line():
    """m_a = 1e-6 makes each evaluation about 8e6 integration steps: the fit runs for minutes.
    Ctrl-C, sent once the fit begins (its note is printed just before), ends it: exit 130,
    one line, nothing written."""
    with subprocess.Popen([sys.executable, "-m", "app.cli", "identify", str(TMD), "--fix",
                           "m_a=1e-6"], cwd=ROOT, stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True) as fit:
        assert fit.stderr.readline().startswith("note: not fitting C_em")
        fit.send_signal(signal.SIGINT)
        out, err = fit.communicate(timeout=120)
    assert fit.returncode == 130 and out == ""
    assert err.strip().splitlines() == ["cdpr-bench identify: interrupted"]


def test_sigterm_during_a_fit_ends_it_as_ctrl_c_does(counted, capsys, monkeypatch):
    """SIGTERM (as a job scheduler stops a job) in the middle of the fit: the same line and
    exit 130 as Ctrl-C, instead of dying at once with 143."""
    from analysis import identification

    fitter = identification.least_squares

    def terminated(fun, *args, **kwargs):
        def fun_then_sigterm(x):
            if counted["evaluations"] == 3:
                signal.raise_signal(signal.SIGTERM)
            return fun(x)
        return fitter(fun_then_sigterm, *args, **kwargs)

    monkeypatch.setattr(identification, "least_squares", terminated)
    previous = signal.signal(signal.SIGTERM, lambda *_: None)  # without identify's: ignored
    try:
        code = main(["identify", str(TMD), "--json"])
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert code == 130
    out, err = capsys.readouterr()
    assert out == "" and err.strip().splitlines()[-1] == "cdpr-bench identify: interrupted"
    assert counted["evaluations"] == 3


@pytest.mark.parametrize(("fix", "code", "said"), [
    ("l_o=1e308", 2, "the cables' elongation is not a number"),  # was an OverflowError
    ("l_o=1e-308", 1, "the model's response is not finite"),  # was lsmr's ValueError
    ("mu=1e308", 1, "the model's response is not finite"),
    ("m_a=1e308", 1, "the model's response is not finite"),
])
def test_a_value_at_the_float_limit_is_one_line(fix, code, said, capsys):
    from app.cli.main import main

    tmd = Path(__file__).resolve().parent.parent / "fixtures" / "recordings" / "tmd.h5"
    assert main(["identify", str(tmd), "--fix", fix]) == code
    err = capsys.readouterr().err
    assert said in err and "Traceback" not in err and "Warning" not in err


@pytest.mark.parametrize(("argv", "said"), [
    (["--fix", "k_c=25000", "--fix", "k_c=26000"], "--fix k_c is given twice"),
    (["--fix", "f_pt=10", "--f-pt-from-load-cells"], "choose one"),
])
def test_two_values_for_one_parameter_are_refused(argv, said, capsys):
    """Both were accepted silently, one value winning."""
    assert main(["identify", str(TMD), *argv]) == 2
    err = capsys.readouterr().err
    assert said in err and err.count("\n") == 1
