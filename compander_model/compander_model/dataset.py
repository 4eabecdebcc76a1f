"""Labelled datasets: a scenario spec run on Dask distributed, stored as Zarr runs + Parquet label tables.

    compander-model dataset SPEC.toml --out DIR [--scheduler tcp://HOST:PORT | --workers N]

Layout of ``DIR`` (a path or an fsspec URL), readable with zarr / xarray and pyarrow / pandas, no code of ours:

* ``dataset.json``: spec text, model parameter file text, package version, channel table with units;
* ``runs/NNNNNN.zarr``: one Zarr v3 group per run (the layout of ``compander-model simulate --out RUN.zarr``);
* ``done/NNNNNN.json``: the atomic completion marker of run NNNNNN, holding its label rows (written last);
* ``runs.parquet`` (one row per run) and ``faults.parquet`` (one row per fault interval), built from the markers.

Each worker writes its runs straight to ``DIR``; only the small label rows come back to the client. A rerun of
the same command skips the runs that have a marker, so a killed dataset completes only the missing runs.

``open(DIR)`` gives the runs, the labels and fixed-length windows of samples with their active-fault labels.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .recording import RecordingError, RunWriter, read_run, simulator_groups
from .scenario import make_simulator, run_scenario

LAYOUT = "compander-dataset/1"
RUN_DIGITS = 6


class DatasetError(ValueError):
    """The dataset cannot be written or read; the message says why."""


def _deps():
    try:
        import fsspec  # noqa: F401 - comes with dask
        import pyarrow  # noqa: F401
        from dask import distributed  # noqa: F401
    except ImportError as exc:
        raise DatasetError(
            f"datasets need the [dataset] extra (pip install 'compander_model[dataset]'): {exc}"
        ) from None


def _fs(url: str):
    from fsspec.core import url_to_fs

    return url_to_fs(url)


def run_name(i: int) -> str:
    return f"{i:0{RUN_DIGITS}d}"


def _join(root: str, *parts: str) -> str:
    return "/".join([root.rstrip("/"), *parts])


def _write_atomic(fs, path: str, data: bytes) -> None:
    """One object written whole: a temporary name then a rename on file systems, one PUT on object stores."""
    if "file" in (fs.protocol if isinstance(fs.protocol, tuple) else (fs.protocol,)):
        folder = os.path.dirname(path)
        os.makedirs(folder, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-")
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    else:
        fs.pipe_file(path, data)


# ------------------------------------------------------------------------------------------ one run (worker)

_PARAMS_CACHE: dict[str, Any] = {}


def _params_from_text(text: str):
    """Parameters from the TOML text carried by the task (workers need not see the client's files)."""
    from .params import load_parameters

    key = hashlib.sha256(text.encode()).hexdigest()
    if key not in _PARAMS_CACHE:
        with tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False) as fh:
            fh.write(text)
        try:
            _PARAMS_CACHE[key] = load_parameters(fh.name)
        finally:
            os.unlink(fh.name)
    return _PARAMS_CACHE[key]


@dataclass(frozen=True)
class RunTask:
    index: int
    cls: str
    scenario: Any
    out: str
    dtype: str
    chunk: int
    params_text: str
    params_name: str


def label_rows(
    task: RunTask, status: str, error: str | None, wall_s: float, speed_hz, intervals, residual=None
) -> dict:
    """The run's row of runs.parquet and its rows of faults.parquet (full parameters when the run went).

    ``residual``: the residual-imbalance fraction the run used (the parameter file's when the spec gives none)."""
    sc = task.scenario
    noise = sc.noise
    run = {
        "run": task.index,
        "path": f"runs/{run_name(task.index)}.zarr",
        "class": task.cls,
        "status": status,
        "error": error,
        "seed": sc.seed,
        "duration_s": sc.n_total / sc.fs_hz,
        "fs_hz": sc.fs_hz,
        "n_samples": sc.n_total,
        "speed_hz": speed_hz,
        "start": sc.start,
        "probe_output": sc.probe_output,
        "noise_probe_white_m": noise.probe_white_m if noise else 0.0,
        "noise_probe_ar_m": noise.probe_ar_m if noise else 0.0,
        "noise_speed_white_rad_s": noise.speed_white_rad_s if noise else 0.0,
        "noise_speed_ar_rad_s": noise.speed_ar_rad_s if noise else 0.0,
        "noise_accel_white_m_s2": noise.accel_white_m_s2 if noise else 0.0,
        "noise_ar_coefficients": json.dumps(list(noise.ar_coefficients)) if noise else None,
        "setpoint_changes": json.dumps([{"at_s": s.at_s, "speed_hz": s.speed_hz} for s in sc.setpoints]),
        "n_faults": len(sc.faults),
        "fault_labels": "+".join(f"{f.spec.kind}:{f.spec.target}" for f in sc.faults),
        "block_s": sc.block_s,
        "process_excitation": 1.0 if sc.process_excitation is None else sc.process_excitation,
        "residual_imbalance": sc.residual_imbalance if residual is None else residual,
        "dtype": task.dtype,
        "wall_s": wall_s,
    }
    faults = []
    matched = _match(sc.faults, intervals) if intervals else [None] * len(sc.faults)
    for k, f in enumerate(sc.faults):
        m = matched[k]
        params = m.params if m is not None else f.spec.params
        faults.append(
            {
                "run": task.index,
                "fault": k,
                "kind": f.spec.kind,
                "target": f.spec.target,
                "onset_s": f.at_s,
                "clear_s": f.until_s,
                "start_index": f.start_index,
                "stop_index": sc.n_total if f.stop_index is None else f.stop_index,
                "label": m.label if m is not None else f"{f.spec.kind}:{f.spec.target}",
                "params": json.dumps(params),
            }
        )
    return {"run": run, "faults": faults}


def _match(planned, intervals) -> list:
    """The executed interval (full parameters, by simulator id) of each planned fault, in plan order."""
    left = list(intervals)
    out = []
    for f in planned:
        hit = next(i for i in left if (i.kind, i.target, i.start_index) == (f.spec.kind, f.spec.target, f.start_index))
        left.remove(hit)
        out.append(hit)
    return out


def run_task(task: RunTask) -> dict:
    """Simulate one run into DIR/runs/NNNNNN.zarr and write its completion marker; returns the label rows.

    A run the model refuses (e.g. an unstable fault combination) is recorded as failed with its message.
    """
    fs, root = _fs(task.out)
    name = run_name(task.index)
    url = _join(task.out, "runs", f"{name}.zarr")
    wall, cpu = time.perf_counter(), time.process_time()
    speed_hz, faults, residual = None, None, None
    try:
        params = _params_from_text(task.params_text)
        sc = task.scenario
        residual = sc.residual_imbalance if sc.residual_imbalance is not None else params["residual.api617_fraction"]
        sim = make_simulator(sc, params)
        speed_hz = sc.speed_hz if sc.speed_hz is not None else params["speed.rated_bull_gear_hz"]
        config = sc.config() | {"speed_setpoint_hz": speed_hz, "run": task.index, "class": task.cls}
        config |= {"params": task.params_name, "probe_unit": sim.probe_unit}
        writer = RunWriter(url, sc.fs_hz, simulator_groups(sim), sc.n_total, task.dtype, task.chunk, config=config)
        sim, faults, _ = run_scenario(sc, params, writer, sim=sim)
        writer.close(faults, sim.keyphasor_shafts)
        status, error = "ok", None
    except (ValueError, ArithmeticError, RecordingError) as exc:  # the model's refusals: data, not a crash
        status, error, faults = "failed", f"{type(exc).__name__}: {exc}", None
        try:
            fs.rm(_join(root, "runs", f"{name}.zarr"), recursive=True)
        except (FileNotFoundError, OSError):
            pass
    rows = label_rows(task, status, error, time.perf_counter() - wall, speed_hz, faults, residual)
    rows["run"]["cpu_s"] = time.process_time() - cpu  # this process's CPU (all its threads) during the run
    _write_atomic(fs, _join(root, "done", f"{name}.json"), json.dumps(rows).encode())
    return rows


# ------------------------------------------------------------------------------------------ the client


def _header(spec, params, params_text: str) -> dict:
    from types import SimpleNamespace

    from .cli import package_version
    from .simulator import Simulator

    outputs = {v.args[0] for v in [spec.run.get("probe_output")] if v is not None and v.kind == "fixed"}
    unit = {"displacement": "m", "volts": "V"}.get(next(iter(outputs), ""), "m or V (probe_output in runs.parquet)")
    sim_names = SimpleNamespace(
        probe_channels=Simulator.probe_channels,
        speed_channels=Simulator.speed_channels,
        keyphasor_shafts=Simulator.keyphasor_shafts,
        accel_channels=Simulator.accel_channels,
        probe_unit=unit,
    )
    groups = simulator_groups(sim_names)
    channels = []
    for group, (names, units) in groups.items():
        for name, unit in zip(names, units, strict=True):
            channels.append({"name": name, "group": group, "unit": unit})
    return {
        "layout": LAYOUT,
        "name": spec.name,
        "runs": spec.runs,
        "spec_source": spec.source,
        "spec": spec.text,
        "params_name": os.path.basename(params.path) if params.path else None,
        "params": params_text,
        "version": package_version(),
        "dtype": spec.dtype,
        "chunk_samples": spec.chunk_samples,
        "channels": channels,
        "classes": [c[0] for c in spec.classes],
    }


def _readme(header: dict) -> str:
    return (
        f"# {header['name']}: compander-sim dataset ({header['runs']} runs)\n\n"
        "Written by `compander-model dataset`. Read it without our code:\n\n"
        "```python\nimport pyarrow.parquet as pq, zarr\n"
        "runs = pq.read_table('runs.parquet').to_pandas()      # one row per run\n"
        "faults = pq.read_table('faults.parquet').to_pandas()  # one row per fault interval\n"
        "g = zarr.open_group('runs/000000.zarr', mode='r')     # probes (12, n), speeds (8, n), ...\n"
        "names = g.attrs['groups']['probes']['channels']\n```\n\n"
        "`dataset.json` holds the spec, the model parameter file and the channel table with units.\n"
    )


def _check_header(fs, root: str, header: dict) -> None:
    path = _join(root, "dataset.json")
    if fs.exists(path):
        old = json.loads(fs.cat_file(path))
        for key in ("layout", "spec", "params", "dtype", "chunk_samples"):
            if old.get(key) != header.get(key):
                raise DatasetError(
                    f"{root}: holds another dataset ({key} differs); use a new --out or delete the old one"
                )
        if old.get("version") != header["version"]:
            raise DatasetError(
                f"{root}: written by version {old.get('version')}, this is {header['version']}: use a new --out"
            )
        return
    if fs.exists(root) and fs.ls(root, detail=False):
        raise DatasetError(f"{root}: exists, is not empty and is not a dataset")
    fs.makedirs(root, exist_ok=True)
    _write_atomic(fs, _join(root, "README.md"), _readme(header).encode())
    _write_atomic(fs, path, json.dumps(header, indent=1).encode())


def done_runs(fs, root: str) -> set[int]:
    """Indices of the runs with a completion marker."""
    folder = _join(root, "done")
    if not fs.exists(folder):
        return set()
    out = set()
    for p in fs.ls(folder, detail=False):
        base = p.rstrip("/").rsplit("/", 1)[-1]
        if base.endswith(".json") and base[:-5].isdigit():
            out.add(int(base[:-5]))
    return out


def write_labels(fs, root: str, n_runs: int) -> tuple[int, int]:
    """runs.parquet and faults.parquet from every marker; returns (ok, failed) counts."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    runs, faults = [], []
    for i in sorted(done_runs(fs, root)):
        if i >= n_runs:
            continue
        rows = json.loads(fs.cat_file(_join(root, "done", f"{run_name(i)}.json")))
        runs.append(rows["run"])
        faults.extend(rows["faults"])
    run_types = {
        "run": pa.int64(),
        "seed": pa.uint64(),
        "n_samples": pa.int64(),
        "n_faults": pa.int64(),
        "error": pa.string(),
        "speed_hz": pa.float64(),
        "residual_imbalance": pa.float64(),
        "noise_ar_coefficients": pa.string(),
    }
    fault_fields = [
        ("run", pa.int64()),
        ("fault", pa.int64()),
        ("kind", pa.string()),
        ("target", pa.string()),
        ("label", pa.string()),
        ("onset_s", pa.float64()),
        ("clear_s", pa.float64()),
        ("start_index", pa.int64()),
        ("stop_index", pa.int64()),
        ("params", pa.string()),
    ]
    if runs:
        cols = {k: [r[k] for r in runs] for k in runs[0]}
        table = pa.table({k: pa.array(v, type=run_types.get(k)) for k, v in cols.items()})
    else:
        table = pa.table({"run": pa.array([], pa.int64())})
    ftable = pa.table({k: pa.array([f[k] for f in faults], type=t) for k, t in fault_fields})
    # flat columns of the fault parameters, e.g. param_amount_kg_m (null where the kind has no such parameter)
    names = sorted({k for f in faults for k in json.loads(f["params"])})
    for k in names:
        values = [json.loads(f["params"]).get(k) for f in faults]
        ftable = ftable.append_column(f"param_{k}", pa.array(values, pa.float64()))
    for name, t in (("runs.parquet", table), ("faults.parquet", ftable)):
        buf = pa.BufferOutputStream()
        pq.write_table(t, buf)
        _write_atomic(fs, _join(root, name), buf.getvalue().to_pybytes())
    ok = sum(r["status"] == "ok" for r in runs)
    return ok, len(runs) - ok


LOCAL_WORKER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.admin.system-monitor.interval": "2s",
}
"""Background work of the embedded cluster, cut to what a batch of long tasks needs. The workers' statistical
profiler costs ~8 % of a run's CPU (measured): off. The event-loop tick (20 ms; it only detects a blocked loop),
the memory monitor (100 ms; spilling is not used: a run holds one chunk) and the system monitor (500 ms) made an
idle worker use 50 ms of CPU a second and the scheduler 53 ms; with these intervals 6 and 10 ms (measured
2026-12-16, this machine)."""

MALLOC_THRESHOLD_BYTES = 64 << 20
"""glibc mmap and trim thresholds of the embedded workers. Dask's nanny sets MALLOC_TRIM_THRESHOLD_=65536, which
freezes glibc's mmap threshold at 128 KiB and trims every freed heap top: every block's arrays (~0.5 MB) were then
fresh pages, faulted and zeroed each time. With the mmap threshold alone raised a run still cost 1.1-1.2x its CPU
in a worker (the run executes in a worker thread, whose malloc arena the 64 KiB trim threshold shrinks after each
block: 3-15x the page faults), with both raised the same CPU as in one process (measured side by side, 2026-12-16).
For an external cluster start the workers with MALLOC_MMAP_THRESHOLD_=67108864 MALLOC_TRIM_THRESHOLD_=67108864."""


def _worker_environ() -> dict:
    import dask
    import distributed  # noqa: F401 - loads distributed's config defaults (the nanny's environment)

    key = "distributed.nanny.pre-spawn-environ"
    env = dict(dask.config.get(key, default={}) or {})
    env["MALLOC_MMAP_THRESHOLD_"] = env["MALLOC_TRIM_THRESHOLD_"] = MALLOC_THRESHOLD_BYTES
    return {key: env}


class _Progress:
    """runs done/total, simulated seconds per wall second and ETA; tqdm on a TTY, silent otherwise."""

    def __init__(self, total: int, initial: int, enabled: bool):
        self.bar = None
        self.t0, self.sim_s = time.perf_counter(), 0.0
        if enabled:
            try:
                from tqdm import tqdm

                self.bar = tqdm(total=total, initial=initial, unit="run", file=sys.stderr, dynamic_ncols=True)
            except ImportError:
                self.bar = None

    def update(self, rows: dict) -> None:
        self.sim_s += rows["run"]["duration_s"]
        if self.bar is not None:
            rate = self.sim_s / max(time.perf_counter() - self.t0, 1e-9)
            self.bar.set_postfix_str(f"{rate:.0f}x real time", refresh=False)
            self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def run_dataset(
    spec_path: str,
    out: str,
    scheduler: str | None = None,
    workers: int | None = None,
    progress: bool | None = None,
) -> dict:
    """Run every missing run of the spec on Dask; returns counts and timings."""
    from .params import load_parameters
    from .spec import SpecError, check_all, load_spec

    spec = load_spec(spec_path)
    _deps()
    import dask
    from dask.distributed import Client, LocalCluster, as_completed

    params_file = spec.params_path
    if params_file is not None and not os.path.isabs(params_file):
        params_file = os.path.join(os.path.dirname(os.path.abspath(spec_path)), params_file)
    params = load_parameters(params_file)
    params_text = Path(params.path).read_text(encoding="utf-8")
    try:
        scenarios = check_all(spec, params)
    except SpecError as exc:
        raise SpecError(f"{spec_path}: {exc}") from None
    if "://" not in out:
        out = os.path.abspath(out)  # workers (maybe on other hosts) must see the same path
    fs, root = _fs(out)
    _check_header(fs, root, _header(spec, params, params_text))
    done = done_runs(fs, root)
    todo = [i for i in range(spec.runs) if i not in done]
    stats: dict[str, Any] = {"runs": spec.runs, "skipped": len(done & set(range(spec.runs))), "ran": 0, "wall_s": 0.0}
    t0 = time.perf_counter()
    if todo:
        cluster = None
        if scheduler is None:
            n = workers or os.cpu_count() or 1
            with dask.config.set(LOCAL_WORKER_CONFIG | _worker_environ()):
                cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0")
        client = Client(scheduler if scheduler is not None else cluster, set_as_default=False)
        stats["startup_s"] = time.perf_counter() - t0
        try:
            token = hashlib.sha256((spec.text + out).encode()).hexdigest()[:12]
            tasks = [
                RunTask(i, scenarios[i][0], scenarios[i][1], out, spec.dtype, spec.chunk_samples, params_text,
                        os.path.basename(params.path))
                for i in todo
            ]  # fmt: skip
            keys = [f"compander-run-{token}-{run_name(t.index)}" for t in tasks]
            cpu0 = client.run(time.process_time)
            client_cpu0 = time.process_time()
            futures = client.map(run_task, tasks, key=keys, retries=1)
            bar = _Progress(spec.runs, stats["skipped"], sys.stderr.isatty() if progress is None else progress)
            stats["lost"] = []
            try:
                for fut in as_completed(futures, loop=client.loop):
                    try:
                        rows = fut.result()
                    except Exception as exc:
                        stats["lost"].append(f"{fut.key}: {type(exc).__name__}: {exc}")
                        continue
                    bar.update(rows)
                    stats.setdefault("arrivals", []).append((time.perf_counter() - t0, rows["run"]["wall_s"]))
                    stats["ran"] += 1
                    stats["ran_sim_s"] = stats.get("ran_sim_s", 0.0) + rows["run"]["duration_s"]
            finally:
                bar.close()
            cpu1 = client.run(time.process_time)
            # CPU of the workers that lived through the run, and of this process (with a LocalCluster: the scheduler)
            stats["worker_cpu_s"] = sum(cpu1[w] - cpu0[w] for w in cpu1 if w in cpu0)
            stats["client_cpu_s"] = time.process_time() - client_cpu0
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    stats["wall_s"] = time.perf_counter() - t0
    stats["ok"], stats["failed"] = write_labels(fs, root, spec.runs)
    return stats


# ------------------------------------------------------------------------------------------ reading


@dataclass(frozen=True)
class Window:
    """A fixed-length window of one run: ``data`` (channels, length) and the faults active on it."""

    run: int
    start: int  # first sample (local index in the run)
    data: np.ndarray
    labels: tuple[str, ...]  # faults active on every sample of the window ("kind:target:primary")
    partial: bool  # some fault is active on only part of the window (an onset or clear inside it)
    cls: str


class Dataset:
    """A written dataset: ``info`` (dataset.json), ``runs`` and ``faults`` (pyarrow Tables), runs and windows."""

    def __init__(self, url: str):
        _deps()
        import pyarrow.parquet as pq

        self.url = url
        self.fs, self.root = _fs(url)
        try:
            self.info = json.loads(self.fs.cat_file(_join(self.root, "dataset.json")))
            with self.fs.open(_join(self.root, "runs.parquet"), "rb") as fh:
                self.runs = pq.read_table(fh)
            with self.fs.open(_join(self.root, "faults.parquet"), "rb") as fh:
                self.faults = pq.read_table(fh)
        except FileNotFoundError as exc:
            raise DatasetError(f"{url}: not a complete dataset ({exc})") from None
        if self.info.get("layout") != LAYOUT:
            raise DatasetError(f"{url}: layout {self.info.get('layout')!r} is not {LAYOUT!r}")

    def __len__(self) -> int:
        return self.runs.num_rows

    def ok_runs(self) -> list[int]:
        status = self.runs.column("status").to_pylist()
        return [r for r, s in zip(self.runs.column("run").to_pylist(), status, strict=True) if s == "ok"]

    def run(self, i: int):
        """Recording of run ``i`` (lazy: channel data read on slicing)."""
        return read_run(_join(self.url, "runs", f"{run_name(i)}.zarr"))

    def windows(
        self, length: int, step: int | None = None, groups=("probes",), runs=None, drop_partial: bool = False
    ) -> Iterator[Window]:
        """Fixed-length windows over the ok runs (or ``runs``), each read from disk when reached.

        ``groups`` are stacked along the channel axis (e.g. ("probes", "speeds")).
        """
        if int(length) < 1:
            raise DatasetError(f"length must be >= 1, got {length!r}")
        length = int(length)
        step = length if step is None else int(step)
        if step < 1:
            raise DatasetError(f"step must be >= 1, got {step!r}")
        classes = dict(zip(self.runs.column("run").to_pylist(), self.runs.column("class").to_pylist(), strict=True))
        for i in self.ok_runs() if runs is None else runs:
            rec = self.run(i)
            labels = rec.fault_labels
            for lo in range(0, rec.n - length + 1, step):
                mask = rec.fault_mask(lo, lo + length)
                full = mask.all(axis=1)
                partial = bool((mask.any(axis=1) & ~full).any())
                if drop_partial and partial:
                    continue
                data = np.concatenate([np.asarray(rec.groups[g].data[:, lo : lo + length]) for g in groups])
                yield Window(i, lo, data, tuple(lab for lab, f in zip(labels, full, strict=True) if f), partial,
                             classes.get(i, ""))  # fmt: skip


def open(url: str) -> Dataset:
    """Open a dataset written by ``compander-model dataset`` (a path or an fsspec URL)."""
    return Dataset(url)
