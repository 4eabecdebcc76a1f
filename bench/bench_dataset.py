"""Dataset benchmarks (run by hand; `source tools/ros_env.sh` first). Both measured side by side in one run.

    python bench/bench_dataset.py memory [--duration 3600 --formats zarr,npz,dataset]  # peak RSS of one long run
    python bench/bench_dataset.py throughput [--runs 8 --duration 60 --order loop,1,2] [--spec SPEC.toml]
    python bench/bench_dataset.py bound  # the fastest any implementation could be on this machine

memory: `/usr/bin/time -v compander-model simulate --duration 3600 --fs 25600 --dtype float32 --out RUN.zarr`
  (the run loop and writer every dataset worker uses), then the same to RUN.npz (streamed through per-channel spool
  files: needs about twice the .npz size of free disk while it runs), default dataset noise; prints the maximum resident
  set size and the wall time. Also the same as a one-run `compander-model dataset` (worker processes included in the
  children's peak RSS that time -v reports).

throughput: the same runs (default noise + process excitation, float32 to disk) three ways, one after the other:
  a single-process loop (run_task in this process), `dataset` with 1 worker and with 2 workers (LocalCluster);
  prints simulated seconds per wall second (x real time) of each and their ratios, the CPU of every process
  (getrusage of this process and of the reaped cluster processes: start-up, imports, scheduler, workers) next to
  the CPU of the runs themselves, the cluster start-up and the steady-state scheduler overhead per run; then one
  run's CPU per simulated second part by part (stepping, process excitation, measurement noise, Zarr) with the
  floor of each: the Gaussian draws alone, the driven stepper's two BLAS products alone (free response float64,
  in-chunk Toeplitz float32, block by block as a run does them), the same bytes written as plain files.
  --spec runs a given spec file instead (e.g. specs/balanced_classification.toml: its own runs, durations and
  noise; --runs and --duration are then ignored; no breakdown).

bound: a lower bound on the CPU per simulated second of ANY implementation of the default noisy run on this machine,
  from the work every exact run must do, each part at the best rate measured here: its Gaussian draws (process-noise
  rank + noisy channels a sample) at the fastest generator importable (numpy's; Intel MKL's vectorised inverse-CDF
  when `mkl_random` happens to be installed: it is no dependency of the project), the noise-driven recursion's
  multiply-adds in the cheapest exact realisation we know (modal coordinates, trapezoidal noise factor) at this core's
  float32 GEMM peak (1024^3 sgemm), the output bytes written uncompressed to the page cache. Everything else (mesh
  excitation, ARMA filter, keyphasor, faults, compression, Python) counted as zero.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
NOISE = {"probe_white_m": 0.2e-6, "probe_ar_m": 0.3e-6, "speed_white_rad_s": 0.01}
"""'Default noise' of these benchmarks: white + AR on the probes, white on the speeds (the README example)."""


def spec_text(runs: int, duration: float, fs: float = 25600.0) -> str:
    noise = "\n".join(f"{k} = {v!r}" for k, v in NOISE.items())
    return f"""
[dataset]
runs = {runs}
master_seed = 1
duration_s = {duration}
fs_hz = {fs}
dtype = "float32"

[noise]
{noise}

[[classes]]
name = "healthy"

[[classes]]
name = "imbalance"
faults = [{{ kind = "imbalance", target = "pinion2", severity = 2.63e-5, onset_s = {duration / 2} }}]
"""


def time_v(cmd: list[str]) -> tuple[float, float]:
    """(max RSS MB, wall s) of cmd under /usr/bin/time -v."""
    proc = subprocess.run(["/usr/bin/time", "-v", *cmd], capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(proc.stderr[-2000:])
    rss_kb = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", proc.stderr).group(1))
    wall = re.search(r"Elapsed \(wall clock\) time \(h:mm:ss or m:ss\): (\S+)", proc.stderr).group(1)
    parts = [float(p) for p in wall.split(":")]
    seconds = sum(p * 60**k for k, p in enumerate(reversed(parts)))
    return rss_kb / 1024.0, seconds


def memory(args) -> None:
    tmp = Path(tempfile.mkdtemp(prefix="bench_dataset_", dir=args.tmp))
    try:
        noise = ["--noise-probe-m", "2e-7", "--noise-probe-ar-m", "3e-7", "--noise-speed-rad-s", "0.01"]
        cmd = [sys.executable, "-m", "compander_model", "simulate", "--duration", str(args.duration), "--fs", "25600"]
        cmd += ["--dtype", "float32", *noise]
        for fmt in args.formats.split(","):
            if fmt == "dataset":
                spec = tmp / "one.toml"
                spec.write_text(spec_text(1, args.duration))
                ds = [sys.executable, "-m", "compander_model", "dataset", str(spec), "--out", str(tmp / "ds")]
                rss, wall = time_v([*ds, "--workers", "1", "--no-progress"])
                print(
                    f"dataset, one run of {args.duration:g} s, 1 worker: max RSS (largest process) {rss:.0f} MB, "
                    f"wall {wall:.0f} s"
                )
                continue
            out = tmp / f"run.{fmt}"
            rss, wall = time_v([*cmd, "--out", str(out)])
            files = [out] if out.is_file() else [f for f in out.rglob("*") if f.is_file()]
            size = sum(f.stat().st_size for f in files) / 1e9
            print(
                f"simulate --duration {args.duration:g} --fs 25600 float32 -> RUN.{fmt}: max RSS {rss:.0f} MB, "
                f"wall {wall:.0f} s ({args.duration / wall:.0f}x real time), {size:.2f} GB on disk"
            )
            shutil.rmtree(out, ignore_errors=True) if out.is_dir() else out.unlink()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _cpu_children() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _cpu_self() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def throughput(args) -> None:
    from compander_model.dataset import RunTask, run_dataset, run_task
    from compander_model.params import load_parameters
    from compander_model.spec import check_all, parse_spec

    tmp = Path(tempfile.mkdtemp(prefix="bench_dataset_", dir=args.tmp))
    try:
        text = Path(args.spec).read_text() if args.spec else spec_text(args.runs, args.duration)
        (tmp / "spec.toml").write_text(text)
        params = load_parameters()
        ptext = Path(params.path).read_text()
        spec = parse_spec(text)
        scenarios = check_all(spec, params)
        sim_s = sum(sc.duration_s for _, sc in scenarios)
        rows = []
        for k, what in enumerate(args.order.split(",")):
            out = tmp / f"out{k}"
            load0 = os.getloadavg()[0]
            t0, c0, k0 = time.perf_counter(), _cpu_self(), _cpu_children()
            stats: dict = {}
            if what == "loop":
                runs = [
                    run_task(RunTask(i, cls, sc, str(out), spec.dtype, spec.chunk_samples, ptext, "x"))["run"]
                    for i, (cls, sc) in enumerate(scenarios)
                ]
                name = "single-process loop"
            else:
                n = int(what)
                stats = run_dataset(str(tmp / "spec.toml"), str(out), workers=n, progress=False)
                runs = [json.loads(p.read_text())["run"] for p in sorted((out / "done").glob("*.json"))]
                name = f"dataset, {n} worker{'s' if n > 1 else ''}"
            wall = time.perf_counter() - t0
            # CPU of everything: this process (loop, or client + scheduler) and the reaped cluster processes
            cpu = (_cpu_self() - c0) + (_cpu_children() - k0)
            rows.append((name, wall, cpu, sum(r["cpu_s"] for r in runs), stats, load0, os.getloadavg()[0]))
            shutil.rmtree(out, ignore_errors=True)
        if args.spec:
            print(f"{args.spec}: {len(scenarios)} runs, {sim_s:g} simulated s, {spec.dtype} to disk, side by side:")
        else:
            print(f"{args.runs} runs x {args.duration:g} s at 25.6 kHz, float32 to disk, noise {NOISE} + process")
            print("excitation at the parameter file's levels, side by side in one run:")
        print("  wall depends on the others' load; CPU = all processes (loop, or client + scheduler + nannies +")
        print("  workers, cluster start-up included); 'runs' = the CPU of the runs themselves (their processes)")
        loop_wall = next((w for n, w, *_ in rows if n.startswith("single")), None)
        for name, wall, cpu, runs_cpu, stats, l0, l1 in rows:
            extra = f" ({loop_wall / wall:.2f}x the loop)" if loop_wall else ""
            print(
                f"  {name:<22} wall {wall:7.1f} s = {sim_s / wall:5.0f}x real time{extra}; CPU {cpu:6.1f} s "
                f"(runs {runs_cpu:6.1f} s, rest {cpu - runs_cpu:5.1f} s) = {sim_s / cpu:4.0f} sim s per CPU s; "
                f"load {l0:.1f}->{l1:.1f}"
            )
            if stats:
                arr = sorted(stats["arrivals"])
                n = int(name.split()[1])
                span = arr[-1][0] - arr[min(n, len(arr)) - 1][0]
                steady = (span * n - sum(w for _, w in arr[n:])) / max(len(arr) - n, 1)
                print(
                    f"    cluster start-up {stats['startup_s']:.1f} s wall; scheduler + client CPU "
                    f"{stats['client_cpu_s']:.2f} s; steady-state overhead per run (after each worker's first) "
                    f"{steady * 1e3:.0f} ms wall"
                )
        one = [r for r in rows if r[0] == "dataset, 1 worker"]
        two = [r for r in rows if r[0] == "dataset, 2 workers"]
        if one and two:
            print(
                f"  2 workers vs 1: wall {one[0][1] / two[0][1]:.2f}x; CPU {two[0][2] / one[0][2]:.2f}x the 1-worker "
                f"CPU (the work does not grow with the workers when this is ~1; the wall ratio reaches ~2 only on "
                f"2 free cores)"
            )
        if not args.spec:  # the breakdown is of the default noisy run
            breakdown(scenarios[0][1], params, tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


class _NullSink:
    def append(self, arrays, events=()) -> None:
        pass


class _KeepSink:
    def __init__(self):
        self.blocks = []

    def append(self, arrays, events=()) -> None:
        self.blocks.append(({k: v.astype(np.float32) for k, v in arrays.items()}, events))


def _best(fn, repeats: int = 3) -> float:
    best = np.inf
    for _ in range(repeats):
        c0 = time.process_time()
        fn()
        best = min(best, time.process_time() - c0)
    return best


def breakdown(sc, params, tmp: Path) -> None:
    """What one run costs, CPU ms per simulated second, part by part (best of 3), and the floor of each part."""
    import dataclasses

    from compander_model.noise import NoiseGenerator
    from compander_model.recording import RunWriter, simulator_groups
    from compander_model.scenario import make_simulator, run_scenario

    dur = sc.duration_s
    bare = dataclasses.replace(sc, noise=None, process_excitation=0.0)
    process = dataclasses.replace(sc, noise=None)
    cases = (
        ("stepping + sensors (no noise at all)", bare),
        ("+ process excitation", process),
        ("+ measurement noise", sc),
    )
    cost = {name: np.inf for name, _ in cases}
    print(f"  one {dur:g} s run ({sc.faults[0].spec.kind if sc.faults else 'healthy'}), CPU ms per simulated s:")
    for _ in range(3):  # the cases interleaved, best of 3 each: the differences below see the same load
        for name, case in cases:
            c0 = time.process_time()
            sim = make_simulator(case, params)  # the run's set-up counts, as in a dataset worker
            run_scenario(case, params, _NullSink(), sim=sim)
            cost[name] = min(cost[name], (time.process_time() - c0) / dur * 1e3)
            if case is process:
                driven = sim
    rank = driven._ranks[1]
    keep = _KeepSink()
    sim = make_simulator(sc, params)
    run_scenario(sc, params, keep, sim=sim)
    groups = simulator_groups(sim)

    def write(k=[0]):  # noqa: B006 - a counter
        k[0] += 1
        w = RunWriter(str(tmp / f"w{k[0]}.zarr"), sc.fs_hz, groups, sc.n_total, "float32")
        for arrays, events in keep.blocks:
            w.append(arrays, events)
        w.close([], sim.keyphasor_shafts)

    cost["+ float32 Zarr writing"] = _best(write) / dur * 1e3
    first, first_events = keep.blocks[0]
    first_n = next(iter(first.values())).shape[1]

    def write_short(k=[0]):  # noqa: B006 - a counter
        k[0] += 1  # the cost of a run as such: a run of one block (group, 11 arrays, chunks, attributes)
        w = RunWriter(str(tmp / f"s{k[0]}.zarr"), sc.fs_hz, groups, first_n, "float32")
        w.append(first, first_events)
        w.close([], sim.keyphasor_shafts)

    per_run_ms = _best(write_short, 5) * 1e3
    fs = int(sc.fs_hz)
    rng = np.random.Generator(np.random.SFC64(1))
    draw_process = _best(lambda: rng.standard_normal((fs, rank), dtype=np.float32)) * 1e3
    noisy = sum(len(groups[g][0]) for g in ("probes", "speeds"))
    # the measurement noise block by block as a run draws it (one call of fs samples costs ~1.3x more here: its
    # buffers leave the cache), into the generator's kept buffers, one (block, channels) draw per group
    blocks = max(1, fs // sc.block_n)
    per_s = 1e3 * fs / (blocks * sc.block_n)
    bufs = [np.empty((sc.block_n, len(groups[g][0])), np.float32) for g in ("probes", "speeds")]
    draw_noise = _best(lambda: [rng.standard_normal(dtype=np.float32, out=b) for _ in range(blocks) for b in bufs])
    draw_noise *= per_s
    gen = NoiseGenerator(sc.noise, len(groups["probes"][0]), len(groups["speeds"][0]), seed=1)
    measurement = _best(lambda: [(gen.probe(sc.block_n), gen.speed(sc.block_n)) for _ in range(blocks)]) * per_s
    raw = sum(len(c) for c, _ in groups.values()) * fs * 4
    free_ms, toeplitz_ms = _products(driven._disc, fs, sc.block_n)
    raw_ms = _raw_write(keep.blocks, tmp) / dur * 1e3
    bare_cost = cost[cases[0][0]]
    parts = [
        ("stepping + sensors", bare_cost, f"deterministic stepping; with process excitation its free-response "
         f"product alone (float64 BLAS) {free_ms:.1f} ms"),
        ("process excitation", cost[cases[1][0]] - bare_cost, f"its draws alone: {rank} normals a sample, "
         f"{draw_process:.1f} ms; the in-chunk Toeplitz product alone (float32 BLAS) {toeplitz_ms:.1f} ms"),
        ("measurement noise", cost[cases[2][0]] - cost[cases[1][0]], f"the generator alone {measurement:.1f} ms, "
         f"of which draws ({noisy} normals a sample) {draw_noise:.1f} ms, the rest its ARMA filter; both block by "
         f"block"),
        ("float32 Zarr writing", cost["+ float32 Zarr writing"], f"{raw / 1e6:.1f} MB a simulated s; the same "
         f"bytes as plain files, uncompressed, {raw_ms:.1f} ms; {per_run_ms:.1f} ms a run as such (a run of "
         f"{first_n / sc.fs_hz:g} s)"),
    ]  # fmt: skip
    for name, ms, floor in parts:
        print(f"    {name:<22} {ms:6.1f} ms   ({floor})")
    total = sum(p[1] for p in parts)
    floors = draw_process + toeplitz_ms + free_ms + draw_noise + raw_ms
    print(
        f"    total {total:.1f} ms per simulated s = {1e3 / total:.0f}x real time a core; 400x aggregate on 2 cores "
        f"needs <= 5.0 ms a core, below the process-excitation draws alone ({draw_process:.1f} ms); the floors "
        f"above (all draws, the two BLAS products, plain file writes) add up to {floors:.1f} ms = "
        f"{2e3 / floors:.0f}x on 2 cores"
    )


def _products(disc, fs: int, block_n: int) -> tuple[float, float]:
    """CPU ms per simulated s of the driven stepper's two BLAS products alone, block by block as a run does them: the
    free response (chunk starts x the output table, float64) and the in-chunk Toeplitz product of the inputs
    (float32)."""
    chunks, blocks = block_n // disc.chunk, max(1, fs // block_n)
    starts = np.random.default_rng(0).standard_normal((chunks, disc.n_state))
    toeplitz = disc._toeplitz.astype(np.float32)
    flat = np.random.default_rng(1).standard_normal((chunks, toeplitz.shape[0]), dtype=np.float32)

    def free():
        for _ in range(blocks):
            starts @ disc.table

    def forced():
        for _ in range(blocks):
            flat @ toeplitz

    from compander_model._blas import single_thread

    scale = 1e3 * fs / (blocks * chunks * disc.chunk)
    with single_thread():  # as a run steps (Simulator.advance): threaded BLAS here is 10-20x slower under load
        return _best(free) * scale, _best(forced) * scale


def _raw_write(blocks, tmp: Path) -> float:
    """CPU s to write the blocks' float32 bytes as one plain file per group (the kernel's share of any writer)."""

    def write():
        for name in blocks[0][0]:
            with open(tmp / f"raw_{name}", "wb") as f:
                for arrays, _ in blocks:
                    f.write(np.ascontiguousarray(arrays[name], np.float32).tobytes())

    return _best(write)


def bound(args) -> None:
    from compander_model.params import load_parameters
    from compander_model.recording import simulator_groups
    from compander_model.scenario import make_simulator
    from compander_model.spec import check_all, parse_spec

    params = load_parameters()
    sc = check_all(parse_spec(spec_text(1, 1.0)), params)[0][1]
    sim = make_simulator(sc, params)
    disc, (_, rank) = sim._discretization()
    groups = simulator_groups(sim)
    fs = int(sc.fs_hz)
    noisy = sum(len(groups[g][0]) for g in ("probes", "speeds"))  # the channels with measurement noise
    channels = sum(len(c) for c, _ in groups.values())
    modes = disc._modal.lam_group.size if disc._modal is not None else disc.n_state // 2
    lti_out = channels - len(groups["keyphasor_pulse"][0])
    # per sample, in the cheapest exact realisation we know (modal, noise factor trapezoidal: mode i driven by the
    # inputs j <= i only): the modes' increments (2 real MACs a complex-by-real product), their update (4 MACs
    # each), each LTI output's noise-driven part from the modes' real and imaginary parts (2 MACs a mode)
    factor = sum(min(i + 1, rank) for i in range(modes))  # non-zero complex entries of a (modes x rank) trapezoid
    macs = 2 * factor + modes * 4 + lti_out * modes * 2
    n_draws = (rank + noisy) * fs
    rng = np.random.Generator(np.random.SFC64(1))
    draws = {"numpy SFC64 float32 ziggurat": _best(lambda: rng.standard_normal(n_draws, dtype=np.float32), 7)}
    try:
        import mkl_random  # not a dependency: measured when present

        st = mkl_random.MKLRandomState(1, brng="PHILOX4X32X10")
        draws["Intel MKL Philox ICDF (mkl_random)"] = _best(lambda: st.standard_normal(n_draws, method="ICDF"), 7)
    except ImportError:
        pass
    a = np.ones((1024, 1024), np.float32)
    gflops = 2 * 1024**3 / _best(lambda: a @ a, 5) / 1e9
    buf = np.ones(channels * fs, np.float32)
    tmp = Path(tempfile.mkdtemp(prefix="bench_bound_", dir=args.tmp))

    def write():
        with open(tmp / "x.bin", "wb") as fh:
            fh.write(memoryview(buf))
        (tmp / "x.bin").unlink()

    try:
        write_ms = _best(write, 7) * 1e3
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    step_ms = 2 * macs * fs / (gflops * 1e9) * 1e3
    print(f"one simulated second at {fs} Hz, default noise + process excitation (load {os.getloadavg()[0]:.1f}):")
    for name, s in draws.items():
        print(f"  {n_draws / 1e6:.2f} M normals ({rank} process + {noisy} channels a sample), {name}: {s * 1e3:.2f} ms")
    print(
        f"  modal recursion ({modes} complex modes, {rank} inputs, {lti_out} outputs): {macs} MACs a sample at the "
        f"float32 GEMM peak {gflops:.0f} GFLOP/s: {step_ms:.2f} ms"
    )
    print(f"  {buf.nbytes / 1e6:.1f} MB float32 written uncompressed ({channels} channels): {write_ms:.2f} ms")
    best = min(draws.values()) * 1e3
    total = best + step_ms + write_ms
    print(
        f"  bound: {total:.2f} ms CPU per simulated s a core -> at most {1e3 / total:.0f}x a core, "
        f"{2e3 / total:.0f}x on 2 cores (400x needs <= 5.0 ms a core)"
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("what", choices=("memory", "throughput", "bound"))
    p.add_argument("--duration", type=float, default=None, help="s per run (memory 3600, throughput 10)")
    p.add_argument("--runs", type=int, default=8)
    p.add_argument("--spec", default=None, help="throughput: run this spec file instead of --runs x --duration")
    p.add_argument("--order", default="loop,1,2", help="throughput: what to run, in order (loop, 1, 2)")
    p.add_argument("--tmp", default=os.environ.get("TMPDIR", "/tmp"))
    p.add_argument("--formats", default="zarr,npz,dataset", help="memory: which outputs, in order")
    args = p.parse_args()
    if args.duration is None:
        args.duration = 3600.0 if args.what == "memory" else 60.0
    {"memory": memory, "throughput": throughput, "bound": bound}[args.what](args)


if __name__ == "__main__":
    main()
