"""RunWriter stores exactly what zarr's own synchronous API writes for the run layout, byte for byte, and a run
is complete only once closed. The writer takes shortcuts through zarr's asynchronous API (array metadata made
once per layout, chunks encoded by the arrays' codec pipelines); this reference is the plain way, as main wrote
it before (2026-12-16), so a zarr release that changes what those shortcuts give fails here."""

from __future__ import annotations

import asyncio
import os

import numpy as np
import pytest

zarr = pytest.importorskip("zarr")

from compander_model.recording import (  # noqa: E402
    CHANNEL_GROUPS,
    FORMAT,
    WAVEFORM_CODEC,
    FaultInterval,
    KeyphasorTrack,
    RecordingError,
    RunWriter,
    _complete,
    _json_safe,
    _sync,
    fault_mask,
    read_run,
)

FS = 1000.0
GROUPS = {
    "probes": (("a_x", "a_y", "b_x"), ("m",) * 3),
    "speeds": (("s1", "s2"), ("rad/s",) * 2),
    "keyphasor_pulse": (("keyphasor_p1",), ("1",)),
}
SHAFTS = ["p1", "p2", "p3"]
FAULTS = [
    FaultInterval(1, "imbalance", "pinion2", {"amount_kg_m": 1e-5, "phase_rad": 0.0}, 10, 300),
    FaultInterval(2, "imbalance", "pinion1", {"amount_kg_m": 2e-5, "phase_rad": float("nan")}, 2500, None),
]


def blocks(n: int, seed: int = 0):
    """Noisy float64 blocks of uneven lengths (as the simulator gives them) and keyphasor events."""
    rng = np.random.default_rng(seed)
    lo = 0
    while lo < n:
        hi = min(n, lo + int(rng.integers(1, 700)))
        arrays = {k: rng.standard_normal((len(c), hi - lo)) for k, (c, _) in GROUPS.items()}
        idx = np.arange(lo, hi, 37, dtype=np.int64)
        events = [(s, i, f) for i, f in zip(idx, rng.random(idx.size), strict=True) for s in SHAFTS[:2]]
        yield arrays, events, lo, hi
        lo = hi


def reference(url: str, n: int, dtype: str, chunk: int, first: int, faults, config, tracks=None) -> None:
    """The run layout through zarr's synchronous API: open_group, create_array, setitem, update_attributes.
    ``tracks``: {shaft: (sample_index, fraction)} instead of the blocks' events."""
    root = zarr.open_group(url, mode="w", zarr_format=3)
    chunk = max(1, min(chunk, n))  # the writer's chunk: at most the run
    dims = {g.name: g.dimension for g in CHANNEL_GROUPS}
    data, events = {k: [] for k in GROUPS}, {s: ([], []) for s in SHAFTS}
    for arrays, evs, _, _ in blocks(n):
        for k, a in arrays.items():
            data[k].append(a)
        for s, i, f in evs:
            events[s][0].append(i)
            events[s][1].append(f)
    events = events if tracks is None else tracks
    for name, (channels, _) in GROUPS.items():
        arr = root.create_array(
            name,
            shape=(len(channels), n),
            chunks=(len(channels), chunk),
            dtype=dtype,
            compressors=WAVEFORM_CODEC,
            fill_value=np.nan,
            config={"write_empty_chunks": True},
            dimension_names=(dims[name], "sample"),
        )
        whole = np.concatenate(data[name], axis=1).astype(dtype)
        for lo in range(0, n, chunk):
            arr[:, lo : lo + chunk] = whole[:, lo : lo + chunk]
    for s in SHAFTS:
        for suffix, values in (("sample_index", np.array(events[s][0], np.int64)), ("fraction", events[s][1])):
            values = np.asarray(values, np.float64) if suffix == "fraction" else values
            root.create_array(
                f"keyphasor_{s}_{suffix}",
                data=values,
                chunks=(max(1, min(1 << 16, values.size)),),
                dimension_names=(f"keyphasor_{s}_event",),
            )
    mask = root.create_array(
        "fault_mask",
        shape=(len(faults), n),
        chunks=(max(1, len(faults)), chunk),
        dtype=bool,
        fill_value=False,
        dimension_names=("fault", "sample"),
    )
    for lo in range(0, n, chunk) if faults else ():
        hi = min(lo + chunk, n)
        mask[:, lo:hi] = fault_mask(faults, first + lo, first + hi)
    attrs = {
        "format": FORMAT,
        "fs_hz": FS,
        "first_sample_index": first,
        "n_samples": n,
        "dtype": dtype,
        "groups": {k: {"channels": list(c), "units": list(u)} for k, (c, u) in GROUPS.items()},
        "keyphasor_shafts": SHAFTS,
        "faults": [f.to_dict() for f in faults],
        "config": config,
    }
    root.update_attributes(_json_safe(attrs))


def written(url: str, n: int, dtype: str, chunk: int, first: int, faults, config, tracks=None) -> None:
    from compander_model.sensors import KeyphasorEvent

    w = RunWriter(url, FS, GROUPS, n, dtype, chunk, first, config)
    for arrays, evs, _, _ in blocks(n):
        w.append(
            arrays, [KeyphasorEvent(s, int(i), float(f), (i + f) / FS) for s, i, f in evs] if tracks is None else ()
        )
    if tracks is not None:
        w.add_keyphasor({s: KeyphasorTrack(i, f, FS) for s, (i, f) in tracks.items()})
    w.close(faults, SHAFTS)


def tree(root) -> dict[str, bytes]:
    out = {}
    for folder, _, files in os.walk(root):
        for name in files:
            path = os.path.join(folder, name)
            out[os.path.relpath(path, root)] = open(path, "rb").read()
    return out


@pytest.mark.parametrize(
    "n, dtype, chunk, first, faults",
    [
        (3000, "float32", 1024, 0, FAULTS),  # an edge chunk (3000 = 2 x 1024 + 952), a mask chunk left empty
        (3000, "float64", 3000, 7, FAULTS[:1]),  # one chunk; a run that does not start at sample 0
        (2048, "float32", 512, 0, []),  # whole chunks only, no fault (a (0, n) mask)
        (5, "float32", 65536, 0, FAULTS),  # shorter than a chunk: the chunk is the run
    ],
)
def test_stored_bytes_equal_zarrs_own_writes(tmp_path, n, dtype, chunk, first, faults):
    config = {"seed": 3, "speed_setpoint_hz": float("inf"), "note": "x" * 100}
    reference(str(tmp_path / "ref.zarr"), n, dtype, chunk, first, faults, config)
    written(str(tmp_path / "run.zarr"), n, dtype, chunk, first, faults, config)
    ref, run = tree(tmp_path / "ref.zarr"), tree(tmp_path / "run.zarr")
    assert sorted(run) == sorted(ref)
    assert [k for k in ref if run[k] != ref[k]] == []
    assert "keyphasor_p3_sample_index/zarr.json" in run  # a shaft without events: an empty array, as zarr makes it
    rec = read_run(str(tmp_path / "run.zarr"))
    whole = np.concatenate([a["probes"] for a, *_ in blocks(n)], axis=1).astype(dtype)
    np.testing.assert_array_equal(rec.groups["probes"].data[:], whole)


def test_long_event_tracks_equal_zarrs_own_writes(tmp_path):
    """Event arrays longer than their 65536-event chunk (an edge chunk padded with zeros), and a chunk of all
    zeros, which zarr leaves out (its fill value): as zarr's own writes."""
    rng = np.random.default_rng(1)
    many = 65536 + 4465
    fraction = np.concatenate([rng.random(65536), np.zeros(many - 65536)])  # the second chunk: all fill value
    tracks = {"p1": (np.arange(many, dtype=np.int64), fraction), "p2": (np.array([0, 3], np.int64), np.zeros(2))}
    tracks["p3"] = (np.zeros(0, np.int64), np.zeros(0))
    args = (2000, "float32", 1024, 0, FAULTS, {})
    reference(str(tmp_path / "ref.zarr"), *args, tracks=tracks)
    written(str(tmp_path / "run.zarr"), *args, tracks=tracks)
    ref, run = tree(tmp_path / "ref.zarr"), tree(tmp_path / "run.zarr")
    assert sorted(run) == sorted(ref)
    assert [k for k in ref if run[k] != ref[k]] == []
    assert "keyphasor_p1_fraction/c/1" not in run and "keyphasor_p1_sample_index/c/1" in run
    rec = read_run(str(tmp_path / "run.zarr"))
    np.testing.assert_array_equal(rec.keyphasor["p1"].fraction, fraction)


def test_a_run_is_complete_only_once_closed(tmp_path):
    url = str(tmp_path / "run.zarr")
    w = RunWriter(url, FS, GROUPS, 3000, "float32", 1024)
    for arrays, _, _, hi in blocks(3000):
        w.append(arrays)
        if hi > 2100:  # two chunks on disk
            break
    assert sorted(os.listdir(tmp_path / "run.zarr" / "probes" / "c" / "0")) == ["0", "1"]
    with pytest.raises(RecordingError, match="incomplete"):
        read_run(url)
    with pytest.raises(RecordingError, match="run ended after"):
        w.close([], SHAFTS)
    with pytest.raises(RecordingError, match="incomplete"):
        read_run(url)
    zarr.open_group(url, mode="r")  # what a plain reader sees meanwhile: a group without the "format" attribute


def test_a_failed_write_leaves_no_write_under_way():
    """When one of a round trip's writes fails, the others are waited for before the error comes out (the
    caller may remove the run's folder at once)."""
    done = []

    async def fails():
        raise OSError("disk full")

    async def slow():
        await asyncio.sleep(0.2)
        done.append(True)

    with pytest.raises(OSError, match="disk full"):
        _sync(_complete(fails(), slow()))
    assert done == [True]


@pytest.mark.parametrize("version", ["3.0.10", "3.2.0", "4.0.0a1"])
def test_writer_refuses_a_zarr_it_is_not_built_for_and_reading_still_works(tmp_path, monkeypatch, version):
    """RunWriter uses zarr 3.1's internals (byte-checked above): another series is refused with the series it needs;
    reading a stored run only needs zarr >= 3."""
    url = str(tmp_path / "r.zarr")
    w = RunWriter(url, 100.0, {"probes": (("a",), ("m",))}, 4)
    w.append({"probes": np.arange(4.0)[None, :]})
    w.close([], [])
    monkeypatch.setattr(zarr, "__version__", version)
    with pytest.raises(RecordingError, match=r"writing runs needs zarr 3\.1\.x .*found " + version.replace(".", r"\.")):
        RunWriter(str(tmp_path / "s.zarr"), 100.0, {"probes": (("a",), ("m",))}, 4)
    assert read_run(url).groups["probes"].data[:].tolist() == [[0.0, 1.0, 2.0, 3.0]]
