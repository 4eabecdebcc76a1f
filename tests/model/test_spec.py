"""Scenario specs: resolution (grids, classes, seeds) and bad specs (one clear error line naming the key)."""

from __future__ import annotations

import numpy as np
import pytest
from compander_model.spec import SpecError, check_all, load_spec, parse_spec

from compander_model import load_parameters

GOOD = """
[dataset]
runs = 12
master_seed = 5
duration_s = 1.0
fs_hz = 5120

[run]
speed_hz = { grid = [20.0, 25.0, 29.0] }

[[classes]]
name = "healthy"

[[classes]]
name = "imb"
faults = [{ kind = "imbalance", target = { choice = ["pinion1", "pinion2"] }, severity = { uniform = [1e-5, 2e-5] } }]
"""


@pytest.fixture(scope="module")
def params():
    return load_parameters()


def test_classes_and_grid_cycle(params):
    spec = parse_spec(GOOD)
    runs = check_all(spec, params)
    assert [c for c, _ in runs] == ["healthy", "imb"] * 6
    assert [sc.speed_hz for _, sc in runs] == [20.0, 20.0, 25.0, 25.0, 29.0, 29.0] * 2
    assert all(not sc.faults for c, sc in runs if c == "healthy")
    imb = [sc.faults[0] for c, sc in runs if c == "imb"]
    assert all(1e-5 <= f.spec.params["amount_kg_m"] <= 2e-5 and f.start_index == 0 for f in imb)


def test_one_run_regenerates_alone(params):
    """Run i depends only on (master seed, i): resolving it alone or in the set gives the same scenario."""
    spec = parse_spec(GOOD)
    runs = check_all(spec, params)
    assert spec.scenario(7, params) == runs[7]
    seeds = [sc.seed for _, sc in runs]
    assert len(set(seeds)) == len(seeds)
    other = parse_spec(GOOD.replace("master_seed = 5", "master_seed = 6"))
    assert other.scenario(7, params)[1].seed != runs[7][1].seed


def test_shipped_example_specs_resolve(params):
    from pathlib import Path

    folder = Path(__file__).resolve().parents[2] / "specs"
    paper = load_spec(folder / "paper_cases.toml")
    cases = check_all(paper, params)
    assert [c for c, _ in cases] == [
        "healthy",
        "case1_bull_gear_imbalance",
        "case2_pinion1_imbalance",
        "case3_pinion2_imbalance",
        "tooth_width_bull_gear_80",
    ]
    assert cases[3][1].faults[0].spec.params == {"amount_kg_m": 2.63e-5}
    balanced = load_spec(folder / "balanced_classification.toml")
    runs = check_all(balanced, params)
    counts = np.unique([c for c, _ in runs], return_counts=True)[1]
    assert len(counts) == 6 and set(counts) == {balanced.runs // 6}


BAD = {
    "not toml": ("[dataset\nruns = 1", "not valid TOML"),
    "unknown section": ("[datasets]\nruns = 1", "unknown key 'datasets'"),
    "unknown dataset key": ("[dataset]\nrun = 3", "dataset: unknown key 'run'; allowed: runs"),
    "runs zero": ("[dataset]\nruns = 0", "dataset.runs: 0 is out of range; allowed [1, 10000000]"),
    "runs float": ("[dataset]\nruns = 2.5", "dataset.runs: must be an integer"),
    "runs bool": ("[dataset]\nruns = true", "dataset.runs: must be an integer"),
    "negative seed": ("[dataset]\nmaster_seed = -1", "dataset.master_seed: -1 is out of range"),
    "nan duration": ("[dataset]\nduration_s = nan", "dataset.duration_s: must be a finite number"),
    "inf fs": ("[dataset]\nfs_hz = inf", "dataset.fs_hz: must be a finite number"),
    "zero duration": ("[dataset]\nduration_s = 0", "dataset.duration_s: 0 is out of range; allowed (0,"),
    "denormal duration": ("[dataset]\nduration_s = 1e-300", "gives no sample"),
    "huge fs": ("[dataset]\nfs_hz = 1e308", "dataset.fs_hz: 1e+308 is out of range"),
    "bad dtype": ('[dataset]\ndtype = "float16"', "dataset.dtype: 'float16' is not allowed; allowed: float32, float64"),
    "string number": ('[run]\nspeed_hz = "fast"', "run.speed_hz: must be a number"),
    "speed above max": ("[run]\nspeed_hz = 99.0", "run.speed_hz: run 0: 99 Hz is out of range"),
    "bad start": ('[run]\nstart = "sideways"', "run.start: 'sideways' is not allowed; allowed: steady, rest"),
    "bad distribution": ("[run]\nspeed_hz = { gauss = [1, 2] }", "run.speed_hz: unknown distribution 'gauss'"),
    "uniform reversed": ("[run]\nspeed_hz = { uniform = [30, 20] }", "run.speed_hz.uniform: needs lo < hi"),
    "uniform three": ("[run]\nspeed_hz = { uniform = [1, 2, 3] }", "run.speed_hz.uniform: must be [lo, hi]"),
    "empty grid": ("[run]\nspeed_hz = { grid = [] }", "run.speed_hz.grid: must be a non-empty list"),
    "loguniform zero": ("[noise]\nprobe_white_m = { loguniform = [0, 1e-6] }", "needs lo > 0"),
    "negative noise": ("[noise]\nprobe_white_m = -1e-7", "noise.probe_white_m: -1e-07 is out of range"),
    "unstable AR": ("[noise]\nar_coefficients = [1.0, 0.1]", "noise.ar_coefficients: ar_coefficients=(1.0, 0.1)"),
    "unknown noise key": ("[noise]\nprobe_m = 1e-7", "noise: unknown key 'probe_m'"),
    "fault without kind": ('[[faults]]\ntarget = "pinion2"', "faults[0]: 'kind' is required; allowed: imbalance"),
    "unknown kind": ('[[faults]]\nkind = "crack"\ntarget = "pinion2"', "faults[0].kind: 'crack' is not allowed"),
    "unknown target": (
        '[[faults]]\nkind = "imbalance"\ntarget = "pinion9"\nseverity = 1e-5',
        "faults[0].target: 'pinion9' is not allowed; allowed: bull_gear, pinion1, pinion2",
    ),
    "unknown fault param": (
        '[[faults]]\nkind = "imbalance"\ntarget = "pinion2"\nseverity = 1e-5\nparams = { spin = 1 }',
        "faults[0].params: unknown key 'spin'; allowed: amount_kg_m, phase_rad",
    ),
    "severity out of range": (
        '[[faults]]\nkind = "tooth_width"\ntarget = "pinion2"\nseverity = 120',
        "faults[0]: run 0: tooth_width of the pinion2 = 120 % is out of range; allowed (0, 100]",
    ),
    "severity missing": (
        '[[faults]]\nkind = "imbalance"\ntarget = "pinion2"',
        "imbalance.amount_kg_m (kg m) is required",
    ),
    "onset after end": (
        '[[faults]]\nkind = "imbalance"\ntarget = "pinion2"\nseverity = 1e-5\nonset_s = 5',
        "faults[0].onset_s: 5 is out of range; allowed [0, 1]",
    ),
    "clear before onset": (
        '[[faults]]\nkind = "imbalance"\ntarget = "pinion2"\nseverity = 1e-5\nonset_s = 0.5\nclear_s = 0.2',
        "faults[0].clear_s: run 0: 0.2 s must come after onset_s 0.5 s",
    ),
    "probability above 1": (
        '[[faults]]\nkind = "imbalance"\ntarget = "pinion2"\nseverity = 1e-5\nprobability = 2',
        "faults[0].probability: 2 is out of range; allowed [0, 1]",
    ),
    "faults not array": ('faults = "imbalance"', "faults: must be an array of tables"),
    "duplicate class": ('[[classes]]\nname = "a"\n[[classes]]\nname = "a"', "classes: class name 'a' is used twice"),
    "setpoint without speed": ("[[setpoint_changes]]\nat_s = 0.5", "setpoint_changes[0]: 'speed_hz' is required"),
    "NUL in params path": ('[dataset]\nparams = "a\\u0000b"', "dataset.params: must not contain a NUL byte"),
    "unknown run key": ("[run]\nresidual = 0.1", "run: unknown key 'residual'; allowed: speed_hz, start"),
    "process excitation negative": (
        "[noise]\nprocess_excitation = -1",
        "noise.process_excitation: -1 is out of range; allowed [0, 1e+06]",
    ),
    "process excitation huge": (
        "[noise]\nprocess_excitation = 1e308",
        "noise.process_excitation: 1e+308 is out of range; allowed [0, 1e+06]",
    ),
    "process excitation nan": ("[noise]\nprocess_excitation = nan", "noise.process_excitation: must be a finite"),
    "process excitation string": ('[noise]\nprocess_excitation = "on"', "noise.process_excitation: must be a number"),
    "process excitation drawn out of range": (
        "[noise]\nprocess_excitation = { normal = [1e6, 1e5] }",
        "noise.process_excitation: run 0: ",
    ),
    "residual imbalance above 10": (
        "[run]\nresidual_imbalance = 11",
        "run.residual_imbalance: 11 is out of range; allowed [0, 10]",
    ),
    "residual imbalance bool": ("[run]\nresidual_imbalance = true", "run.residual_imbalance: must be a number"),
    "accel noise negative": ("[noise]\naccel_white_m_s2 = -1", "noise.accel_white_m_s2: -1 is out of range"),
    "huge string for a number": ('[noise]\nprocess_excitation = "' + "9" * 100_000 + '"', "characters)"),
    "NUL string for a number": ('[noise]\nprocess_excitation = "1\\u0000"', "noise.process_excitation: must be"),
    "integer process excitation is fine, 1e-300 too, but not a table": (
        "[noise]\nprocess_excitation = { grid = [2, 1e-300, {a = 1}] }",
        "noise.process_excitation.grid[2]: must be a number",
    ),
    "huge string": ('[run]\nstart = "' + "x" * 100_000 + '"', "run.start: 'xxxx"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_spec_one_clear_line(case):
    text, needle = BAD[case]
    with pytest.raises(SpecError) as info:
        check_all(parse_spec(text), load_parameters())
    message = str(info.value)
    assert "\n" not in message.strip(), message
    assert len(message) < 400, message[:400]
    assert needle in message, message


def test_bad_spec_cli_one_line_exit_2(tmp_path, capsys):
    from compander_model.cli import main

    spec = tmp_path / "bad.toml"
    spec.write_text('[[faults]]\nkind = "imbalance"\ntarget = "pinion9"\nseverity = 1e-5\n')
    assert main(["dataset", str(spec), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("compander-model: error: ") and "pinion9" in err[0]
    assert str(spec) in err[0] and not (tmp_path / "out").exists()
    assert main(["dataset", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "out")]) == 2
    assert "cannot read" in capsys.readouterr().err


NOISE_SWITCHES = """
[dataset]
runs = 9
duration_s = 0.01
fs_hz = 5120

[run]
residual_imbalance = { grid = [0.0, 0.5, 2.0] }

[noise]
process_excitation = { grid = [0.0, 1.0, 30.0] }
accel_white_m_s2 = 0.02
"""


def test_noise_switches_reach_the_simulator(params):
    """process_excitation, residual_imbalance and the accelerometer noise go from the spec into the run."""
    from compander_model.residual import api617_tolerance_kg_m
    from compander_model.scenario import make_simulator

    spec = parse_spec(NOISE_SWITCHES)
    runs = [sc for _, sc in check_all(spec, params)][::4]  # the grids' diagonal: runs 0, 4, 8
    assert [sc.residual_imbalance for sc in runs] == [0.0, 0.5, 2.0]
    assert [sc.process_excitation for sc in runs] == [0.0, 1.0, 30.0]
    assert all(sc.noise.accel_white_m_s2 == 0.02 for sc in runs)
    sims = [make_simulator(sc, params) for sc in runs]
    assert sims[0]._process is None  # 0 switches the process noise off
    assert sims[1]._process_scale == 1.0 and sims[2]._process_scale == 30.0
    for sim, fraction in zip(sims, (0.0, 0.5, 2.0), strict=True):
        amounts = [u for items in sim._residual.values() for u, _, _ in items]
        expect = [] if fraction == 0.0 else [fraction * api617_tolerance_kg_m(params, s) for s in sim._residual]
        assert amounts == pytest.approx(expect, rel=1e-15)
    # the defaults: the parameter file's levels
    default = check_all(parse_spec("[dataset]\nruns = 1\nduration_s = 0.01"), params)[0][1]
    assert default.process_excitation is None and default.residual_imbalance is None
    assert make_simulator(default, params)._process_scale == 1.0
