"""``compander-model dataset`` on a real Dask cluster: a ``dask scheduler`` and two ``dask worker`` processes on
127.0.0.1 started here. Bit-identity across worker counts, resume after SIGKILL of the client, a worker killed
mid-run, a failing run, and the output read with zarr + pyarrow only, equal to ``simulate`` bit for bit.

Runs are short (0.5 s at 5.12 kHz): none of these properties depends on the length or the rate.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from compander_model.faults import FAULT_KINDS

pytest.importorskip("dask.distributed", reason="the [dataset] extra is installed by tools/setup_venv.sh")
import pyarrow.parquet as pq
import zarr

PACKAGE_ROOT = Path(__file__).resolve().parents[2] / "compander_model"
DASK = str(Path(sys.executable).with_name("dask"))
N_RUNS = 16

SPEC = """
[dataset]
name = "test"
runs = 16
master_seed = 11
duration_s = 0.5
fs_hz = 5120
dtype = "float32"
chunk_samples = 1024

[run]
speed_hz = { uniform = [27.0, 29.997] }

[noise]
probe_white_m = { uniform = [1e-7, 3e-7] }
probe_ar_m = 2e-7
speed_white_rad_s = 0.01

[[setpoint_changes]]
at_s = 0.35
speed_hz = { grid = [28.0, 29.0] }

[[classes]]
name = "healthy"

[[classes]]
name = "imbalance"
[[classes.faults]]
kind = "imbalance"
target = { choice = ["bull_gear", "pinion1", "pinion2"] }
severity = { loguniform = [1e-5, 1e-4] }
onset_s = { uniform = [0.1, 0.2] }
clear_s = 0.3

[[classes]]
name = "two_faults"
[[classes.faults]]
kind = "tooth_width"
target = "bull_gear"
severity = { uniform = [80.0, 95.0] }
onset_s = 0.05
[[classes.faults]]
kind = "bearing"
target = { choice = ["pinion2_1", "pinion1_2"] }
severity = 0.5
params = { damping_factor = 2.0 }

[[classes]]
name = "unstable"
[[classes.faults]]
kind = "bearing"
target = "bull_gear_1"
severity = 1.0
params = { damping_factor = 0.01 }  # in range, but the bull-gear bearing then loses its damping: unstable
onset_s = 0.1
"""


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(PACKAGE_ROOT), env.get("PYTHONPATH")]))
    return env


def cli(*args, timeout=300, **kw):
    return subprocess.run(
        [sys.executable, "-m", "compander_model", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=_env(),
        stdin=subprocess.DEVNULL,
        **kw,
    )


def _wait_for_file(path: Path, proc, timeout=90.0) -> str:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if path.exists() and path.read_text().strip():
            return path.read_text()
        if proc.poll() is not None:
            raise RuntimeError(f"process exited with {proc.returncode}")
        time.sleep(0.1)
    raise TimeoutError(path)


class Cluster:
    """A dask scheduler and worker processes on 127.0.0.1 (each its own process group)."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.procs: list[subprocess.Popen] = []
        file = tmp / "scheduler.json"
        self.scheduler = self._start(
            [DASK, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard", "--scheduler-file", file],
            "scheduler",
        )
        self.address = json.loads(_wait_for_file(file, self.scheduler))["address"]
        self.workers = [self.add_worker(f"w{k}") for k in range(2)]
        self.wait_workers(2)

    def _start(self, cmd, name):
        log = open(self.tmp / f"{name}.log", "wb")
        p = subprocess.Popen(
            list(map(str, cmd)), stdout=log, stderr=subprocess.STDOUT, env=_env(), start_new_session=True
        )
        self.procs.append(p)
        return p

    def add_worker(self, name):
        cmd = [DASK, "worker", self.address, "--nworkers", "1", "--nthreads", "1", "--no-nanny", "--name", name]
        return self._start(cmd + ["--no-dashboard", "--local-directory", self.tmp / name], name)

    def wait_workers(self, n, timeout=120):
        from dask.distributed import Client

        with Client(self.address, timeout=60) as c:
            c.wait_for_workers(n, timeout=timeout)

    def n_workers(self) -> int:
        from dask.distributed import Client

        with Client(self.address, timeout=60) as c:
            return len(c.scheduler_info()["workers"])

    def stop(self):
        for p in reversed(self.procs):
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in self.procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    c = Cluster(tmp_path_factory.mktemp("dask"))
    try:
        yield c
    finally:
        c.stop()


@pytest.fixture(scope="module")
def spec_path(tmp_path_factory):
    p = tmp_path_factory.mktemp("spec") / "test.toml"
    p.write_text(SPEC)
    return p


@pytest.fixture(scope="module")
def two_workers(cluster, spec_path, tmp_path_factory):
    """The spec on the external cluster (2 workers)."""
    out = tmp_path_factory.mktemp("ds") / "two"
    proc = cli("dataset", spec_path, "--out", out, "--scheduler", cluster.address)
    assert proc.returncode == 0, proc.stderr
    return out, proc


def raw_run(out: Path, i: int) -> dict:
    """Every array of a stored run, read with zarr only."""
    g = zarr.open_group(str(out / "runs" / f"{i:06d}.zarr"), mode="r")
    return {name: a[...] for name, a in g.arrays()} | {"attrs": dict(g.attrs)}


def assert_same_dataset(a: Path, b: Path):
    ra, rb = pq.read_table(a / "runs.parquet"), pq.read_table(b / "runs.parquet")
    drop = ["wall_s", "cpu_s"]
    assert ra.drop_columns(drop).equals(rb.drop_columns(drop))
    assert pq.read_table(a / "faults.parquet").equals(pq.read_table(b / "faults.parquet"))
    for row in ra.to_pylist():
        if row["status"] != "ok":
            assert not (a / row["path"]).exists() and not (b / row["path"]).exists()
            continue
        x, y = raw_run(a, row["run"]), raw_run(b, row["run"])
        assert x.keys() == y.keys()
        for k in x:
            if k == "attrs":
                assert x[k] == y[k]
            else:
                assert x[k].dtype == y[k].dtype and x[k].tobytes() == y[k].tobytes(), (row["run"], k)


def test_dataset_on_two_workers(two_workers):
    out, proc = two_workers
    assert f"{N_RUNS} runs, 12 ok, 4 failed" in proc.stdout, proc.stdout
    assert "Traceback" not in proc.stderr
    runs = pq.read_table(out / "runs.parquet").to_pylist()
    assert [r["run"] for r in runs] == list(range(N_RUNS))
    assert [r["class"] for r in runs[:4]] == ["healthy", "imbalance", "two_faults", "unstable"]
    info = json.loads((out / "dataset.json").read_text())
    assert info["spec"] == SPEC and "rated_bull_gear_hz" in info["params"] and info["version"]
    assert {c["name"]: c["unit"] for c in info["channels"]}["pinion2_speed"] == "rad/s"
    seeds = [r["seed"] for r in runs]
    assert len(set(seeds)) == N_RUNS  # one noise seed per run, derived from (master seed, run index)


def test_failing_run_is_recorded_and_the_dataset_goes_on(two_workers):
    out, _ = two_workers
    runs = pq.read_table(out / "runs.parquet").to_pylist()
    failed = [r for r in runs if r["status"] == "failed"]
    assert [r["run"] for r in failed] == [3, 7, 11, 15]  # the class "unstable"
    assert all("UnstableModelError" in r["error"] and "unstable at" in r["error"] for r in failed)
    assert all(r["status"] == "ok" and r["error"] is None for r in runs if r["class"] != "unstable")
    assert not any((out / r["path"]).exists() for r in failed)  # no half-written run left


def test_one_worker_gives_the_same_bits(two_workers, spec_path, tmp_path):
    """The embedded LocalCluster with one worker process, in this process: same arrays and labels."""
    from compander_model.dataset import run_dataset

    out = tmp_path / "one"
    stats = run_dataset(str(spec_path), str(out), workers=1, progress=False)
    assert stats["ok"] == 12 and stats["failed"] == 4
    assert_same_dataset(two_workers[0], out)


def test_read_without_project_code_equals_simulate(two_workers, tmp_path):
    """zarr + pyarrow only, against `compander-model simulate` given the run's label row: bit for bit."""
    out, _ = two_workers
    runs = pq.read_table(out / "runs.parquet").to_pylist()
    faults = pq.read_table(out / "faults.parquet").to_pylist()
    for i in (1, 2):  # one imbalance with a clear, one run with two faults
        row = runs[i]
        args = ["simulate", "--duration", row["duration_s"], "--fs", row["fs_hz"], "--seed", row["seed"]]
        args += ["--speed-hz", repr(row["speed_hz"]), "--dtype", "float32"]
        args += [
            "--noise-probe-m",
            repr(row["noise_probe_white_m"]),
            "--noise-probe-ar-m",
            repr(row["noise_probe_ar_m"]),
        ]
        args += ["--noise-speed-rad-s", repr(row["noise_speed_white_rad_s"])]
        args += ["--process-excitation", repr(row["process_excitation"])]
        args += ["--residual-imbalance", repr(row["residual_imbalance"])]
        for sp in json.loads(row["setpoint_changes"]):
            args += ["--setpoint", f"{sp['at_s']!r}:{sp['speed_hz']!r}"]
        for f in (f for f in faults if f["run"] == i):
            params = json.loads(f["params"])
            primary = FAULT_KINDS[f["kind"]].primary  # the positional value; the others as key=value
            rest = ":".join(f"{k}={v!r}" for k, v in params.items() if k != primary)
            text = f"{f['kind']}:{f['target']}:{params[primary]!r}" + (f":{rest}" if rest else "")
            args += ["--fault", text, "--fault-at", repr(f["onset_s"])]
            if f["clear_s"] is not None:
                args += ["--fault-until", repr(f["clear_s"])]
        npz = tmp_path / f"run{i}.npz"
        proc = cli(*args, "--out", npz)
        assert proc.returncode == 0, proc.stderr
        stored = raw_run(out, i)
        groups = stored["attrs"]["groups"]
        with np.load(npz) as z:
            for group, table in groups.items():
                for row_k, name in enumerate(table["channels"]):
                    assert stored[group][row_k].tobytes() == z[name].tobytes(), (i, name)
            assert stored["fault_mask"].tobytes() == z["fault_active_mask"].tobytes()
            for shaft in ("bull_gear", "pinion1", "pinion2"):
                for part in ("sample_index", "fraction"):
                    key = f"keyphasor_{shaft}_{part}"
                    assert stored[key].tobytes() == z[key].tobytes(), key
            assert z["pinion2_1_x"].dtype == np.float32


def test_resume_after_sigkill_of_the_client(two_workers, cluster, spec_path, tmp_path):
    out = tmp_path / "resumed"
    cmd = [sys.executable, "-m", "compander_model", "dataset", str(spec_path), "--out", str(out)]
    cmd += ["--scheduler", cluster.address]
    proc = subprocess.Popen(cmd, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    done = out / "done"
    end = time.monotonic() + 120
    while time.monotonic() < end and not (done.exists() and len(list(done.glob("*.json"))) >= 2):
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    killed_at = len(list(done.glob("*.json")))
    assert 2 <= killed_at < N_RUNS, killed_at
    assert not (out / "runs.parquet").exists()
    time.sleep(2.0)  # runs already on the workers may still finish: they are counted, never redone
    before = {p.name: p.stat().st_mtime_ns for p in done.glob("*.json")}
    again = cli("dataset", spec_path, "--out", out, "--scheduler", cluster.address)
    assert again.returncode == 0, again.stderr
    skipped = int(again.stdout.split("(skipped ")[1].split()[0])
    assert len(before) <= skipped < N_RUNS, again.stdout
    assert {p.name: p.stat().st_mtime_ns for p in done.glob("*.json") if p.name in before} == before
    assert sorted(p.name for p in done.glob("*.json")) == [f"{i:06d}.json" for i in range(N_RUNS)]
    assert_same_dataset(two_workers[0], out)


def test_worker_killed_mid_run(two_workers, cluster, spec_path, tmp_path):
    """A third worker joins and is SIGKILLed while runs are in flight: Dask reruns its runs elsewhere."""
    extra = cluster.add_worker("victim")
    cluster.wait_workers(3)
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "compander_model", "dataset", str(spec_path), "--out", str(out)]
    proc = subprocess.Popen(
        cmd + ["--scheduler", cluster.address], env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    from dask.distributed import Client

    with Client(cluster.address, timeout=60) as c:
        victim = next(a for a, w in c.scheduler_info()["workers"].items() if w["name"] == "victim")
        end = time.monotonic() + 120
        busy = []
        while time.monotonic() < end and not busy:  # the victim is running one of our runs
            busy = [k for k in c.processing().get(victim, ()) if "compander-run" in str(k)]
            time.sleep(0.01)
        assert busy, "the extra worker never got a run"
        os.killpg(extra.pid, signal.SIGKILL)
        extra.wait()
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr
    assert f"{N_RUNS} runs, 12 ok, 4 failed" in stdout
    assert cluster.n_workers() == 2
    assert_same_dataset(two_workers[0], out)


def test_windows_with_labels(two_workers):
    from compander_model import dataset

    ds = dataset.open(str(two_workers[0]))
    assert len(ds) == N_RUNS and ds.ok_runs() == [i for i in range(N_RUNS) if i % 4 != 3]
    wins = list(ds.windows(512, groups=("probes", "speeds"), runs=[1]))
    assert len(wins) == 2560 // 512
    assert all(w.data.shape == (20, 512) and w.data.dtype == np.float32 for w in wins)
    rec = ds.run(1)
    (fault,) = rec.faults
    assert fault.stop_index == round(0.3 * 5120)
    for w in wins:
        inside = fault.start_index <= w.start and w.start + 512 <= fault.stop_index
        outside = w.start + 512 <= fault.start_index or w.start >= fault.stop_index
        assert w.labels == ((fault.label,) if inside else ())
        assert w.partial == (not inside and not outside)
        np.testing.assert_array_equal(w.data[:12], rec.groups["probes"].data[:, w.start : w.start + 512])


def test_runs_to_an_fsspec_url():
    """A worker's run, marker and the label tables through an fsspec URL (memory://: an object store stand-in)."""
    from compander_model.dataset import RunTask, _fs, run_task, write_labels
    from compander_model.params import load_parameters
    from compander_model.recording import read_run
    from compander_model.spec import check_all, parse_spec

    params = load_parameters()
    spec = parse_spec(SPEC.replace("runs = 16", "runs = 2"))
    text = Path(params.path).read_text()
    url = f"memory://compander-test-{os.getpid()}"
    for i, (cls, sc) in enumerate(check_all(spec, params)):
        assert run_task(RunTask(i, cls, sc, url, "float32", 1024, text, "compander.toml"))["run"]["status"] == "ok"
    fs, root = _fs(url)
    assert write_labels(fs, root, 2) == (2, 0)
    rec = read_run(f"{url}/runs/000001.zarr")
    assert rec.n == 2560 and rec.fault_labels[0].startswith("imbalance:")
    assert fs.exists(f"{root}/runs.parquet") and fs.exists(f"{root}/done/000001.json")
    fs.rm(root, recursive=True)
