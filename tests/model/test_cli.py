"""The ``compander-model`` command line, run as a subprocess (``python -m compander_model``)."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from compander_model.noise import NoiseConfig
from compander_model.params import default_path

from compander_model import PROBE_CHANNELS, SPEED_CHANNELS, Simulator, load_parameters, modal, parse_fault

PACKAGE_ROOT = Path(__file__).resolve().parents[2] / "compander_model"
FS = 25600.0
SHAFTS = ("bull_gear", "pinion1", "pinion2")


def run_cli(*args, timeout=120):
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(PACKAGE_ROOT), env.get("PYTHONPATH")]))
    return subprocess.run(
        [sys.executable, "-m", "compander_model", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
        stdin=subprocess.DEVNULL,
    )


def check_ok(proc):
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    return proc


# ------------------------------------------------------------------------------ simulate


FAULTED_ARGS = ("simulate", "--duration", 0.2, "--seed", 3)
FAULTED_ARGS += ("--fault", "imbalance:pinion2:2.63e-5", "--fault", "tooth_width:bull_gear:80")
FAULTED_ARGS += ("--fault-at", 0, "--fault-at", 0.1, "--fault-until", 0.2, "--fault-until", 0.15)


@pytest.fixture(scope="module")
def faulted_run(tmp_path_factory):
    """0.2 s with a pinion-2 imbalance from 0 s and bull-gear tooth damage from 0.1 s to 0.15 s, no noise."""
    out = tmp_path_factory.mktemp("cli") / "run.npz"
    proc = check_ok(run_cli(*FAULTED_ARGS, "--out", out))
    with np.load(out, allow_pickle=False) as data:
        return proc, {k: data[k] for k in data.files}


def test_simulate_writes_every_channel(faulted_run):
    _, d = faulted_run
    n = 5120
    np.testing.assert_allclose(d["t"], np.arange(n) / FS, rtol=0, atol=1e-15)
    for name in PROBE_CHANNELS + SPEED_CHANNELS + tuple(f"keyphasor_{s}" for s in SHAFTS):
        assert d[name].shape == (n,), name
        assert np.all(np.isfinite(d[name])), name
    meta = json.loads(str(d["meta_json"]))
    assert meta["fs_hz"] == FS and meta["seed"] == 3 and meta["n_samples"] == n
    assert meta["speed_setpoint_hz"] == pytest.approx(29.997)
    assert meta["probe_unit"] == "m" and meta["version"]
    assert Path(meta["params_path"]).name == "compander.toml"


def test_simulate_keyphasor_events(faulted_run):
    _, d = faulted_run
    ratio = {"bull_gear": 1.0, "pinion1": None, "pinion2": 279.972 / 29.997}
    for shaft in SHAFTS:
        idx = d[f"keyphasor_{shaft}_sample_index"]
        frac = d[f"keyphasor_{shaft}_fraction"]
        assert idx.dtype.kind == "i" and idx.shape == frac.shape
        assert np.all((frac >= 0) & (frac < 1))
        times = (idx + frac) / FS
        np.testing.assert_allclose(d[f"keyphasor_{shaft}_time_s"], times)
        speed_hz = (times.size - 1) / (times[-1] - times[0])
        if ratio[shaft] is not None:
            assert speed_hz == pytest.approx(29.997 * ratio[shaft], rel=1e-3)
        # the pulse waveform rises at the event samples
        rises = np.flatnonzero(np.diff(d[f"keyphasor_{shaft}"]) > 0.5) + 1
        assert set(rises) <= set(idx) | set(idx + 1)


def test_simulate_fault_labels(faulted_run):
    _, d = faulted_run
    timeline = json.loads(str(d["fault_timeline"]))
    assert [(e["action"], e["kind"], e["sample_index"]) for e in timeline] == [
        ("inject", "imbalance", 0),
        ("inject", "tooth_width", 2560),
        ("clear", "tooth_width", 3840),
    ]
    assert timeline[2]["time_s"] == pytest.approx(0.15)
    assert timeline[0]["params"]["amount_kg_m"] == pytest.approx(2.63e-5)
    mask = d["fault_active_mask"]
    assert mask.shape == (2, 5120) and mask.dtype == bool
    assert mask[0].all()
    assert not mask[1, :2560].any() and mask[1, 2560:3840].all() and not mask[1, 3840:].any()
    assert list(d["fault_labels"]) == ["imbalance:pinion2:2.63e-05", "tooth_width:bull_gear:80"]
    assert d["fault_any_active"].all()


def test_simulate_matches_in_process_simulator(faulted_run):
    """The CLI's block loop and fault scheduling give what the Simulator API gives."""
    _, d = faulted_run
    sim = Simulator(fs_hz=FS, seed=3, faults=[parse_fault("imbalance:pinion2:2.63e-5")])
    first = sim.advance(2560)
    record = sim.inject(parse_fault("tooth_width:bull_gear:80"))
    second = sim.advance(1280)
    sim.clear(record.id)
    third = sim.advance(1280)
    probes = np.concatenate([first.probes, second.probes, third.probes], axis=1)
    for row, name in enumerate(PROBE_CHANNELS):
        scale = np.ptp(probes[row])
        np.testing.assert_allclose(d[name], probes[row], rtol=0, atol=1e-9 * scale, err_msg=name)


def test_simulate_summary(faulted_run):
    proc, d = faulted_run
    text = proc.stdout.strip()
    assert "\n" not in text
    words = ("0.2 s", "25600 Hz", "bull_gear_1_x", "pinion1_1_x", "pinion2_1_x", "imbalance:pinion2")
    for word in words + ("from 0.1 s to 0.15 s",):
        assert word in text
    from compander_model.analysis import order_amplitude_phase

    amp, _ = order_amplitude_phase(d["pinion2_1_x"], FS, d["keyphasor_pinion2_time_s"])
    assert f"pinion2_1_x {amp * 1e6:.4g} um" in text


@pytest.fixture(scope="module")
def noisy_runs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("noisy")
    common = ("--duration", 0.05, "--noise-probe-m", 1e-7, "--noise-probe-ar-m", 2e-7)
    common += ("--noise-speed-rad-s", 0.01, "--noise-speed-ar-rad-s", 0.02)
    variants = {
        "a": ("--seed", 5),
        "c": ("--seed", 6),
        "volts": ("--seed", 5, "--probe-output", "volts"),
    }
    with ThreadPoolExecutor(max_workers=4) as pool:
        procs = {
            key: pool.submit(run_cli, "simulate", *common, *extra, "--out", folder / f"{key}.npz")
            for key, extra in variants.items()
        }
        procs = {key: check_ok(p.result()) for key, p in procs.items()}
    loaded = {}
    for key in variants:
        with np.load(folder / f"{key}.npz") as data:
            loaded[key] = {k: data[k] for k in data.files}
    return loaded


def test_simulate_seeded_noise_is_reproducible(noisy_runs):
    """Same seed in another process (the Simulator API, one block) gives the same numbers."""
    a, c = noisy_runs["a"], noisy_runs["c"]
    noise = NoiseConfig(probe_white_m=1e-7, probe_ar_m=2e-7, speed_white_rad_s=0.01, speed_ar_rad_s=0.02)
    block = Simulator(fs_hz=FS, seed=5, noise=noise).advance(a["t"].size)
    for row, name in enumerate(PROBE_CHANNELS):
        np.testing.assert_allclose(a[name], block.probes[row], rtol=0, atol=1e-15, err_msg=name)
    for row, name in enumerate(SPEED_CHANNELS):
        np.testing.assert_allclose(a[name], block.speeds[row], rtol=1e-13, err_msg=name)
    # the seeds also draw the residual-imbalance phases and the process excitation: compare the measurement noise only
    clean = {seed: Simulator(fs_hz=FS, seed=seed).advance(a["t"].size).probes[8] for seed in (5, 6)}
    diff = (a["pinion2_1_x"] - clean[5]) - (c["pinion2_1_x"] - clean[6])
    # two independent noise draws: std of the difference = sqrt(2) * total noise std
    assert np.std(diff) == pytest.approx(np.sqrt(2 * (1e-7**2 + 2e-7**2)), rel=0.15)
    assert json.loads(str(a["meta_json"]))["noise"]["probe_ar_m"] == 2e-7


def test_simulate_volts_output(noisy_runs):
    params = load_parameters()
    gap = params["sensors.probe_gap_voltage_V"]
    sens = params["sensors.probe_sensitivity_V_m"]
    volts, metres = noisy_runs["volts"], noisy_runs["a"]
    for name in PROBE_CHANNELS:
        np.testing.assert_allclose(volts[name], gap + sens * metres[name], rtol=1e-12, atol=1e-12)
    assert json.loads(str(volts["meta_json"]))["probe_unit"] == "V"
    for name in SPEED_CHANNELS:
        np.testing.assert_array_equal(volts[name], metres[name])


def test_simulate_from_rest(tmp_path):
    out = tmp_path / "rest.npz"
    proc = check_ok(run_cli("simulate", "--start", "rest", "--duration", 0.1, "--fs", 5000, "--out", out))
    with np.load(out) as d:
        assert d["t"].shape == (500,)
        assert d["bull_gear_speed"][0] == pytest.approx(0.0, abs=1e-9)
        assert d["bull_gear_speed"][-1] > d["bull_gear_speed"][0]
        assert d["fault_active_mask"].shape == (0, 500)
    assert "Faults: none" in proc.stdout


def test_simulate_stored_run_equals_npz(tmp_path):
    """--out RUN.zarr streams the same samples, fault mask and keyphasor events as the .npz (read with zarr only)."""
    zarr = pytest.importorskip("zarr")
    args = ("simulate", "--duration", 0.3, "--fs", 5120, "--seed", 4, "--noise-probe-m", 1e-7, "--chunk", 700)
    args += ("--fault", "imbalance:pinion2:2.63e-5", "--fault-at", 0.1, "--fault-until", 0.2, "--setpoint", "0.15:28")
    check_ok(run_cli(*args, "--out", tmp_path / "a.npz"))
    check_ok(run_cli(*args, "--out", tmp_path / "a.zarr"))
    g = zarr.open_group(str(tmp_path / "a.zarr"), mode="r")
    with np.load(tmp_path / "a.npz") as z:
        for group, table in g.attrs["groups"].items():
            data = g[group][...]
            assert data.shape == (len(table["channels"]), 1536) and g[group].chunks == (len(table["channels"]), 700)
            for row, name in enumerate(table["channels"]):
                assert data[row].tobytes() == z[name].tobytes(), name
        assert g["fault_mask"][...].tobytes() == z["fault_active_mask"].tobytes()
        for shaft in SHAFTS:
            assert np.array_equal(g[f"keyphasor_{shaft}_sample_index"][...], z[f"keyphasor_{shaft}_sample_index"])
        assert g.attrs["config"]["setpoint_changes"] == [{"at_s": 0.15, "speed_hz": 28.0}]
        assert g.attrs["faults"][0]["start_index"] == 512 and g.attrs["faults"][0]["stop_index"] == 1024
        assert json.loads(str(z["meta_json"]))["setpoint_changes"] == [{"at_s": 0.15, "speed_hz": 28.0}]


# ------------------------------------------------------------------------------ modes


def test_modes_table_matches_modal():
    proc = check_ok(run_cli("modes", "--speed-hz", 20, "--n", 6, "--fault", "bearing:pinion2_1:0.5"))
    rows = [line.split() for line in proc.stdout.splitlines()[2:]]
    assert len(rows) == 6
    ref = modal.modes(load_parameters(), 20.0, faults=(parse_fault("bearing:pinion2_1:0.5"),))
    freq = [float(r[1]) for r in rows]
    zeta = [float(r[2]) for r in rows]
    np.testing.assert_allclose(freq, ref.freq_hz[:6], atol=1e-4)
    np.testing.assert_allclose(zeta, ref.damping_ratio[:6], atol=1e-5)
    assert freq == sorted(freq)


# ------------------------------------------------------------------------------ bad input


BAD_CASE_NAMES = (
    "negative duration", "nan duration", "zero fs", "infinite fs", "nan speed", "speed above max",
    "unknown fault kind", "unknown fault target", "unknown bearing", "tooth width > 100", "nan fault value",
    "malformed fault", "unknown fault option", "fault-at without fault", "fault-at after end",
    "fault-until before fault-at", "fault-until without fault", "negative noise",
    "unstable AR noise", "negative seed", "bad start", "missing out", "out dir missing", "out under a file",
    "out is a directory", "missing params file", "broken params file", "out-of-range params", "no command",
    "unknown command", "modes nan speed", "modes bad fault", "modes negative n",
    "malformed setpoint", "nan setpoint", "setpoint after end", "bad dtype", "zero chunk", "run exists",
    "dataset NUL out", "huge duration", "dataset too many workers",
    "nan process excitation", "inf process excitation", "huge process excitation", "negative process excitation",
    "NUL process excitation", "long process excitation", "residual imbalance above 10", "nan residual imbalance",
)  # fmt: skip


def _bad_cases(tmp: Path):
    bad_toml = tmp / "broken.toml"
    bad_toml.write_text("this is = not [valid toml\n")
    negative = tmp / "negative.toml"
    text = default_path().read_text()
    negative.write_text(text.replace("rated_bull_gear_hz = { value = 29.997", "rated_bull_gear_hz = { value = -5"))
    a_file = tmp / "plain.txt"
    a_file.write_text("x")
    out = str(tmp / "never.npz")
    sim = ("simulate", "--duration", 0.05)
    return {
        "negative duration": (*sim, "--duration", -1, "--out", out),
        "nan duration": ("simulate", "--duration", "nan", "--out", out),
        "zero fs": (*sim, "--fs", 0, "--out", out),
        "infinite fs": (*sim, "--fs", "inf", "--out", out),
        "nan speed": (*sim, "--speed-hz", "nan", "--out", out),
        "speed above max": (*sim, "--speed-hz", 100, "--out", out),
        "unknown fault kind": (*sim, "--fault", "crack:pinion2:1", "--out", out),
        "unknown fault target": (*sim, "--fault", "imbalance:pinion9:1e-5", "--out", out),
        "unknown bearing": (*sim, "--fault", "bearing:pinion2_3:0.5", "--out", out),
        "tooth width > 100": (*sim, "--fault", "tooth_width:bull_gear:120", "--out", out),
        "nan fault value": (*sim, "--fault", "imbalance:pinion2:nan", "--out", out),
        "malformed fault": (*sim, "--fault", "imbalance:pinion2", "--out", out),
        "unknown fault option": (*sim, "--fault", "imbalance:pinion2:1e-5:spin=3", "--out", out),
        "fault-at without fault": (*sim, "--fault-at", 0.01, "--out", out),
        "fault-at after end": (*sim, "--fault", "imbalance:pinion2:1e-5", "--fault-at", 5, "--out", out),
        "fault-until before fault-at": (
            *sim,
            "--fault",
            "imbalance:pinion2:1e-5",
            "--fault-at",
            0.02,
            "--fault-until",
            0.01,
            "--out",
            out,
        ),
        "fault-until without fault": (*sim, "--fault-until", 0.01, "--out", out),
        "negative noise": (*sim, "--noise-probe-m", -1e-6, "--out", out),
        "unstable AR noise": (
            *sim,
            "--noise-probe-ar-m",
            1e-6,
            "--noise-ar-coefficients",
            "1.0,0.1",
            "--out",
            out,
        ),
        "negative seed": (*sim, "--seed", -3, "--out", out),
        "bad start": (*sim, "--start", "sideways", "--out", out),
        "missing out": sim,
        "out dir missing": (*sim, "--out", tmp / "no" / "such" / "dir.npz"),
        "out under a file": (*sim, "--out", a_file / "x.npz"),
        "out is a directory": (*sim, "--out", tmp),
        "missing params file": (*sim, "--params", tmp / "missing.toml", "--out", out),
        "broken params file": (*sim, "--params", bad_toml, "--out", out),
        "out-of-range params": (*sim, "--params", negative, "--out", out),
        "no command": (),
        "unknown command": ("explode",),
        "modes nan speed": ("modes", "--speed-hz", "nan"),
        "modes bad fault": ("modes", "--fault", "tooth_width:bull_gear:0"),
        "modes negative n": ("modes", "--n", -1),
        "malformed setpoint": (*sim, "--setpoint", "25", "--out", out),
        "nan setpoint": (*sim, "--setpoint", "0.01:nan", "--out", out),
        "setpoint after end": (*sim, "--setpoint", "1:25", "--out", out),
        "bad dtype": (*sim, "--dtype", "float16", "--out", out),
        "zero chunk": (*sim, "--chunk", 0, "--out", tmp / "r.zarr"),
        "run exists": (*sim, "--out", a_file),
        "dataset NUL out": ("dataset", a_file, "--out", "x\0y"),
        "huge duration": ("simulate", "--duration", 1e308, "--out", tmp / "huge.zarr"),
        "dataset too many workers": ("dataset", a_file, "--out", tmp / "ds", "--workers", 100000),
        "nan process excitation": (*sim, "--process-excitation", "nan", "--out", out),
        "inf process excitation": (*sim, "--process-excitation", "inf", "--out", out),
        "huge process excitation": (*sim, "--process-excitation", 1e308, "--out", out),
        "negative process excitation": (*sim, "--process-excitation", -1, "--out", out),
        "NUL process excitation": (*sim, "--process-excitation", "1\0", "--out", out),
        "long process excitation": (*sim, "--process-excitation", "1" * 100_000, "--out", out),
        "residual imbalance above 10": (*sim, "--residual-imbalance", 11, "--out", out),
        "nan residual imbalance": (*sim, "--residual-imbalance", "nan", "--out", out),
    }


SUBPROCESS_CASES = (
    "nan duration", "zero fs", "speed above max", "unknown fault target", "tooth width > 100",
    "unstable AR noise", "out dir missing", "broken params file", "no command", "modes bad fault",
)  # fmt: skip


def _check_one_line_error(case, returncode, stdout, stderr):
    lines = stderr.strip().splitlines()
    assert returncode == 2, (case, stderr)
    assert len(lines) == 1, (case, stderr)
    assert lines[0].startswith("compander-model: error: "), (case, stderr)
    assert "Traceback" not in stderr
    assert stdout == "", (case, stdout)


@pytest.mark.parametrize("case", BAD_CASE_NAMES)
def test_bad_input_in_process(case, tmp_path, capsys):
    """The whole table through cli.main (same code path as the console script, no process start-up)."""
    from compander_model.cli import main

    cases = _bad_cases(tmp_path)
    assert tuple(cases) == BAD_CASE_NAMES
    status = main([str(a) for a in cases[case]])
    captured = capsys.readouterr()
    _check_one_line_error(case, status, captured.out, captured.err)
    leftovers = [p.name for p in tmp_path.iterdir() if p.suffix in (".npz", ".tmp", ".zarr") or ".compander-" in p.name]
    assert leftovers == []


@pytest.fixture(scope="module")
def bad_subprocess_results(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bad")
    cases = _bad_cases(tmp)
    with ThreadPoolExecutor(max_workers=4) as pool:
        futures = {name: pool.submit(run_cli, *cases[name]) for name in SUBPROCESS_CASES}
        return {name: f.result() for name, f in futures.items()}


@pytest.mark.parametrize("case", SUBPROCESS_CASES)
def test_bad_input_subprocess_exit_2(bad_subprocess_results, case):
    proc = bad_subprocess_results[case]
    _check_one_line_error(case, proc.returncode, proc.stdout, proc.stderr)


def test_bad_input_messages_name_the_problem(tmp_path, capsys):
    from compander_model.cli import main

    cases = _bad_cases(tmp_path)
    expectations = {
        "negative duration": "--duration",
        "zero fs": "--fs",
        "speed above max": "speed_setpoint_hz",
        "unknown fault kind": "crack",
        "unknown fault target": "pinion9",
        "tooth width > 100": "100]",
        "fault-at after end": "--fault-at",
        "unstable AR noise": "ar_coefficients",
        "out dir missing": "--out",
        "out-of-range params": "rated_bull_gear_hz",
        "huge process excitation": "--process-excitation",
        "residual imbalance above 10": "--residual-imbalance",
    }
    for case, needle in expectations.items():
        main([str(a) for a in cases[case]])
        err = capsys.readouterr().err
        assert needle in err, (case, err)


def test_bag_command_without_or_with_reader(tmp_path):
    proc = run_cli("bag", tmp_path / "no_such_bag", "--out", tmp_path / "bag.npz")
    assert proc.returncode != 0
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "bag.npz").exists()
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1
    if importlib.util.find_spec("compander_model.bag") is None:
        assert proc.stderr.startswith("compander-model: error: ") and "compander_model.bag" in proc.stderr
    else:
        assert "error:" in proc.stderr  # the reader's own message (missing bag, or missing mcap packages)


def test_summary_flags_1x_above_nyquist(tmp_path, capsys):
    from compander_model.cli import main

    assert main(["simulate", "--fs", "400", "--duration", "0.2", "--out", str(tmp_path / "low.npz")]) == 0
    text = capsys.readouterr().out
    assert "bull_gear 29.997 Hz: bull_gear_1_x" in text
    assert "pinion2 n/a (1X up to 280 Hz is not below fs/2)" in text
    umask = os.umask(0)
    os.umask(umask)
    assert (tmp_path / "low.npz").stat().st_mode & 0o777 == 0o666 & ~umask  # not mkstemp's 0600
