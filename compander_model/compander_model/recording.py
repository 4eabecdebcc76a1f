"""The one recording type of the project, and its storage (one writer, one reader).

A :class:`Recording` is what a run of the compander produced, whichever way it was made: ``compander-model
simulate``, the ROS-free bag loader (:func:`compander_model.bag.load_bag`) and the dataset writer all build one.
It holds

* the channel groups (probes, torsional speeds, keyphasor pulses ...), each a (channels, n) array with one unit
  per channel; the groups are listed once, in :data:`CHANNEL_GROUPS` (a new sensor group is one entry there);
* the time base: ``sample_index = first_index + arange(n)``, ``t = sample_index / fs_hz``;
* the keyphasor events per shaft (sample index + sub-sample fraction);
* the fault intervals with their full parameters (:class:`FaultInterval`); the per-sample fault mask and the
  inject/clear timeline are derived from them in one place;
* the run configuration (a JSON-able dict).

Storage: :class:`RunWriter` streams a recording block by block into a Zarr v3 group (channels chunked along time,
bounded memory); :func:`read_run` opens one lazily. :meth:`Recording.to_npz_arrays` is the flat ``.npz`` export
(one array per channel keyed by name) that ``simulate`` and ``bag`` write for small runs.
"""

from __future__ import annotations

import functools
import json
import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .sensors import KeyphasorEvents

FORMAT = "compander-run/1"
"""The ``format`` attribute of a stored run (bumped when the layout changes)."""

DEFAULT_CHUNK = 65536
"""Samples per stored chunk along time (2.56 s at 25.6 kHz: 3 MB for the 12 probes in float32). Zarr's cost is mostly
per chunk written: 32768 -> 65536 cut the writer's CPU by a third (2026-12-16, a noisy 10 s float32 run, side by side:
16.9 -> 13.1 ms CPU per simulated s uncompressed, 20.4 -> 16.4 with the codec below)."""

WAVEFORM_CODEC = {"name": "blosc", "configuration": {"cname": "lz4", "clevel": 5, "shuffle": "shuffle"}}
"""Compressor of the waveform arrays: Blosc LZ4 with byte shuffle (numcodecs, a zarr dependency; every zarr/xarray
reads it). Measured side by side on a noisy float32 10 s run (2026-12-16, 2-core Xeon 2.0 GHz, best of 5; the writer
alone, no stepping): 0.60 of the raw size (probes 0.75, speeds 0.40, accelerometers 0.85, keyphasor pulse 0.01) for
9.8 ms CPU per simulated s against 7.7 uncompressed (+2.1 ms, ~3 % of a run); LZ4 level 1 the same, bitshuffle 0.54 for
+3 ms. 40 % fewer bytes to a disk, NFS or an object store, and 40 % less of the output bandwidth the dataset needs at
its goal rate. Noise fills the low mantissa bytes; the shuffle groups the predictable high bytes."""

DTYPES = ("float32", "float64")


class RecordingError(ValueError):
    """A recording cannot be built, stored or read; the message says why."""


# ------------------------------------------------------------------------------------------ channel groups


@dataclass(frozen=True)
class ChannelGroup:
    """One group of waveform channels: where the simulator gives it, what it is called on ROS and on disk."""

    name: str  # array name in the stored run and key in Recording.groups
    topic: str  # relative ROS topic carrying it as WaveformBlock
    block_attr: str  # attribute of simulator.Block holding its (channels, n) samples
    channels: Callable[[Any], tuple[str, ...]]  # channel names, from a Simulator
    unit: Callable[[Any], str]  # unit of every channel of the group, from a Simulator
    dimension: str  # dimension name of the channel axis on disk


CHANNEL_GROUPS: tuple[ChannelGroup, ...] = (
    ChannelGroup(
        "probes", "compander/probes", "probes", lambda s: tuple(s.probe_channels), lambda s: s.probe_unit, "probe"
    ),
    ChannelGroup(
        "speeds", "compander/torsional_speeds", "speeds", lambda s: tuple(s.speed_channels), lambda s: "rad/s", "speed"
    ),
    ChannelGroup(
        "keyphasor_pulse",
        "compander/keyphasor_pulse",
        "keyphasor_pulse",
        lambda s: tuple(f"keyphasor_{shaft}" for shaft in s.keyphasor_shafts),
        lambda s: "1",
        "shaft",
    ),
    ChannelGroup(
        "accelerations",
        "compander/casing_accelerations",
        "accelerations",
        lambda s: tuple(s.accel_channels),
        lambda s: "m/s^2",
        "accelerometer",
    ),
)


def group_for_topic(topic: str) -> str:
    """Group name of a waveform topic (absolute or relative); an unknown topic is named after its last part."""
    rel = topic.lstrip("/")
    for g in CHANNEL_GROUPS:
        if rel == g.topic or rel.endswith("/" + g.topic):
            return g.name
    return rel.rsplit("/", 1)[-1]


@dataclass
class GroupData:
    """The samples of one channel group: ``data`` is (channels, n), numpy or a lazily read Zarr array."""

    channels: tuple[str, ...]
    units: tuple[str, ...]
    data: Any


def simulator_groups(sim) -> dict[str, tuple[tuple[str, ...], tuple[str, ...]]]:
    """{group: (channel names, units)} of a Simulator, in CHANNEL_GROUPS order."""
    out = {}
    for g in CHANNEL_GROUPS:
        names = g.channels(sim)
        out[g.name] = (names, (g.unit(sim),) * len(names))
    return out


def block_arrays(block) -> dict[str, np.ndarray]:
    """{group: (channels, n)} of a simulator Block."""
    return {g.name: getattr(block, g.block_attr) for g in CHANNEL_GROUPS}


# ------------------------------------------------------------------------------------------ faults, keyphasor


@dataclass(frozen=True)
class FaultInterval:
    """One fault of a run: active on samples [start_index, stop_index) (stop None = to the end of the run)."""

    id: int
    kind: str
    target: str
    params: dict[str, float]
    start_index: int
    stop_index: int | None = None

    @property
    def label(self) -> str:
        """``kind:target:primary[:tooth=N]`` (faults.fault_label: round-trips through parse_fault)."""
        from .faults import fault_label

        return fault_label(self.kind, self.target, self.params)

    def to_dict(self) -> dict[str, Any]:
        return {
            "id": int(self.id),
            "kind": self.kind,
            "target": self.target,
            "params": {k: float(v) for k, v in self.params.items()},
            "start_index": int(self.start_index),
            "stop_index": None if self.stop_index is None else int(self.stop_index),
            "label": self.label,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FaultInterval:
        stop = d.get("stop_index")
        return cls(int(d["id"]), d["kind"], d["target"], dict(d["params"]), int(d["start_index"]), stop)


def intervals_from_timeline(timeline) -> list[FaultInterval]:
    """Fault intervals from a Simulator's ``fault_timeline`` (FaultEvent list), ordered by id."""
    spans: dict[int, FaultInterval] = {}
    for ev in timeline:
        r = ev.record
        if ev.action == "inject":
            spans[r.id] = FaultInterval(r.id, r.kind, r.target, dict(r.params), int(ev.sample_index))
        elif r.id in spans:
            old = spans[r.id]
            spans[r.id] = FaultInterval(old.id, old.kind, old.target, old.params, old.start_index, int(ev.sample_index))
    return [spans[k] for k in sorted(spans)]


def intervals_from_states(changes) -> list[FaultInterval]:
    """Fault intervals from full active sets at change samples: [(sample_index, [{id, kind, target, params}])]."""
    spans: dict[int, FaultInterval] = {}
    prev: dict[int, dict] = {}
    for index, active in sorted(changes, key=lambda c: c[0]):
        now = {int(a["id"]): a for a in active}
        for fid in set(prev) - set(now):
            old = spans[fid]
            spans[fid] = FaultInterval(old.id, old.kind, old.target, old.params, old.start_index, int(index))
        for fid in set(now) - set(prev):
            a = now[fid]
            spans[fid] = FaultInterval(fid, a["kind"], a["target"], dict(a["params"]), int(index))
        prev = now
    return [spans[k] for k in sorted(spans)]


@dataclass
class KeyphasorTrack:
    """Once-per-revolution events of one shaft: time = (sample_index + fraction) / fs."""

    sample_index: np.ndarray  # int64
    fraction: np.ndarray  # float64 in [0, 1)
    fs_hz: float

    @property
    def time_s(self) -> np.ndarray:
        return (self.sample_index + self.fraction) / self.fs_hz


# ------------------------------------------------------------------------------------------ the recording


@dataclass
class Recording:
    """One run: channel groups, time base, keyphasor events, fault intervals and run configuration."""

    fs_hz: float
    first_index: int
    n: int
    groups: dict[str, GroupData]
    keyphasor: dict[str, KeyphasorTrack]
    faults: list[FaultInterval]
    config: dict[str, Any] = field(default_factory=dict)

    @property
    def sample_index(self) -> np.ndarray:
        return np.arange(self.first_index, self.first_index + self.n, dtype=np.int64)

    @property
    def t(self) -> np.ndarray:
        """Sample times, s: sample_index / fs."""
        return self.sample_index / self.fs_hz

    @property
    def channels(self) -> dict[str, Any]:
        """{channel name: (n,) samples} over every group (rows of the group arrays)."""
        return {name: g.data[row] for g in self.groups.values() for row, name in enumerate(g.channels)}

    @property
    def units(self) -> dict[str, str]:
        return {name: unit for g in self.groups.values() for name, unit in zip(g.channels, g.units, strict=True)}

    @property
    def fault_ids(self) -> np.ndarray:
        return np.array([f.id for f in self.faults], dtype=np.int64)

    @property
    def fault_labels(self) -> list[str]:
        return [f.label for f in self.faults]

    def fault_mask(self, lo: int = 0, hi: int | None = None) -> np.ndarray:
        """(faults, hi - lo) bool: fault k active at local sample i (lo <= i < hi, 0 = first sample)."""
        hi = self.n if hi is None else hi
        return fault_mask(self.faults, self.first_index + lo, self.first_index + hi)

    @property
    def fault_active_mask(self) -> np.ndarray:
        return self.fault_mask()

    @property
    def fault_any_active(self) -> np.ndarray:
        return np.asarray(self.fault_mask().any(axis=0))

    def fault_timeline(self) -> list[dict[str, Any]]:
        """inject/clear events (sample_index, time_s, action, id, kind, target, params), in sample order."""
        events = []
        for f in self.faults:
            base = {"id": int(f.id), "kind": f.kind, "target": f.target, "params": dict(f.params)}
            events.append((f.start_index, 1, f.id, "inject", base))
            if f.stop_index is not None:
                events.append((f.stop_index, 0, f.id, "clear", base))
        events.sort(key=lambda e: e[:3])
        return [
            {"sample_index": int(i), "time_s": i / self.fs_hz, "action": action} | base
            for i, _, _, action, base in events
        ]

    def npz_members(self, dtype=None) -> list[tuple[str, Any]]:
        """The flat .npz layout (see NPZ_LAYOUT) as (name, value) in file order, nothing loaded: a value is an
        array or a :class:`LazyMember` read block by block along time. ``dtype``: channels stored as it."""
        first, n, fs = self.first_index, self.n, self.fs_hz

        def index(lo: int, hi: int) -> np.ndarray:
            return np.arange(first + lo, first + hi, dtype=np.int64)

        out: list[tuple[str, Any]] = [
            ("t", LazyMember((n,), np.float64, lambda lo, hi: index(lo, hi) / fs)),
            ("sample_index", LazyMember((n,), np.int64, index)),
        ]
        for g in self.groups.values():
            kind = np.dtype(dtype or g.data.dtype)
            for row, name in enumerate(g.channels):
                out.append((name, LazyMember((n,), kind, functools.partial(_rows, g.data, row, dtype=kind))))
        for shaft, k in self.keyphasor.items():
            out.append((f"keyphasor_{shaft}_sample_index", k.sample_index))
            out.append((f"keyphasor_{shaft}_fraction", k.fraction))
            out.append((f"keyphasor_{shaft}_time_s", k.time_s))
        out.append(("fault_timeline", np.array(json.dumps(self.fault_timeline()))))
        out.append(("fault_ids", self.fault_ids))
        out.append(("fault_labels", np.array(self.fault_labels, dtype=str).reshape(len(self.faults))))
        out.append(("fault_active_mask", LazyMember((len(self.faults), n), np.bool_, self.fault_mask)))
        out.append(("fault_any_active", LazyMember((n,), np.bool_, self._any_active)))
        meta = {"fs_hz": self.fs_hz, "n_samples": self.n, "units": self.units} | self.config
        out.append(("meta_json", np.array(json.dumps(meta))))
        return out

    def _any_active(self, lo: int, hi: int) -> np.ndarray:
        return np.asarray(self.fault_mask(lo, hi).any(axis=0))

    def to_npz_arrays(self) -> dict[str, np.ndarray]:
        """The flat .npz layout (see NPZ_LAYOUT); loads every channel into memory."""
        return {k: v.read(0, self.n) if isinstance(v, LazyMember) else v for k, v in self.npz_members()}


def _rows(data, row: int, lo: int, hi: int, dtype=None) -> np.ndarray:
    return np.asarray(data[row, lo:hi]).astype(dtype, copy=False)


@dataclass(frozen=True)
class LazyMember:
    """An .npz member of ``shape`` (time last): ``read(lo, hi)`` gives its samples lo:hi, shape[:-1] + (hi - lo,)."""

    shape: tuple[int, ...]
    dtype: Any
    read: Callable[[int, int], np.ndarray]


NPZ_BLOCK_BYTES = 8 << 20
"""Bytes of one member read and written at a time by :func:`write_npz`."""


def write_npz(path: str, members) -> None:
    """Write (name, array or LazyMember) pairs to an .npz at ``path`` member by member (ZIP_STORED, zip64: what
    np.savez writes, np.load reads it); a LazyMember goes through in blocks of NPZ_BLOCK_BYTES, so memory stays
    bounded whatever the length of the run."""
    import zipfile

    fmt = np.lib.format
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED, allowZip64=True) as zf:
        for name, value in members:
            with zf.open(f"{name}.npy", "w", force_zip64=True) as fh:
                if not isinstance(value, LazyMember):
                    fmt.write_array(fh, np.asanyarray(value), allow_pickle=False)
                    continue
                dtype = np.dtype(value.dtype)
                header = {"descr": fmt.dtype_to_descr(dtype), "fortran_order": False, "shape": tuple(value.shape)}
                fmt.write_array_header_1_0(fh, header)  # a shape and a dtype: far below the 1.0 header's 64 KiB
                n = value.shape[-1]
                step = max(1, NPZ_BLOCK_BYTES // dtype.itemsize)
                for row in range(int(np.prod(value.shape[:-1], dtype=np.int64))):  # C order: row after row
                    for lo in range(0, n, step):
                        block = value.read(lo, min(lo + step, n))
                        block = block if len(value.shape) == 1 else block[row]
                        fh.write(np.ascontiguousarray(block, dtype).tobytes())


def fault_mask(faults: list[FaultInterval], lo: int, hi: int) -> np.ndarray:
    """(len(faults), hi - lo) bool over global sample indices [lo, hi)."""
    mask = np.zeros((len(faults), max(hi - lo, 0)), dtype=bool)
    for row, f in enumerate(faults):
        a = max(f.start_index, lo)
        z = hi if f.stop_index is None else min(f.stop_index, hi)
        if a < z:
            mask[row, a - lo : z - lo] = True
    return mask


NPZ_LAYOUT = """\
npz layout (np.load(FILE), no pickle needed):
  t, sample_index                     sample times, s, and global sample indices (n,)
  <bearing>_<x|y>                     12 probe channels (n,), m or V (--probe-output)
  <inertia>_speed                     8 torsional speeds (n,), rad/s
  <bearing>_accel_y                   6 casing accelerometers (n,), m/s^2 (vertical, one per bearing housing)
  keyphasor_<shaft>                   0/1 pulse waveform (n,) for bull_gear, pinion1, pinion2
  keyphasor_<shaft>_sample_index      once-per-rev events: int sample index,
  keyphasor_<shaft>_fraction            sub-sample fraction in [0, 1),
  keyphasor_<shaft>_time_s              and time = (index + fraction) / fs
  fault_timeline                      JSON string: inject/clear events with sample_index, id, params
  fault_ids, fault_labels             (m,) the faults of the run, by id
  fault_active_mask                   (m, n) bool: fault k active at sample i
  fault_any_active                    (n,) bool
  meta_json                           JSON string: fs, units and the run configuration
"""


class SpoolGroup:
    """(channels, n) samples spooled to one raw file per channel in ``folder``; ``data[row, lo:hi]`` reads them back."""

    def __init__(self, folder: str, name: str, channels, n: int, dtype):
        import os

        self.shape, self.dtype, self.ndim = (len(channels), int(n)), np.dtype(dtype), 2
        self.paths = [os.path.join(folder, f"{name}.{k}.raw") for k in range(len(channels))]
        self.files = [open(p, "wb") for p in self.paths]  # closed by finish()

    def write(self, block: np.ndarray) -> None:
        for fh, row in zip(self.files, block, strict=True):
            fh.write(np.ascontiguousarray(row, self.dtype).tobytes())

    def finish(self) -> None:
        for fh in self.files:
            fh.close()

    def __getitem__(self, key) -> np.ndarray:
        row, cols = key
        lo, hi, _ = cols.indices(self.shape[1])
        count = max(hi - lo, 0)
        return np.fromfile(self.paths[row], self.dtype, count=count, offset=lo * self.dtype.itemsize)


class NpzWriter:
    """Streams one run to an .npz (NPZ_LAYOUT) in bounded memory: each block goes to one raw spool file per
    channel (a folder next to ``path``), and :meth:`close` zips them member by member (:func:`write_npz`).
    The same sink interface as :class:`RunWriter`; :meth:`discard` removes the spool."""

    def __init__(self, path: str, fs_hz: float, groups, n_total: int, dtype: str = "float64", config=None):
        import os
        import tempfile

        self.path, self.fs_hz, self.n_total, self.config = path, fs_hz, int(n_total), dict(config or {})
        self.spool = tempfile.mkdtemp(dir=os.path.dirname(os.path.abspath(path)), prefix=".compander-spool-")
        self.groups = {k: GroupData(c, u, SpoolGroup(self.spool, k, c, n_total, dtype)) for k, (c, u) in groups.items()}
        self._events = EventLog()
        self._filled = 0

    def append(self, arrays: dict[str, np.ndarray], events=()) -> None:
        n = next(iter(arrays.values())).shape[1]
        if self._filled + n > self.n_total:
            raise RecordingError(f"more than the declared {self.n_total} samples")
        for name, a in arrays.items():
            self.groups[name].data.write(a)
        self._filled += n
        self._events.add(events)

    def close(self, faults: list[FaultInterval], shafts) -> Recording:
        """Write the .npz; returns the run (its channels read from the spool until :meth:`discard`)."""
        for g in self.groups.values():
            g.data.finish()
        if self._filled != self.n_total:
            raise RecordingError(f"run ended after {self._filled} of {self.n_total} samples")
        rec = Recording(self.fs_hz, 0, self._filled, self.groups, self._events.tracks(shafts, self.fs_hz), faults,
                        self.config)  # fmt: skip
        write_npz(self.path, rec.npz_members())
        return rec

    def discard(self) -> None:
        import shutil

        for g in self.groups.values():
            g.data.finish()
        shutil.rmtree(self.spool, ignore_errors=True)


class EventLog:
    """Keyphasor events of a run, kept as the blocks' small numpy arrays (shaft row, sample index, fraction: no
    Python objects, no per-shaft split per block); :meth:`tracks` splits them by shaft once, at the end."""

    def __init__(self):
        self._shafts: dict[str, int] = {}  # shaft -> row in the log, in order of first appearance
        self._rows: dict[tuple[str, ...], np.ndarray | None] = {}  # a block's shaft names -> its rows (None: same)
        self._parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # (row, sample index, fraction) per block

    def _add(self, shafts: tuple[str, ...], row: np.ndarray, index: np.ndarray, fraction: np.ndarray) -> None:
        if shafts not in self._rows:
            rows = [self._shafts.setdefault(s, len(self._shafts)) for s in shafts]
            if len(self._shafts) > np.iinfo(np.int16).max:
                raise RecordingError(f"more than {np.iinfo(np.int16).max} keyphasor shafts")
            self._rows[shafts] = None if rows == list(range(len(shafts))) else np.array(rows, np.int64)
        lut = self._rows[shafts]
        self._parts.append(((row if lut is None else lut[row]).astype(np.int16), index, fraction))  # 18 B an event

    def add(self, events) -> None:
        """Simulator KeyphasorEvents of one block (or a sequence of KeyphasorEvent)."""
        if not events:
            return
        if isinstance(events, KeyphasorEvents):  # the simulator's arrays: no event objects
            self._add(tuple(events.shafts), events.row, events.sample_index, events.fraction)
            return
        shafts = tuple(dict.fromkeys(ev.shaft for ev in events))  # in order of first appearance
        pos = {s: k for k, s in enumerate(shafts)}
        row = np.fromiter((pos[ev.shaft] for ev in events), np.int64, len(events))
        index = np.fromiter((ev.sample_index for ev in events), np.int64, len(events))
        fraction = np.fromiter((ev.fraction for ev in events), np.float64, len(events))
        self._add(shafts, row, index, fraction)

    def add_track(self, shaft: str, track: KeyphasorTrack) -> None:
        index = np.asarray(track.sample_index, np.int64)
        self._add((shaft,), np.zeros(index.size, np.int64), index, np.asarray(track.fraction, np.float64))

    def tracks(self, shafts, fs_hz: float) -> dict[str, KeyphasorTrack]:
        """{shaft: its events in the order they were added}, for each of ``shafts``."""
        parts = self._parts
        row = np.concatenate([p[0] for p in parts]) if parts else np.zeros(0, np.int16)
        index = np.concatenate([p[1] for p in parts]) if parts else np.zeros(0, np.int64)
        fraction = np.concatenate([p[2] for p in parts]) if parts else np.zeros(0, np.float64)
        self._parts = [(row, index, fraction)]  # the blocks' arrays freed before the split: twice the events at most
        out = {}
        for shaft in shafts:
            sel = row == self._shafts.get(shaft, -1)
            out[shaft] = KeyphasorTrack(index[sel], fraction[sel], fs_hz)
        return out


# ------------------------------------------------------------------------------------------ storage (Zarr v3)


WRITER_ZARR = (3, 1)
"""The zarr minor release series RunWriter is built and tested for (the extra pins it): it uses zarr's chunk and
metadata internals, which tests/dataset/test_run_writer.py checks byte for byte against zarr's own writes. Reading a
stored run needs any zarr >= 3."""


def _zarr(writing: bool = False):
    try:
        import zarr
    except ImportError as exc:
        raise RecordingError(f"storing runs needs zarr >= 3 (pip install 'compander_model[dataset]'): {exc}") from None
    version = tuple(int(p) for p in re.findall(r"\d+", zarr.__version__)[:2])
    if version < (3,):
        raise RecordingError(f"storing runs needs zarr >= 3, found {zarr.__version__}")
    if writing and version != WRITER_ZARR:
        want = ".".join(map(str, WRITER_ZARR))
        raise RecordingError(
            f"writing runs needs zarr {want}.x (pip install 'compander_model[dataset]'), found {zarr.__version__}"
        )
    return zarr


def _json_safe(value):
    """Attributes must be strict JSON: non-finite floats become strings."""
    if isinstance(value, float) and not math.isfinite(value):
        return repr(value)
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def _complete(*aws):
    """Await ``aws`` concurrently, every one to its end even if one fails (so no write of a failed run is still
    under way when its folder is removed); the first failure is raised."""
    import asyncio

    async def run():
        for result in await asyncio.gather(*aws, return_exceptions=True):
            if isinstance(result, BaseException):
                raise result

    return run()


def _sync(coro):
    """Run ``coro`` on zarr's event-loop thread (what zarr's own synchronous API does): one round trip."""
    from zarr.core.sync import sync

    return sync(coro)


_DEFAULT = "default"  # fill value: zarr's default for the dtype


@functools.lru_cache(maxsize=64)
def _array_template(shape: tuple, chunks: tuple, dtype: str, fill_value, waveform: bool, dims: tuple):
    """(metadata, {key: zarr.json document}) of one array as zarr's own ``create_array`` makes it. Writing the
    documents is then all it takes to create the array in a fresh run group: zarr's per-array work (parsing,
    existence and parent checks: ~5 ms CPU an array, 11 arrays a run) is done once per layout, and once per
    shape only the shape and chunk grid change (the metadata's own ``replace``, as zarr's resize does).
    ``waveform``: the Blosc codec of the waveforms, else zarr's defaults."""
    from dataclasses import replace

    from zarr.core.buffer import default_buffer_prototype

    grid = {"name": "regular", "configuration": {"chunk_shape": chunks}}
    meta = replace(_array_base(len(shape), dtype, fill_value, waveform, dims), shape=shape, chunk_grid=grid)
    return meta, meta.to_buffer_dict(default_buffer_prototype())


@functools.lru_cache(maxsize=32)
def _array_base(ndim: int, dtype: str, fill_value, waveform: bool, dims: tuple):
    """The metadata zarr.create_array gives such an array (of shape 1 x ... x 1), made on a memory store."""
    zarr = _zarr()
    kw: dict[str, Any] = {"compressors": WAVEFORM_CODEC} if waveform else {}
    if fill_value != _DEFAULT:
        kw["fill_value"] = fill_value
    store = zarr.storage.MemoryStore()
    return zarr.create_array(store, shape=(1,) * ndim, dtype=dtype, dimension_names=dims, **kw).metadata


async def _create_array(root, name: str, template, config=None):
    """Create array ``name`` of the fresh group ``root`` from :func:`_array_template`: its documents, as
    ``create_array`` writes them."""
    from zarr import AsyncArray

    meta, docs = template
    path = root.store_path / name
    await _complete(*((path / key).set(doc) for key, doc in docs.items()))
    return AsyncArray(meta, path, config=config)


async def _put_chunk(arr, coords: tuple[int, ...], block: np.ndarray) -> None:
    """Store ``block`` as the chunk of ``arr`` at ``coords``, as zarr's ``setitem`` stores a whole chunk: an edge
    chunk padded with the fill value, encoded by the array's own codec pipeline, under its chunk key; left out
    when all fill and the array does not write empty chunks. Without setitem's selection and merge machinery:
    ~0.8 ms CPU less a chunk."""
    from zarr.core.buffer import default_buffer_prototype

    proto = default_buffer_prototype()
    config = arr.config if hasattr(arr, "config") else arr._config  # zarr 3.1.0 has it under the private name
    spec = arr.metadata.get_chunk_spec(coords, config, proto)
    if block.shape != spec.shape:
        whole = np.full(spec.shape, spec.fill_value, block.dtype)
        whole[tuple(slice(0, k) for k in block.shape)] = block
        block = whole
    chunk = proto.nd_buffer.from_numpy_array(block)
    if not spec.config.write_empty_chunks and chunk.all_equal(spec.fill_value):
        return
    (data,) = await arr.codec_pipeline.encode([(chunk, spec)])
    await (arr.store_path / arr.metadata.encode_chunk_key(coords)).set(data)


class RunWriter:
    """Streams one run into a Zarr v3 group at ``url`` (a path or an fsspec URL), block by block.

    Samples are buffered until a whole time chunk is full, so each chunk is written once; memory is bounded by
    one chunk per group. Layout (arrays and attributes) is described in the README's "Datasets" section.
    Zarr's asynchronous API does the work in three kinds of round trip to its event loop: the group and every
    waveform array at once, each time chunk of all groups at once, and the rest of the run at :meth:`close`; the
    arrays' metadata is zarr's own (:func:`_array_template`).
    """

    def __init__(
        self,
        url: str,
        fs_hz: float,
        groups: dict[str, tuple[tuple[str, ...], tuple[str, ...]]],
        n_total: int,
        dtype: str = "float32",
        chunk: int = DEFAULT_CHUNK,
        first_index: int = 0,
        config: dict | None = None,
    ):
        if dtype not in DTYPES:
            raise RecordingError(f"dtype = {dtype!r} is not allowed; allowed: {', '.join(DTYPES)}")
        _zarr(writing=True)
        self.url, self.fs_hz, self.n_total, self.first_index = url, fs_hz, int(n_total), int(first_index)
        self.chunk = max(1, min(int(chunk), self.n_total))
        self.dtype = np.dtype(dtype)
        self.config = dict(config or {})
        self.groups = groups
        self.buffers = {name: np.empty((len(c), self.chunk), self.dtype) for name, (c, _u) in groups.items()}
        dims = {g.name: g.dimension for g in CHANNEL_GROUPS}
        templates = {
            name: _array_template(
                (len(c), self.n_total),
                (len(c), self.chunk),
                self.dtype.name,
                np.nan,
                True,
                (dims.get(name, f"{name}_channel"), "sample"),
            )
            for name, (c, _u) in groups.items()
        }
        self.root, self.arrays = _sync(self._create(templates))
        self._filled = 0  # samples in the buffers
        self._written = 0  # samples flushed to the arrays
        self._events = EventLog()

    async def _create(self, templates):
        from zarr.api.asynchronous import open_group

        root = await open_group(self.url, mode="w", zarr_format=3)  # emptied: no node of a former attempt is left
        config = {"write_empty_chunks": True}  # a waveform chunk is never all NaN: skip zarr's check of it
        arrays = {}

        async def create(name: str) -> None:
            arrays[name] = await _create_array(root, name, templates[name], config)

        await _complete(*map(create, templates))
        return root, {name: arrays[name] for name in templates}

    def append(self, arrays: dict[str, np.ndarray], events=()) -> None:
        """Add the next block: {group: (channels, n)}; ``events`` are simulator KeyphasorEvents."""
        n = next(iter(arrays.values())).shape[1]
        if self._written + self._filled + n > self.n_total:
            raise RecordingError(f"more than the declared {self.n_total} samples")
        done = 0
        while done < n:
            take = min(n - done, self.chunk - self._filled)
            for name, a in arrays.items():
                self.buffers[name][:, self._filled : self._filled + take] = a[:, done : done + take]
            self._filled += take
            done += take
            if self._filled == self.chunk:
                self._flush()
        self._events.add(events)

    def _flush(self) -> None:
        _sync(self._write_chunks())

    def _write_chunks(self):
        """The buffered samples, one time chunk of every group, all groups concurrently (:func:`_put_chunk`); the
        buffers are free again when it is done."""
        coords, n = (0, self._written // self.chunk), self._filled
        self._written, self._filled = self._written + n, 0
        return _complete(*(_put_chunk(a, coords, self.buffers[k][:, :n]) for k, a in self.arrays.items()))

    def add_keyphasor(self, tracks: dict[str, KeyphasorTrack]) -> None:
        """Add whole keyphasor tracks (bag conversion)."""
        for shaft, k in tracks.items():
            self._events.add_track(shaft, k)

    def close(self, faults: list[FaultInterval], shafts) -> None:
        """Write the rest: last partial chunk, keyphasor events, fault mask and the attributes."""
        if self._written + self._filled != self.n_total:
            raise RecordingError(f"run ended after {self._written + self._filled} of {self.n_total} samples")
        events = {}
        for shaft, k in self._events.tracks(shafts, self.fs_hz).items():
            for suffix, values in (("sample_index", k.sample_index), ("fraction", k.fraction)):
                chunks = (max(1, min(1 << 16, values.size)),)
                dims = (f"keyphasor_{shaft}_event",)
                template = _array_template(values.shape, chunks, values.dtype.name, _DEFAULT, False, dims)
                events[f"keyphasor_{shaft}_{suffix}"] = template, values
        rows = len(faults)
        mask = _array_template(
            (rows, self.n_total), (max(1, rows), self.chunk), "bool", False, False, ("fault", "sample")
        )
        attrs = {
            "format": FORMAT,
            "fs_hz": self.fs_hz,
            "first_sample_index": self.first_index,
            "n_samples": self.n_total,
            "dtype": self.dtype.name,
            "groups": {k: {"channels": list(c), "units": list(u)} for k, (c, u) in self.groups.items()},
            "keyphasor_shafts": list(shafts),
            "faults": [f.to_dict() for f in faults],
            "config": self.config,
        }
        _sync(self._finish(events, mask, faults, _json_safe(attrs)))

    async def _finish(self, events, mask_template, faults, attrs) -> None:
        root = self.root

        async def store(name: str, template, values: np.ndarray) -> None:
            arr = await _create_array(root, name, template)
            step = arr.metadata.chunks[0]
            for k, lo in enumerate(range(0, values.size, step)):
                await _put_chunk(arr, (k,), values[lo : lo + step])

        async def mask() -> None:
            arr = await _create_array(root, "fault_mask", mask_template)
            for k, lo in enumerate(range(0, self.n_total, self.chunk) if faults else ()):  # one chunk at a time
                hi = min(lo + self.chunk, self.n_total)
                await _put_chunk(arr, (0, k), fault_mask(faults, self.first_index + lo, self.first_index + hi))

        work = [mask(), *(store(name, t, v) for name, (t, v) in events.items())]
        if self._filled:
            work.append(self._write_chunks())
        await _complete(*work)
        await root.update_attributes(attrs)  # one metadata write, last: a run without "format" is incomplete


def write_recording(rec: Recording, url: str, dtype: str = "float32", chunk: int = DEFAULT_CHUNK) -> None:
    """Store a whole in-memory Recording (bag conversion) through the one RunWriter."""
    groups = {k: (g.channels, g.units) for k, g in rec.groups.items()}
    w = RunWriter(url, rec.fs_hz, groups, rec.n, dtype, chunk, rec.first_index, rec.config)
    for lo in range(0, rec.n, w.chunk):
        hi = min(lo + w.chunk, rec.n)
        w.append({k: np.asarray(g.data[:, lo:hi]) for k, g in rec.groups.items()})
    w.add_keyphasor(rec.keyphasor)
    w.close(rec.faults, list(rec.keyphasor))


def read_run(url: str) -> Recording:
    """Open a stored run (lazily: group data are Zarr arrays, read on slicing)."""
    zarr = _zarr()
    try:
        root = zarr.open_group(url, mode="r")
    except Exception as exc:
        raise RecordingError(f"{url}: not a stored run ({type(exc).__name__}: {exc})") from None
    a = dict(root.attrs)
    if a.get("format") != FORMAT:
        raise RecordingError(f"{url}: format {a.get('format')!r} is not {FORMAT!r} (incomplete or foreign run)")
    fs = float(a["fs_hz"])
    groups = {k: GroupData(tuple(g["channels"]), tuple(g["units"]), root[k]) for k, g in a["groups"].items()}
    tracks = {
        s: KeyphasorTrack(root[f"keyphasor_{s}_sample_index"][:], root[f"keyphasor_{s}_fraction"][:], fs)
        for s in a["keyphasor_shafts"]
    }
    faults = [FaultInterval.from_dict(f) for f in a["faults"]]
    return Recording(fs, int(a["first_sample_index"]), int(a["n_samples"]), groups, tracks, faults, a["config"])
