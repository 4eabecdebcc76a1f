"""Scenario specs: a TOML file describing a set of runs (``compander-model dataset SPEC --out DIR``).

A value anywhere below may be fixed (``speed_hz = 29.997``) or one of

* ``{grid = [a, b, ...]}``: every value in turn; all grids of a spec form one Cartesian product;
* ``{choice = [a, b, ...]}``: one drawn at random (uniformly);
* ``{uniform = [lo, hi]}``, ``{loguniform = [lo, hi]}`` (lo > 0), ``{normal = [mean, std]}``.

Layout (every key optional unless marked)::

    [dataset]   runs, master_seed, duration_s, fs_hz, dtype ("float32"), chunk_samples, block_s, params (TOML path)
    [run]       speed_hz, start ("steady" | "rest"), probe_output ("displacement" | "volts"),
                residual_imbalance (fraction of the API 617 tolerance, [0, 10]; default the parameter file's)
    [noise]     probe_white_m, probe_ar_m, speed_white_rad_s, speed_ar_rad_s, accel_white_m_s2 (measurement noise),
                ar_coefficients = [a1, ...], process_excitation (scale of the parameter file's process-noise
                levels, [0, 1e6]: 0 = off, 1 = the file's; default 1)
    [[setpoint_changes]]  at_s, speed_hz
    [[faults]]            faults of every run: kind, target, severity (the kind's primary parameter),
                          params = {name = value}, onset_s (0), clear_s (none: to the end), probability (1)
    [[classes]]           name, faults = [fault tables as above]: run i is of class i mod (number of classes)

Run i takes class ``i % C`` and grid point ``(i // C) % P``; its random values are drawn from
``SeedSequence(master_seed, spawn_key=(i,))``, and so is its noise seed: one run can be regenerated alone
(``compander-model simulate`` with the values of its row in ``runs.parquet``).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ModelError
from .faults import FAULT_KINDS, FaultSpec, fault_defaults, validate_fault
from .noise import NoiseConfig
from .recording import DEFAULT_CHUNK, DTYPES
from .scenario import DEFAULT_BLOCK_S, Scenario, SetpointChange, plan_fault

MAX_RUNS = 10_000_000
MAX_DURATION_S = 7 * 86400.0
MAX_FS_HZ = 1.0e6
NOISE_KEYS = ("probe_white_m", "probe_ar_m", "speed_white_rad_s", "speed_ar_rad_s", "accel_white_m_s2")
MAX_PROCESS_EXCITATION = 1.0e6  # process_noise.resolve_scale's range
MAX_RESIDUAL_IMBALANCE = 10.0  # residual.residual_imbalances' range
DISTRIBUTIONS = ("grid", "choice", "uniform", "loguniform", "normal")
SECTIONS = ("dataset", "run", "noise", "setpoint_changes", "faults", "classes")
DATASET_KEYS = ("runs", "master_seed", "duration_s", "fs_hz", "dtype", "chunk_samples", "block_s", "params", "name")
RUN_KEYS = ("speed_hz", "start", "probe_output", "residual_imbalance")
FAULT_KEYS = ("kind", "target", "severity", "params", "onset_s", "clear_s", "probability")
STARTS = ("steady", "rest")
PROBE_OUTPUTS = ("displacement", "volts")


class SpecError(ModelError):
    """A scenario spec is invalid; the message names the key and the allowed values."""


# ------------------------------------------------------------------------------------------ values


@dataclass(frozen=True)
class Value:
    """A fixed value, a grid or a distribution, at ``path`` in the spec."""

    path: str
    kind: str  # "fixed" or one of DISTRIBUTIONS
    args: tuple

    def draw(self, rng: np.random.Generator, grid_point: dict[str, Any]):
        if self.kind == "fixed":
            return self.args[0]
        if self.kind == "grid":
            return grid_point[self.path]
        if self.kind == "choice":
            return self.args[int(rng.integers(len(self.args)))]
        lo, hi = self.args
        if self.kind == "uniform":
            return float(rng.uniform(lo, hi))
        if self.kind == "loguniform":
            return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))
        return float(rng.normal(lo, hi))  # normal: (mean, std)


def _fail(path: str, message: str):
    raise SpecError(f"{path}: {message}")


def _short(v) -> str:
    text = repr(v)
    return text if len(text) <= 80 else f"{text[:80]}... ({len(text)} characters)"


def _number(path: str, v) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        _fail(path, f"must be a number, got {_short(v)}")
    if isinstance(v, int) and abs(v) > 1e308:
        _fail(path, f"must be a finite number, got {v!r}")
    v = float(v)
    if not math.isfinite(v):
        _fail(path, f"must be a finite number, got {v!r}")
    return v


def _check_leaf(path: str, v, kind: str, allowed=None, lo=-math.inf, hi=math.inf, lo_open=False):
    """Check one fixed value: kind "number" (with [lo, hi] or (lo, hi]) or "string" (one of ``allowed``)."""
    if kind == "string":
        if not isinstance(v, str):
            _fail(path, f"must be a string, got {v!r}")
        if allowed is not None and v not in allowed:
            _fail(path, f"{v[:80]!r} is not allowed; allowed: {', '.join(allowed)}")
        return v
    x = _number(path, v)
    if (x <= lo if lo_open else x < lo) or x > hi:
        left = "(" if lo_open else "["
        _fail(path, f"{x:g} is out of range; allowed {left}{lo:g}, {hi:g}]")
    return x


def _value(path: str, raw, kind: str, allowed=None, lo=-math.inf, hi=math.inf, lo_open=False) -> Value:
    if isinstance(raw, dict):
        if len(raw) != 1:
            _fail(path, f"a distribution table has exactly one key, one of {', '.join(DISTRIBUTIONS)}; got {raw!r}")
        ((dist, args),) = raw.items()
        if dist not in DISTRIBUTIONS:
            _fail(path, f"unknown distribution {dist!r}; allowed: {', '.join(DISTRIBUTIONS)}")
        if not isinstance(args, list) or not args:
            _fail(f"{path}.{dist}", f"must be a non-empty list, got {args!r}")
        where = f"{path}.{dist}"
        if dist in ("grid", "choice"):
            return Value(
                path,
                dist,
                tuple(_check_leaf(f"{where}[{k}]", a, kind, allowed, lo, hi, lo_open) for k, a in enumerate(args)),
            )
        if kind != "number":
            _fail(path, f"{dist} needs numbers; use grid or choice for {', '.join(allowed or ())}")
        if len(args) != 2:
            _fail(where, f"must be [{'mean, std' if dist == 'normal' else 'lo, hi'}], got {args!r}")
        a, b = _number(f"{where}[0]", args[0]), _number(f"{where}[1]", args[1])
        if dist == "normal":
            _check_leaf(f"{where}[0]", a, kind, None, lo, hi, lo_open)
            if b < 0:
                _fail(f"{where}[1]", f"std must be >= 0, got {b:g}")
        else:
            if not a < b:
                _fail(where, f"needs lo < hi, got [{a:g}, {b:g}]")
            if dist == "loguniform" and a <= 0:
                _fail(where, f"needs lo > 0, got {a:g}")
            _check_leaf(f"{where}[0]", a, kind, None, lo, hi, lo_open)
            _check_leaf(f"{where}[1]", b, kind, None, lo, hi, lo_open)
        return Value(path, dist, (a, b))
    return Value(path, "fixed", (_check_leaf(path, raw, kind, allowed, lo, hi, lo_open),))


def _table(path: str, raw, allowed_keys) -> dict:
    if not isinstance(raw, dict):
        _fail(path, f"must be a table, got {raw!r}")
    unknown = sorted(set(raw) - set(allowed_keys))
    if unknown:
        _fail(path, f"unknown key {unknown[0]!r}; allowed: {', '.join(allowed_keys)}")
    return raw


def _array_of_tables(path: str, raw) -> list:
    if not isinstance(raw, list) or not all(isinstance(t, dict) for t in raw):
        _fail(path, f"must be an array of tables ([[{path}]]), got {raw!r}")
    return raw


def _integer(path: str, raw, lo: int, hi: int) -> int:
    if isinstance(raw, bool) or not isinstance(raw, int):
        _fail(path, f"must be an integer, got {raw!r}")
    if not lo <= raw <= hi:
        _fail(path, f"{raw} is out of range; allowed [{lo}, {hi}]")
    return raw


# ------------------------------------------------------------------------------------------ faults


@dataclass(frozen=True)
class FaultTemplate:
    path: str
    kind: Value
    target: Value
    severity: Value | None
    params: dict[str, Value]
    onset_s: Value
    clear_s: Value | None
    probability: Value


def _fault_template(path: str, raw, duration_s: float) -> FaultTemplate:
    t = _table(path, raw, FAULT_KEYS)
    if "kind" not in t:
        _fail(path, f"'kind' is required; allowed: {', '.join(FAULT_KINDS)}")
    kind = _value(f"{path}.kind", t["kind"], "string", tuple(FAULT_KINDS))
    kinds = kind.args if kind.kind != "fixed" else (kind.args[0],)
    targets = tuple(dict.fromkeys(x for k in kinds for x in FAULT_KINDS[k].targets))
    if "target" not in t:
        _fail(path, f"'target' is required; allowed: {', '.join(targets)}")
    target = _value(f"{path}.target", t["target"], "string", targets)
    names = tuple(dict.fromkeys(p for k in kinds for p in FAULT_KINDS[k].params))
    params_raw = _table(f"{path}.params", t.get("params", {}), names)
    params = {k: _value(f"{path}.params.{k}", v, "number") for k, v in params_raw.items()}
    severity = _value(f"{path}.severity", t["severity"], "number") if "severity" in t else None
    onset = _value(f"{path}.onset_s", t.get("onset_s", 0.0), "number", lo=0.0, hi=duration_s)
    clear = _value(f"{path}.clear_s", t["clear_s"], "number", lo=0.0, lo_open=True) if "clear_s" in t else None
    prob = _value(f"{path}.probability", t.get("probability", 1.0), "number", lo=0.0, hi=1.0)
    return FaultTemplate(path, kind, target, severity, params, onset, clear, prob)


# ------------------------------------------------------------------------------------------ the spec


@dataclass(frozen=True)
class Spec:
    """A parsed, validated scenario spec; :meth:`scenarios` resolves its runs."""

    text: str
    source: str
    name: str
    runs: int
    master_seed: int
    duration_s: float
    fs_hz: float
    dtype: str
    chunk_samples: int
    block_s: float
    params_path: str | None
    run: dict[str, Value]
    noise: dict[str, Value]
    process_excitation: Value | None
    ar_coefficients: tuple[float, ...] | None
    setpoints: tuple[tuple[Value, Value], ...]
    common_faults: tuple[FaultTemplate, ...]
    classes: tuple[tuple[str, tuple[FaultTemplate, ...]], ...]

    def values(self) -> list[Value]:
        out = list(self.run.values()) + list(self.noise.values())
        out += [self.process_excitation] if self.process_excitation is not None else []
        out += [v for pair in self.setpoints for v in pair]
        for f in self.common_faults + tuple(f for _, fs in self.classes for f in fs):
            out += [f.kind, f.target, f.onset_s, f.probability, *f.params.values()]
            out += [v for v in (f.severity, f.clear_s) if v is not None]
        return out

    @property
    def grid(self) -> list[Value]:
        return [v for v in self.values() if v.kind == "grid"]

    @property
    def grid_size(self) -> int:
        return math.prod(len(v.args) for v in self.grid)

    def grid_point(self, g: int) -> dict[str, Any]:
        point, rest = {}, g
        for v in reversed(self.grid):  # the last grid varies fastest
            rest, k = divmod(rest, len(v.args))
            point[v.path] = v.args[k]
        return point

    def scenario(self, i: int, params) -> tuple[str, Scenario]:
        """(class name, Scenario) of run ``i``; raises SpecError naming the key when a drawn value is refused."""
        c = len(self.classes)
        cls_name, cls_faults = self.classes[i % c]
        point = self.grid_point((i // c) % self.grid_size)
        values_seq, noise_seq = np.random.SeedSequence(self.master_seed, spawn_key=(i,)).spawn(2)
        rng = np.random.default_rng(values_seq)
        seed = int(noise_seq.generate_state(2, np.uint32).astype(np.uint64) @ np.array([1 << 32, 1], np.uint64))
        speed = self._draw(self.run.get("speed_hz"), rng, point, None)
        top = params["speed.max_bull_gear_hz"]
        if speed is not None and not 0.0 <= speed <= top:
            _fail("run.speed_hz", f"run {i}: {speed:g} Hz is out of range; allowed [0, {top:g}]")
        n_total = round(self.duration_s * self.fs_hz)
        setpoints = []
        for k, (at, hz) in enumerate(self.setpoints):
            at_s, hz_v = self._draw(at, rng, point), self._draw(hz, rng, point)
            if not 0.0 <= at_s < self.duration_s:
                _fail(f"setpoint_changes[{k}].at_s", f"run {i}: {at_s:g} s is not inside [0, {self.duration_s:g})")
            if not 0.0 <= hz_v <= top:
                _fail(f"setpoint_changes[{k}].speed_hz", f"run {i}: {hz_v:g} Hz is out of range; allowed [0, {top:g}]")
            setpoints.append(SetpointChange(at_s, hz_v, round(at_s * self.fs_hz)))
        faults = []
        for tpl in self.common_faults + cls_faults:
            fault = self._fault(tpl, rng, point, i, params, n_total)
            if fault is not None:
                faults.append(fault)
        noise = None
        if self.noise or self.ar_coefficients is not None:
            levels = {k: self._draw(v, rng, point) for k, v in self.noise.items()}
            if any(levels[k] < 0 for k in levels):
                bad = next(k for k in levels if levels[k] < 0)
                _fail(f"noise.{bad}", f"run {i}: {levels[bad]:g} is negative; allowed [0, inf)")
            if self.ar_coefficients is not None:
                levels["ar_coefficients"] = self.ar_coefficients
            noise = NoiseConfig(**levels)
            noise = None if noise.is_silent else noise
        excitation = self._draw(self.process_excitation, rng, point)
        if excitation is not None and not 0.0 <= excitation <= MAX_PROCESS_EXCITATION:
            _fail("noise.process_excitation", f"run {i}: {excitation:g} is out of range; allowed [0, 1e+06]")
        residual = self._draw(self.run.get("residual_imbalance"), rng, point)
        if residual is not None and not 0.0 <= residual <= MAX_RESIDUAL_IMBALANCE:
            _fail("run.residual_imbalance", f"run {i}: {residual:g} is out of range; allowed [0, 10]")
        sc = Scenario(
            fs_hz=self.fs_hz,
            duration_s=self.duration_s,
            speed_hz=speed,
            start=self._draw(self.run.get("start"), rng, point, "steady"),
            seed=seed,
            noise=noise,
            probe_output=self._draw(self.run.get("probe_output"), rng, point, "displacement"),
            faults=tuple(faults),
            setpoints=tuple(sorted(setpoints, key=lambda s: s.index)),
            block_s=self.block_s,
            process_excitation=excitation,
            residual_imbalance=residual,
        )
        return cls_name, sc

    @staticmethod
    def _draw(v: Value | None, rng, point, default=None):
        return default if v is None else v.draw(rng, point)

    def _fault(self, tpl: FaultTemplate, rng, point, i: int, params, n_total: int):
        kind = tpl.kind.draw(rng, point)
        target = tpl.target.draw(rng, point)
        present = rng.uniform() < tpl.probability.draw(rng, point)  # always drawn: keeps the stream aligned
        if target not in FAULT_KINDS[kind].targets:
            _fail(
                f"{tpl.path}.target",
                f"run {i}: {target!r} is not a target of {kind}; allowed: {', '.join(FAULT_KINDS[kind].targets)}",
            )
        values = {k: v.draw(rng, point) for k, v in tpl.params.items()}
        if tpl.severity is not None:
            values[FAULT_KINDS[kind].primary] = tpl.severity.draw(rng, point)
        onset = tpl.onset_s.draw(rng, point)
        clear = None if tpl.clear_s is None else tpl.clear_s.draw(rng, point)
        if not present:
            return None
        if onset < 0.0:
            _fail(f"{tpl.path}.onset_s", f"run {i}: {onset:g} s is negative; allowed [0, duration_s)")
        spec = FaultSpec(kind, target, values)
        try:
            validate_fault(spec, fault_defaults(params, spec), params)
        except ModelError as exc:
            _fail(tpl.path, f"run {i}: {exc}")
        fault = plan_fault(spec, onset, clear, self.fs_hz, n_total)
        if fault.start_index >= n_total:
            _fail(f"{tpl.path}.onset_s", f"run {i}: {onset:g} s is not inside the run (duration_s {self.duration_s:g})")
        if clear is not None and round(clear * self.fs_hz) <= fault.start_index:
            _fail(f"{tpl.path}.clear_s", f"run {i}: {clear:g} s must come after onset_s {onset:g} s")
        return fault


def load_spec(path: str | Path) -> Spec:
    """Read and validate a TOML spec; SpecError names the file, the key and the allowed values."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise SpecError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise SpecError(f"{path}: not UTF-8 text ({exc.reason})") from None
    try:
        return parse_spec(text, str(path))
    except SpecError as exc:
        raise SpecError(f"{path}: {exc}") from None


def parse_spec(text: str, source: str = "<spec>") -> Spec:
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"not valid TOML: {exc}") from None
    _table("spec", doc, SECTIONS)
    ds = _table("dataset", doc.get("dataset", {}), DATASET_KEYS)
    duration = _check_leaf(
        "dataset.duration_s", ds.get("duration_s", 1.0), "number", lo=0.0, hi=MAX_DURATION_S, lo_open=True
    )
    fs = _check_leaf("dataset.fs_hz", ds.get("fs_hz", 25600.0), "number", lo=0.0, hi=MAX_FS_HZ, lo_open=True)
    if round(duration * fs) < 1:
        _fail("dataset.duration_s", f"{duration:g} s at fs_hz {fs:g} gives no sample")
    dtype = _check_leaf("dataset.dtype", ds.get("dtype", "float32"), "string", DTYPES)
    chunk = _integer("dataset.chunk_samples", ds.get("chunk_samples", DEFAULT_CHUNK), 1, 1 << 24)
    block_s = _check_leaf(
        "dataset.block_s", ds.get("block_s", DEFAULT_BLOCK_S), "number", lo=0.0, hi=60.0, lo_open=True
    )
    seed = _integer("dataset.master_seed", ds.get("master_seed", 0), 0, (1 << 63) - 1)
    name = _check_leaf("dataset.name", ds.get("name", Path(source).stem), "string")
    params_path = _check_leaf("dataset.params", ds["params"], "string") if "params" in ds else None
    if params_path is not None and "\0" in params_path:
        _fail("dataset.params", "must not contain a NUL byte")

    run_raw = _table("run", doc.get("run", {}), RUN_KEYS)
    run = {}
    if "speed_hz" in run_raw:
        run["speed_hz"] = _value("run.speed_hz", run_raw["speed_hz"], "number", lo=0.0)
    if "start" in run_raw:
        run["start"] = _value("run.start", run_raw["start"], "string", STARTS)
    if "probe_output" in run_raw:
        run["probe_output"] = _value("run.probe_output", run_raw["probe_output"], "string", PROBE_OUTPUTS)
    if "residual_imbalance" in run_raw:
        run["residual_imbalance"] = _value(
            "run.residual_imbalance", run_raw["residual_imbalance"], "number", lo=0.0, hi=MAX_RESIDUAL_IMBALANCE
        )

    noise_raw = _table("noise", doc.get("noise", {}), NOISE_KEYS + ("ar_coefficients", "process_excitation"))
    noise = {k: _value(f"noise.{k}", v, "number", lo=0.0) for k, v in noise_raw.items() if k in NOISE_KEYS}
    excitation = None
    if "process_excitation" in noise_raw:
        excitation = _value(
            "noise.process_excitation", noise_raw["process_excitation"], "number", lo=0.0, hi=MAX_PROCESS_EXCITATION
        )
    ar = None
    if "ar_coefficients" in noise_raw:
        raw = noise_raw["ar_coefficients"]
        if not isinstance(raw, list):
            _fail("noise.ar_coefficients", f"must be a list of numbers [a1, a2, ...], got {raw!r}")
        ar = tuple(_number(f"noise.ar_coefficients[{k}]", a) for k, a in enumerate(raw))
        try:
            NoiseConfig(ar_coefficients=ar)
        except ModelError as exc:
            _fail("noise.ar_coefficients", str(exc))

    setpoints = []
    for k, sp in enumerate(_array_of_tables("setpoint_changes", doc.get("setpoint_changes", []))):
        where = f"setpoint_changes[{k}]"
        _table(where, sp, ("at_s", "speed_hz"))
        for key in ("at_s", "speed_hz"):
            if key not in sp:
                _fail(where, f"{key!r} is required")
        at = _value(f"{where}.at_s", sp["at_s"], "number", lo=0.0, hi=duration)
        setpoints.append((at, _value(f"{where}.speed_hz", sp["speed_hz"], "number", lo=0.0)))

    common = tuple(
        _fault_template(f"faults[{k}]", f, duration)
        for k, f in enumerate(_array_of_tables("faults", doc.get("faults", [])))
    )
    classes = []
    for k, c in enumerate(_array_of_tables("classes", doc.get("classes", []))):
        where = f"classes[{k}]"
        _table(where, c, ("name", "faults"))
        cname = _check_leaf(f"{where}.name", c.get("name", f"class{k}"), "string")
        fs_ = tuple(
            _fault_template(f"{where}.faults[{j}]", f, duration)
            for j, f in enumerate(_array_of_tables(f"{where}.faults", c.get("faults", [])))
        )
        classes.append((cname, fs_))
    names = [c[0] for c in classes]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        _fail("classes", f"class name {dup!r} is used twice; names must be unique")
    if not classes:
        classes = [("all", ())]
    spec = Spec(
        text=text,
        source=source,
        name=name,
        runs=0,
        master_seed=seed,
        duration_s=duration,
        fs_hz=fs,
        dtype=dtype,
        chunk_samples=chunk,
        block_s=block_s,
        params_path=params_path,
        run=run,
        noise=noise,
        process_excitation=excitation,
        ar_coefficients=ar,
        setpoints=tuple(setpoints),
        common_faults=common,
        classes=tuple(classes),
    )
    default_runs = len(classes) * spec.grid_size
    if default_runs > MAX_RUNS:
        _fail("spec", f"classes x grid = {default_runs} runs; allowed at most {MAX_RUNS}")
    runs = _integer("dataset.runs", ds.get("runs", default_runs), 1, MAX_RUNS)
    return Spec(**{**spec.__dict__, "runs": runs})


def check_all(spec: Spec, params) -> list[tuple[str, Scenario]]:
    """Resolve every run (cheap: no simulation), so a refused drawn value is reported before anything runs."""
    return [spec.scenario(i, params) for i in range(spec.runs)]


__all__ = ["Spec", "SpecError", "Value", "check_all", "load_spec", "parse_spec"]
