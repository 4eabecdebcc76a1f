"""Command-line entry ``compander-model`` (also ``python -m compander_model``).

Commands:

* ``simulate``: run one scenario (``compander_model.scenario``) and write an ``.npz`` with one array per channel
  (keyed by channel name), ``t``, the keyphasor events, fault labels and ``meta_json`` (held in memory), or a
  stored run ``RUN.zarr`` (streamed to disk, see ``compander_model.recording``); print a one-paragraph summary.
* ``modes``: print natural frequencies (Hz) and damping ratios at a speed.
* ``bag``: convert a recorded bag (``compander_model.bag.load_bag``) to the same ``.npz`` or stored-run layout.
* ``dataset``: run a scenario spec on Dask distributed into a labelled dataset (``compander_model.dataset``).

Bad arguments give one line ``compander-model: error: ...`` on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
from typing import Any

import numpy as np

from .cli_args import OneLineParser, UsageError, count, finite, non_negative, positive, print_error
from .recording import DEFAULT_CHUNK, DTYPES, NPZ_LAYOUT

PROG = "compander-model"
EXIT_USAGE = 2
MAX_RUN_SAMPLES = 10**11
"""Refuse stored runs longer than this many samples (45 days at 25.6 kHz)."""


CliError = UsageError  # a usage error: reported as one line, exit status 2
_Parser = OneLineParser


# ------------------------------------------------------------------------------------------ types

_finite, _positive, _non_negative, _count = finite, positive, non_negative, count


def _count_positive(text: str) -> int:
    value = _count(text)
    if value < 1 or value > 1 << 24:
        raise argparse.ArgumentTypeError(f"must be an integer in [1, {1 << 24}], got {text!r}")
    return value


def _at_most(hi: float):
    """A number in [0, hi] (argparse type)."""

    def check(text: str) -> float:
        value = _non_negative(text)
        if value > hi:
            raise argparse.ArgumentTypeError(f"must be in [0, {hi:g}], got {text[:40]!r}")
        return value

    return check


def _workers(text: str) -> int:
    value = _count(text)
    if not 1 <= value <= 256:
        raise argparse.ArgumentTypeError(f"must be an integer in [1, 256], got {text!r}")
    return value


def _fault(text: str):
    from .faults import parse_fault

    try:
        return parse_fault(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _coefficients(text: str) -> tuple[float, ...]:
    return tuple(_finite(part) for part in text.split(","))


# ------------------------------------------------------------------------------------------ parser


def _add_model_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--speed-hz", metavar="HZ", type=_positive, default=None, help="bull-gear speed setpoint, Hz (default rated)"
    )
    p.add_argument("--params", metavar="FILE.toml", default=None, help="model parameter file (default packaged)")
    p.add_argument(
        "--fault",
        metavar="KIND:TARGET:VALUE[:key=value...]",
        type=_fault,
        action="append",
        default=[],
        help="fault, e.g. imbalance:pinion2:2.63e-5 or tooth_width:bull_gear:80 (repeatable)",
    )


def _add_simulate(sub) -> None:
    p = sub.add_parser(
        "simulate",
        help="run one scenario and write an .npz",
        description="Run one scenario and write an .npz file.",
        epilog=NPZ_LAYOUT,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_model_args(p)
    p.add_argument(
        "--fault-at",
        metavar="S",
        type=_non_negative,
        action="append",
        default=[],
        help="start time of each --fault, s, paired in order (default 0; repeatable)",
    )
    p.add_argument(
        "--fault-until",
        metavar="S",
        type=_non_negative,
        action="append",
        default=[],
        help="clear time of each --fault, s, paired in order (default: active to the end; repeatable)",
    )
    p.add_argument("--duration", metavar="S", type=_positive, default=1.0, help="simulated time, s (default 1)")
    p.add_argument("--fs", metavar="HZ", type=_positive, default=25600.0, help="sample rate, Hz (default 25600)")
    p.add_argument("--start", choices=("steady", "rest"), default="steady", help="initial state")
    p.add_argument("--seed", metavar="N", type=_count, default=0, help="noise seed (integer >= 0)")
    p.add_argument("--noise-probe-m", metavar="STD", type=_non_negative, default=0.0, help="white probe noise std, m")
    p.add_argument("--noise-probe-ar-m", metavar="STD", type=_non_negative, default=0.0, help="AR probe noise std, m")
    p.add_argument(
        "--noise-speed-rad-s", metavar="STD", type=_non_negative, default=0.0, help="white speed noise std, rad/s"
    )
    p.add_argument(
        "--noise-speed-ar-rad-s", metavar="STD", type=_non_negative, default=0.0, help="AR speed noise std, rad/s"
    )
    p.add_argument(
        "--noise-accel-m-s2", metavar="STD", type=_non_negative, default=0.0, help="white accelerometer noise, m/s^2"
    )
    p.add_argument(
        "--noise-ar-coefficients",
        metavar="A1,A2,...",
        type=_coefficients,
        default=None,
        help="AR(p) coefficients of the coloured noise (default 1.6,-0.7)",
    )
    p.add_argument(
        "--process-excitation",
        metavar="SCALE",
        type=_at_most(1.0e6),
        default=None,
        help="scale of the parameter file's process-noise levels, 0 (off) to 1e6 (default 1: the file's levels)",
    )
    p.add_argument(
        "--residual-imbalance",
        metavar="FRACTION",
        type=_at_most(10.0),
        default=None,
        help="healthy residual imbalance, fraction of the API 617 tolerance, 0-10 (default: the parameter file's)",
    )
    p.add_argument("--probe-output", choices=("displacement", "volts"), default="displacement")
    p.add_argument(
        "--block-s", metavar="S", type=_positive, default=0.1, help="simulation block length, s (default 0.1)"
    )
    p.add_argument(
        "--setpoint",
        metavar="AT_S:HZ",
        action="append",
        default=[],
        help="change the bull-gear speed setpoint to HZ at AT_S seconds (repeatable)",
    )
    p.add_argument(
        "--dtype", choices=DTYPES, default="float64", help="sample type of the stored channels (default float64)"
    )
    p.add_argument(
        "--chunk",
        metavar="N",
        type=_count_positive,
        default=DEFAULT_CHUNK,
        help=f"samples per stored chunk of a .zarr run (default {DEFAULT_CHUNK})",
    )
    p.add_argument(
        "--out",
        metavar="FILE.npz|RUN.zarr",
        required=True,
        help="output: an .npz (streamed: channels spooled next to it, then zipped), or any other path: a stored run "
        "(Zarr v3, streamed to disk)",
    )
    p.set_defaults(handler=run_simulate)


def _add_modes(sub) -> None:
    p = sub.add_parser("modes", help="print natural frequencies and damping ratios at a speed")
    _add_model_args(p)
    p.add_argument("--n", metavar="N", type=_count, default=12, help="number of modes to print (default 12)")
    p.set_defaults(handler=run_modes)


def _add_bag(sub) -> None:
    p = sub.add_parser("bag", help="convert a recorded bag to an .npz or a stored run (compander_model.bag)")
    p.add_argument("bag", metavar="BAG", help="bag directory or .mcap file")
    p.add_argument(
        "--out", metavar="FILE.npz|RUN.zarr", required=True, help="output: an .npz, or any other path: a stored run"
    )
    p.add_argument("--dtype", choices=DTYPES, default="float64", help="sample type of the channels (default float64)")
    p.add_argument("--chunk", metavar="N", type=_count_positive, default=DEFAULT_CHUNK, help="samples per chunk")
    p.add_argument("--allow-gaps", action="store_true", help="fill missing samples with NaN instead of failing")
    p.set_defaults(handler=run_bag)


def _add_dataset(sub) -> None:
    p = sub.add_parser(
        "dataset",
        help="run a scenario spec on Dask and write a labelled dataset (Zarr runs + Parquet labels)",
        description="Run every run of a scenario spec (TOML) on Dask distributed and write a dataset directory. "
        "A rerun of the same command completes only the missing runs.",
    )
    p.add_argument("spec", metavar="SPEC.toml", help="scenario spec (see compander_model.spec)")
    p.add_argument("--out", metavar="DIR", required=True, help="dataset directory or fsspec URL (e.g. s3://...)")
    where = p.add_mutually_exclusive_group()
    where.add_argument(
        "--scheduler", metavar="tcp://HOST:PORT", default=None, help="an existing Dask scheduler (default: local)"
    )
    where.add_argument(
        "--workers", metavar="N", type=_workers, default=None, help="local worker processes, 1-256 (default: cores)"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar (default: a bar on a TTY)")
    p.set_defaults(handler=run_dataset)


def _add_report(sub) -> None:
    from .report import add_parser

    add_parser(sub, _positive)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=PROG, description="Simulator of an LNG re-liquefaction compander (20-DOF model).")
    parser.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    _add_simulate(sub)
    _add_modes(sub)
    _add_bag(sub)
    _add_dataset(sub)
    _add_report(sub)
    return parser


def package_version() -> str:
    try:
        from importlib.metadata import version

        return version("compander_model")
    except Exception:  # not installed (source checkout): fall back to the package attribute
        return str(getattr(sys.modules.get(__package__ or ""), "__version__", "unknown"))


# ------------------------------------------------------------------------------------------ simulate


def _load_params(path):
    from . import load_parameters

    return load_parameters(path)


def _rated_hz(params) -> float:
    return params.rated_speed_rad_s() / (2.0 * math.pi)


def _noise_config(args):
    from .noise import NoiseConfig

    levels = dict(
        probe_white_m=args.noise_probe_m,
        probe_ar_m=args.noise_probe_ar_m,
        speed_white_rad_s=args.noise_speed_rad_s,
        speed_ar_rad_s=args.noise_speed_ar_rad_s,
        accel_white_m_s2=args.noise_accel_m_s2,
    )
    if args.noise_ar_coefficients is not None:
        levels["ar_coefficients"] = args.noise_ar_coefficients
    config = NoiseConfig(**levels)
    return None if config.is_silent else config


def _paired(values: list, count: int, option: str) -> list:
    if len(values) > count:
        raise CliError(f"{len(values)} {option} given for {count} --fault")
    return list(values) + [None] * (count - len(values))


def plan_faults(args, n_total: int) -> list:
    """The --fault / --fault-at / --fault-until triples as PlannedFaults, checked against the run length."""
    from .scenario import plan_fault

    starts = _paired(args.fault_at, len(args.fault), "--fault-at")
    stops = _paired(args.fault_until, len(args.fault), "--fault-until")
    plan = []
    for spec, at, until in zip(args.fault, starts, stops, strict=True):
        at = 0.0 if at is None else at
        fault = plan_fault(spec, at, until, args.fs, n_total)
        if fault.start_index >= n_total:
            raise CliError(f"--fault-at {at:g} s is not inside the run (--duration {args.duration:g} s)")
        if until is not None and round(until * args.fs) <= fault.start_index:
            raise CliError(f"--fault-until {until:g} s must come after its --fault-at {at:g} s")
        plan.append(fault)
    return plan


def _setpoints(args, n_total: int) -> tuple:
    from .scenario import SetpointChange

    out = []
    for text in args.setpoint:
        at_text, sep, hz_text = text.partition(":")
        if not sep:
            raise CliError(f"--setpoint {text!r} must look like AT_S:HZ")
        try:
            at, hz = _non_negative(at_text), _non_negative(hz_text)
        except argparse.ArgumentTypeError as exc:
            raise CliError(f"--setpoint {text!r}: {exc}") from None
        index = round(at * args.fs)
        if index >= n_total:
            raise CliError(f"--setpoint {text!r}: {at:g} s is not inside the run (--duration {args.duration:g} s)")
        out.append(SetpointChange(at, hz, index))
    return tuple(sorted(out, key=lambda s: s.index))


class _OutputFile:
    """Temporary file or directory next to the target, moved into place when the run succeeded."""

    def __init__(self, path: str):
        self.path = os.path.abspath(path)
        self.is_zarr = not self.path.endswith(".npz")
        if os.path.isdir(self.path) and not self.is_zarr:
            raise CliError(f"--out {path}: is a directory")
        if self.is_zarr and os.path.exists(self.path):
            raise CliError(f"--out {path}: exists (a stored run is never overwritten)")
        folder = os.path.dirname(self.path)
        try:
            if self.is_zarr:
                self.tmp = tempfile.mkdtemp(dir=folder, prefix=".compander-", suffix=".zarr.tmp")
            else:
                fd, self.tmp = tempfile.mkstemp(dir=folder, prefix=".compander-", suffix=".npz.tmp")
                os.close(fd)
        except OSError as exc:
            raise CliError(f"--out {path}: cannot write there ({exc.strerror or exc})") from None

    def commit_file(self) -> None:
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(self.tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the usual permissions
        os.replace(self.tmp, self.path)

    def commit_dir(self) -> None:
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(self.tmp, 0o777 & ~umask)  # mkdtemp creates 0700
        os.replace(self.tmp, self.path)

    def discard(self) -> None:
        if os.path.isdir(self.tmp):
            import shutil

            shutil.rmtree(self.tmp, ignore_errors=True)
        elif os.path.exists(self.tmp):
            os.unlink(self.tmp)


def run_config(sc, params, sim) -> dict:
    """Run configuration stored with a recording: the scenario plus the model, units and versions."""
    import scipy

    config = sc.config()
    config["speed_setpoint_hz"] = sc.speed_hz if sc.speed_hz is not None else params["speed.rated_bull_gear_hz"]
    return config | {
        "params_path": os.path.abspath(params.path) if getattr(params, "path", "") else None,
        "probe_unit": sim.probe_unit,
        "speed_unit": "rad/s",
        "probe_channels": list(sim.probe_channels),
        "speed_channels": list(sim.speed_channels),
        "accel_channels": list(sim.accel_channels),
        "keyphasor_shafts": list(sim.keyphasor_shafts),
        "version": package_version(),
        "numpy_version": np.__version__,
        "scipy_version": scipy.__version__,
        "python_version": sys.version.split()[0],
    }


SUMMARY_WINDOW_S = 10.0
"""The summary's 1X vectors are fitted over the last (at most) this many seconds of the run."""


def _one_x_text(rec, shaft: str, top_hz: float) -> str:
    """1X vector of the shaft's first probe over the summary window; ``top_hz`` = highest shaft speed."""
    from .analysis import order_amplitude_phase

    fs_hz = rec.fs_hz
    probes = rec.groups["probes"]
    row = next((k for k, c in enumerate(probes.channels) if c.startswith(f"{shaft}_")), None)
    lo = max(0, rec.n - round(SUMMARY_WINDOW_S * fs_hz))
    events = rec.keyphasor[shaft].time_s
    events = events[events >= lo / fs_hz]
    if top_hz >= 0.5 * fs_hz:
        return f"{shaft} n/a (1X up to {top_hz:.4g} Hz is not below fs/2)"
    if row is None or events.size < 2:
        return f"{shaft} n/a (fewer than 2 keyphasor events)"
    x = np.asarray(probes.data[row, lo:], dtype=np.float64)
    amp, phase = order_amplitude_phase(x, fs_hz, events, t0_s=lo / fs_hz)
    speed = (events.size - 1) / (events[-1] - events[0])
    unit = probes.units[row]
    value = f"{amp * 1e6:.4g} um" if unit == "m" else f"{amp:.4g} {unit}"
    return f"{shaft} {speed:.3f} Hz: {probes.channels[row]} {value} at {math.degrees(phase):.1f} deg"


def _top_speed_hz(sim, top_speed: dict, shaft: str, setpoint_hz: float) -> float:
    """Highest speed of the shaft over the run, Hz: from its speed channel, at least the setpoint's."""
    ratio = sim.params.ratio(shaft)
    measured = top_speed.get(f"{shaft}_speed", 0.0) / (2.0 * math.pi)
    return max(measured, setpoint_hz * ratio)


class _TopSpeed:
    """Sink wrapper tracking the largest |speed| per speed channel (for the Nyquist check of the summary)."""

    def __init__(self, sink, names):
        self.sink, self.names, self.top = sink, names, dict.fromkeys(names, 0.0)

    def append(self, arrays, events=()) -> None:
        self.sink.append(arrays, events)
        for name, value in zip(self.names, np.max(np.abs(arrays["speeds"]), axis=1), strict=True):
            self.top[name] = max(self.top[name], float(value))


def _fault_text(fault) -> str:
    until = "" if fault.until_s is None else f" to {fault.until_s:g} s"
    return f"{_spec_text(fault.spec)} from {fault.at_s:g} s{until}"


def _summary(args, sim, rec, top_speed: dict, speed_hz: float, plan, wall_s: float) -> str:
    top = {s: _top_speed_hz(sim, top_speed, s, max([speed_hz] + [c for c in args.setpoint_hz])) for s in rec.keyphasor}
    shafts = "; ".join(_one_x_text(rec, s, top[s]) for s in rec.keyphasor)
    faults = ", ".join(_fault_text(f) for f in plan) or "none"
    duration = rec.n / args.fs
    return (
        f"Simulated {duration:g} s ({rec.n} samples at {args.fs:g} Hz, start {args.start}, "
        f"setpoint {speed_hz:.3f} Hz, seed {args.seed}) in {wall_s:.2f} s wall time "
        f"({duration / max(wall_s, 1e-9):.0f}x real time). 1X (0-pk, phase lag) of the first probe per "
        f"shaft: {shafts}. Faults: {faults}. Wrote {os.path.abspath(args.out)}."
    )


def _spec_text(spec) -> str:
    values = ",".join(f"{k}={v:g}" for k, v in spec.params.items())
    return f"{spec.kind}:{spec.target}({values})"


def scenario_from_args(args, n_total: int):
    from .scenario import Scenario

    setpoints = _setpoints(args, n_total)
    args.setpoint_hz = [s.speed_hz for s in setpoints]
    return Scenario(
        fs_hz=args.fs,
        duration_s=args.duration,
        speed_hz=args.speed_hz,
        start=args.start,
        seed=args.seed,
        noise=_noise_config(args),
        probe_output=args.probe_output,
        faults=tuple(plan_faults(args, n_total)),
        setpoints=setpoints,
        block_s=args.block_s,
        process_excitation=args.process_excitation,
        residual_imbalance=args.residual_imbalance,
    )


def run_simulate(args) -> int:
    from .recording import NpzWriter, RunWriter, read_run, simulator_groups
    from .scenario import make_simulator, run_scenario

    if args.duration * args.fs > MAX_RUN_SAMPLES:  # checked before round(): 1e308 x fs is inf
        raise CliError(
            f"--duration x --fs = {args.duration * args.fs:.3g} samples is too large (limit {MAX_RUN_SAMPLES:.0e})"
        )
    n_total = round(args.duration * args.fs)
    if n_total < 1:
        raise CliError(f"--duration {args.duration:g} s at --fs {args.fs:g} Hz gives no sample")
    sc = scenario_from_args(args, n_total)
    out = _OutputFile(args.out)
    sink: Any = None
    try:
        params = _load_params(args.params)
        sim = make_simulator(sc, params)  # validates setpoint and faults before any file is written
        groups = simulator_groups(sim)
        config = run_config(sc, params, sim)
        if out.is_zarr:
            sink = RunWriter(out.tmp, args.fs, groups, n_total, args.dtype, args.chunk, config=config)
        else:  # streamed too: channels spooled next to the target, zipped member by member at the end
            sink = NpzWriter(out.tmp, args.fs, groups, n_total, args.dtype, config=config)
        tracker = _TopSpeed(sink, sim.speed_channels)
        sim, faults, wall = run_scenario(sc, params, tracker, sim=sim)
        if out.is_zarr:
            sink.close(faults, sim.keyphasor_shafts)
            out.commit_dir()
            rec = read_run(out.path)
        else:
            rec = sink.close(faults, sim.keyphasor_shafts)
            out.commit_file()
        print(_summary(args, sim, rec, tracker.top, config["speed_setpoint_hz"], sc.faults, wall))
    finally:
        out.discard()
        if isinstance(sink, NpzWriter):
            sink.discard()
    return 0


# ------------------------------------------------------------------------------------------ modes


def run_modes(args) -> int:
    from . import modal

    params = _load_params(args.params)
    speed_hz = args.speed_hz if args.speed_hz is not None else _rated_hz(params)
    result = modal.modes(params, speed_hz, faults=tuple(args.fault))
    freq = np.asarray(result.freq_hz, dtype=float)
    zeta = np.asarray(result.damping_ratio, dtype=float)
    count = min(args.n, freq.size)
    dominant = [modal.dominant_dofs(result, k, 1)[0] for k in range(count)]
    faults = ", ".join(_spec_text(s) for s in args.fault) or "none"
    print(f"Modes at bull-gear speed {speed_hz:.3f} Hz, faults: {faults}")
    print(f"{'#':>3}  {'freq_hz':>12}  {'damping_ratio':>13}  dominant_dof")
    for k in range(count):
        print(f"{k + 1:>3}  {freq[k]:>12.4f}  {zeta[k]:>13.5f}  {dominant[k]}")
    return 0


# ------------------------------------------------------------------------------------------ bag


def run_bag(args) -> int:
    from .bag import load_bag
    from .recording import write_npz, write_recording

    out = _OutputFile(args.out)
    try:
        rec = load_bag(args.bag, allow_gaps=args.allow_gaps)
        if out.is_zarr:
            write_recording(rec, out.tmp, args.dtype, args.chunk)
            out.commit_dir()
        else:
            write_npz(out.tmp, rec.npz_members(dtype=args.dtype))
            out.commit_file()
    finally:
        out.discard()
    active = ", ".join(rec.fault_labels) or "none"
    print(
        f"{args.bag}: {rec.n} samples at {rec.fs_hz:g} Hz ({rec.n / rec.fs_hz:.3f} s), "
        f"{len(rec.channels)} channels, faults: {active} -> {out.path}"
    )
    return 0


# ------------------------------------------------------------------------------------------ dataset


def run_dataset(args) -> int:
    from .dataset import run_dataset as run

    for name, value in (("SPEC", args.spec), ("--out", args.out), ("--scheduler", args.scheduler or "")):
        if "\0" in value or len(value) > 4096:
            raise CliError(f"{name}: must be at most 4096 characters without NUL bytes")
    stats = run(args.spec, args.out, args.scheduler, args.workers, progress=False if args.no_progress else None)
    rate = stats["ran_sim_s"] / max(stats["wall_s"], 1e-9) if stats.get("ran_sim_s") else 0.0
    print(
        f"{args.out}: {stats['runs']} runs, {stats['ok']} ok, {stats['failed']} failed; ran {stats['ran']} "
        f"(skipped {stats['skipped']} already done) in {stats['wall_s']:.1f} s wall ({rate:.0f}x real time)"
    )
    if stats.get("lost"):
        raise CliError(
            f"{len(stats['lost'])} runs did not complete on the cluster (rerun the same command to retry them); "
            f"first: {stats['lost'][0]}"
        )
    return 0


# ------------------------------------------------------------------------------------------ main


def _error(message: str) -> int:
    return print_error(PROG, message)


def main(argv=None) -> int:
    """Entry point; returns the exit status (0 success, 2 bad arguments or input)."""
    try:
        args = build_parser().parse_args(argv)
        return args.handler(args)
    except CliError as exc:
        return _error(str(exc))
    except ValueError as exc:  # the model's ParameterError / FaultError / UnstableModelError
        return _error(str(exc))
    except OSError as exc:
        return _error(f"{exc.filename or ''}: {exc.strerror or exc}".lstrip(": "))
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
