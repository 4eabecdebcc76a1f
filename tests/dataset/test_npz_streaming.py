"""`compander-model simulate --out FILE.npz` streams: bounded memory whatever the duration, the same bytes."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np

PACKAGE_ROOT = Path(__file__).resolve().parents[2] / "compander_model"
TIME = Path("/usr/bin/time")


def simulate(*args, timed=False):
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(PACKAGE_ROOT), env.get("PYTHONPATH")]))
    cmd = [sys.executable, "-m", "compander_model", "simulate", *map(str, args)]
    if timed:
        cmd = [str(TIME), "-v", *cmd]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env, stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc


def max_rss_mb(proc) -> float:
    return int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", proc.stderr).group(1)) / 1024.0


def test_npz_memory_does_not_grow_with_the_duration(tmp_path):
    """6 s and 24 s at 25.6 kHz, float64: the .npz grows by ~110 MB, the peak RSS by far less (it used to hold
    every channel: ~6.3 MB per simulated second). Below ~6 s the peak still rises with the caches' warm-up."""
    sizes, rss = {}, {}
    for duration in (6, 24):
        out = tmp_path / f"run{duration}.npz"
        proc = simulate("--duration", duration, "--noise-probe-m", 2e-7, "--out", out, timed=True)
        sizes[duration], rss[duration] = out.stat().st_size / 1e6, max_rss_mb(proc)
    grown = sizes[24] - sizes[6]
    assert grown > 100.0, sizes
    assert rss[24] - rss[6] < 0.15 * grown, (rss, sizes)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run24.npz", "run6.npz"]  # no spool left behind


def test_streamed_npz_equals_the_stored_run_and_np_load_reads_it(tmp_path):
    """The same run as .npz (streamed, several write blocks per member) and as RUN.zarr: identical channels; the
    file is a plain zip of .npy members (what np.savez writes)."""
    from compander_model.recording import read_run

    from compander_model import recording

    args = ["--duration", 0.3, "--fs", 5120, "--fault", "imbalance:pinion2:2.6e-5", "--fault-at", 0.1]
    args += ["--dtype", "float32", "--noise-probe-m", 1e-7]
    simulate(*args, "--out", tmp_path / "a.npz")
    simulate(*args, "--out", tmp_path / "a.zarr")
    rec = read_run(str(tmp_path / "a.zarr"))
    with zipfile.ZipFile(tmp_path / "a.npz") as zf:
        assert all(i.compress_type == zipfile.ZIP_STORED for i in zf.infolist())
    with np.load(tmp_path / "a.npz") as z:
        for name, samples in rec.channels.items():
            assert z[name].dtype == np.float32 and z[name].tobytes() == np.asarray(samples).tobytes(), name
        assert z["fault_active_mask"].tobytes() == rec.fault_mask().tobytes()
        assert np.array_equal(z["t"], np.arange(rec.n) / 5120.0)
        arrays = dict(z)
    # the member-by-member writer with blocks much smaller than a member gives the same bytes
    small = tmp_path / "small.npz"
    old = recording.NPZ_BLOCK_BYTES
    try:
        recording.NPZ_BLOCK_BYTES = 1000
        recording.write_npz(str(small), list(arrays.items()))
        lazy = rec.npz_members()
        recording.write_npz(str(tmp_path / "lazy.npz"), lazy)
    finally:
        recording.NPZ_BLOCK_BYTES = old
    for path in (small, tmp_path / "lazy.npz"):
        with np.load(path) as z:
            assert sorted(z.files) == sorted(arrays)
            for k, v in arrays.items():
                assert z[k].dtype == v.dtype and z[k].shape == v.shape and z[k].tobytes() == v.tobytes(), k
