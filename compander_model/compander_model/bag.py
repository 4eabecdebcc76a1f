"""Load a recorded compander bag (rosbag2 MCAP) into numpy arrays - no ROS needed.

    from compander_model.bag import load_bag
    data = load_bag("bags/compander_20261214_170000")
    data.t, data.channels["pinion2_1_x"], data.keyphasor["pinion2"].time_s, data.fault_labels

    compander-model bag BAG --out FILE.npz      (or: python -m compander_model.bag BAG --out FILE.npz)

Reads every ``*.mcap`` file of the bag directory (or one ``.mcap`` file) with the ``mcap`` package and
``mcap-ros2-support`` (imported only when a bag is loaded). Waveform blocks (``compander_interfaces/
msg/WaveformBlock``) are decoded straight into numpy; each channel is one array over the samples that every
waveform topic covers, checked to be contiguous; the time base is ``t = sample_index / fs``. Keyphasor
events come from ``KeyphasorEvents``, the fault timeline and per-sample labels from ``FaultState`` (the
full active set at each change, at its effective sample), the run configuration from the MCAP metadata
records (``compander_run``, ``fault_timeline``, ``rosbag2_custom_data`` ...).

The ``.npz`` holds the same keys as ``compander-model simulate``: one array per channel by name, ``t``,
``keyphasor_<shaft>_{sample_index,fraction,time_s}``, ``fault_timeline`` (JSON), ``fault_ids``,
``fault_labels``, ``fault_active_mask``, ``fault_any_active``, plus ``sample_index`` and ``meta_json``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import struct
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

WAVEFORM_TYPE = "compander_interfaces/msg/WaveformBlock"
KEYPHASOR_TYPE = "compander_interfaces/msg/KeyphasorEvents"
FAULT_TYPE = "compander_interfaces/msg/FaultState"


class BagFormatError(ValueError):
    """The bag cannot be loaded; the message says why."""


@dataclass
class KeyphasorTrack:
    sample_index: np.ndarray  # int64, sample at or before each event
    fraction: np.ndarray  # float64, 0 <= fraction < 1
    time_s: np.ndarray  # (sample_index + fraction) / fs


@dataclass
class FaultChange:
    sample_index: int  # effective sample of the change
    change: str  # e.g. "inject 3 imbalance:pinion2 ..."
    active: list[dict[str, Any]]  # the active faults after the change


@dataclass
class BagData:
    path: str
    fs_hz: float
    sample_index: np.ndarray  # int64 (N,), global sample indices
    t: np.ndarray  # float64 (N,), s = sample_index / fs
    channels: dict[str, np.ndarray]
    units: dict[str, str]
    groups: dict[str, list[str]]  # topic -> its channel names
    keyphasor: dict[str, KeyphasorTrack]
    fault_changes: list[FaultChange]
    fault_ids: np.ndarray  # int64 (F,)
    fault_labels: list[str]  # (F,), "kind:target:primary"
    fault_active_mask: np.ndarray  # bool (F, N)
    config: dict[str, dict[str, str]]  # MCAP metadata records by name
    topics: dict[str, int] = field(default_factory=dict)  # topic -> message count

    @property
    def fault_any_active(self) -> np.ndarray:
        return self.fault_active_mask.any(axis=0) if len(self.fault_ids) else np.zeros(len(self.t), bool)

    def fault_timeline(self) -> list[dict[str, Any]]:
        """inject/clear events (sample_index, time_s, action, id, kind, target, params), as simulate's."""
        out, prev = [], {}
        for ch in self.fault_changes:
            now = {a["id"]: a for a in ch.active}
            for fid in sorted(set(prev) - set(now)):
                out.append(_event(ch.sample_index, self.fs_hz, "clear", prev[fid]))
            for fid in sorted(set(now) - set(prev)):
                out.append(_event(ch.sample_index, self.fs_hz, "inject", now[fid]))
            prev = now
        return out

    def to_npz_arrays(self) -> dict[str, np.ndarray]:
        out: dict[str, np.ndarray] = {"t": self.t, "sample_index": self.sample_index}
        out.update(self.channels)
        for shaft, k in self.keyphasor.items():
            out[f"keyphasor_{shaft}_sample_index"] = k.sample_index
            out[f"keyphasor_{shaft}_fraction"] = k.fraction
            out[f"keyphasor_{shaft}_time_s"] = k.time_s
        out["fault_timeline"] = np.array(json.dumps(self.fault_timeline()))
        out["fault_ids"] = self.fault_ids
        out["fault_labels"] = np.array(self.fault_labels, dtype=str).reshape(len(self.fault_labels))
        out["fault_active_mask"] = self.fault_active_mask
        out["fault_any_active"] = self.fault_any_active
        meta = {"bag": self.path, "fs_hz": self.fs_hz, "units": self.units, "topics": self.topics}
        out["meta_json"] = np.array(json.dumps(meta | {"config": self.config}))
        return out


def _event(index: int, fs: float, action: str, a: dict[str, Any]) -> dict[str, Any]:
    return {
        "sample_index": int(index),
        "time_s": index / fs,
        "action": action,
        "id": a["id"],
        "kind": a["kind"],
        "target": a["target"],
        "params": a["params"],
    }


# ------------------------------------------------------------------------------------- CDR decoding


def _align(o: int, n: int) -> int:
    return o + (-o % n)


def _string(buf: memoryview, o: int) -> tuple[str, int]:
    o = _align(o, 4)
    (n,) = struct.unpack_from("<I", buf, o)
    o += 4
    return bytes(buf[o : o + max(n - 1, 0)]).decode("utf-8"), o + n


def _strings(buf: memoryview, o: int) -> tuple[list[str], int]:
    o = _align(o, 4)
    (n,) = struct.unpack_from("<I", buf, o)
    o += 4
    out = []
    for _ in range(n):
        s, o = _string(buf, o)
        out.append(s)
    return out, o


def decode_waveform(data: bytes) -> dict[str, Any]:
    """A serialized WaveformBlock (little-endian CDR) -> dict; ``data`` as a (channels, n) float64 array."""
    if len(data) < 4 or data[1] != 1:
        raise BagFormatError("WaveformBlock is not little-endian CDR")
    buf = memoryview(data)[4:]
    sec, nsec = struct.unpack_from("<iI", buf, 0)
    frame_id, o = _string(buf, 8)
    o = _align(o, 8)
    fs, first = struct.unpack_from("<dQ", buf, o)
    o += 16
    (n,) = struct.unpack_from("<I", buf, o)
    o += 4
    names, o = _strings(buf, o)
    units, o = _strings(buf, o)
    o = _align(o, 4)
    (count,) = struct.unpack_from("<I", buf, o)
    o = _align(o + 4, 8) if count else o + 4
    if count != len(names) * n or o + 8 * count > len(buf):
        raise BagFormatError(f"WaveformBlock at sample {first}: {count} values for {len(names)} x {n}")
    values = np.frombuffer(buf, dtype="<f8", count=count, offset=o).reshape(len(names), n)
    return {
        "stamp_ns": sec * 1_000_000_000 + nsec,
        "frame_id": frame_id,
        "sample_rate_hz": fs,
        "first_sample_index": first,
        "num_samples": n,
        "channel_names": names,
        "channel_units": units,
        "data": values,
    }


# ------------------------------------------------------------------------------------------ loading


def bag_files(path: str | os.PathLike[str]) -> list[Path]:
    p = Path(path)
    if p.is_file():
        return [p]
    if not p.is_dir():
        raise BagFormatError(f"{path}: no such bag directory or file")
    files = sorted(
        p.glob("*.mcap"),
        key=lambda f: (int(m.group(1)) if (m := re.search(r"_(\d+)\.mcap$", f.name)) else -1, f.name),
    )
    if not files:
        raise BagFormatError(f"{path}: no .mcap files")
    return files


def _active_dict(a: Any) -> dict[str, Any]:
    return {
        "id": int(a.id),
        "kind": a.kind,
        "target": a.target,
        "params": {str(k): float(v) for k, v in zip(a.parameter_names, a.parameter_values, strict=False)},
        "start_sample_index": int(a.start_sample_index),
    }


def load_bag(path: str | os.PathLike[str], allow_gaps: bool = False) -> BagData:
    """Load the bag at ``path`` (directory or .mcap). A gap or overlap in a waveform topic's sample indices
    raises BagFormatError unless ``allow_gaps`` (then the missing samples are NaN)."""
    try:
        from mcap.reader import make_reader
        from mcap_ros2.decoder import DecoderFactory
    except ImportError as exc:
        raise BagFormatError(f"loading bags needs the 'mcap' and 'mcap-ros2-support' packages ({exc})") from None
    blocks: dict[str, list[dict[str, Any]]] = {}
    kp_msgs, fault_msgs = [], []
    config: dict[str, dict[str, str]] = {}
    topics: dict[str, int] = {}
    factory = DecoderFactory()
    decoders: dict[int, Any] = {}
    for f in bag_files(path):
        with open(f, "rb") as fh:
            reader = make_reader(fh)
            try:
                if reader.get_summary() is None:
                    raise BagFormatError(f"{f}: no summary (run: python -m compander_sim_node.bag_tools reindex)")
                for rec in reader.iter_metadata():
                    if rec.name != "rosbag2":
                        config.setdefault(rec.name, {}).update(rec.metadata)
                for schema, channel, msg in reader.iter_messages(log_time_order=True):
                    topics[channel.topic] = topics.get(channel.topic, 0) + 1
                    name = schema.name if schema else ""
                    if name == WAVEFORM_TYPE:
                        blocks.setdefault(channel.topic, []).append(decode_waveform(msg.data))
                    elif name in (KEYPHASOR_TYPE, FAULT_TYPE):
                        key = (id(reader), schema.id)
                        if key not in decoders:
                            decoders[key] = factory.decoder_for("cdr", schema)
                        decoded = decoders[key](msg.data)
                        (kp_msgs if name == KEYPHASOR_TYPE else fault_msgs).append(decoded)
            except BagFormatError:
                raise
            except Exception as exc:  # noqa: BLE001 - truncated / corrupt files of any kind
                raise BagFormatError(f"{f}: cannot read ({type(exc).__name__}: {exc})") from None
    if not blocks:
        raise BagFormatError(f"{path}: no {WAVEFORM_TYPE} messages")
    fs, first, stop, channels, units, groups = _assemble(blocks, allow_gaps)
    index = np.arange(first, stop, dtype=np.int64)
    ids, labels, mask, changes = _faults(fault_msgs, first, stop)
    return BagData(
        path=str(path),
        fs_hz=fs,
        sample_index=index,
        t=index / fs,
        channels=channels,
        units=units,
        groups=groups,
        keyphasor=_keyphasor(kp_msgs, fs),
        fault_changes=changes,
        fault_ids=ids,
        fault_labels=labels,
        fault_active_mask=mask,
        config=config,
        topics=topics,
    )


def _assemble(blocks: dict[str, list[dict[str, Any]]], allow_gaps: bool):
    rates = {b["sample_rate_hz"] for bl in blocks.values() for b in bl}
    if len(rates) != 1:
        raise BagFormatError(f"waveform blocks have several sample rates: {sorted(rates)}")
    fs = rates.pop()
    spans = {}
    for topic, bl in blocks.items():
        bl.sort(key=lambda b: b["first_sample_index"])
        expected = bl[0]["first_sample_index"]
        for b in bl:
            if b["first_sample_index"] != expected and not allow_gaps:
                what = "gap" if b["first_sample_index"] > expected else "overlap"
                raise BagFormatError(f"{topic}: {what} at sample {expected} (next block at {b['first_sample_index']})")
            expected = max(expected, b["first_sample_index"] + b["num_samples"])
        spans[topic] = (bl[0]["first_sample_index"], expected)
    first = max(s[0] for s in spans.values())
    stop = min(s[1] for s in spans.values())
    if stop <= first:
        raise BagFormatError("the waveform topics cover no common sample range")
    n = stop - first
    channels: dict[str, np.ndarray] = {}
    units: dict[str, str] = {}
    groups: dict[str, list[str]] = {}
    for topic, bl in blocks.items():
        names = bl[0]["channel_names"]
        groups[topic] = list(names)
        out = np.full((len(names), n), np.nan)
        for b in bl:
            if b["channel_names"] != names:
                raise BagFormatError(f"{topic}: channel names change at sample {b['first_sample_index']}")
            lo, hi = b["first_sample_index"], b["first_sample_index"] + b["num_samples"]
            a, z = max(lo, first), min(hi, stop)
            if a < z:
                out[:, a - first : z - first] = b["data"][:, a - lo : z - lo]
        for row, name in enumerate(names):
            channels[name] = out[row]
            units[name] = bl[0]["channel_units"][row] if row < len(bl[0]["channel_units"]) else ""
    return fs, first, stop, channels, units, groups


def _keyphasor(msgs: list[Any], fs: float) -> dict[str, KeyphasorTrack]:
    events: dict[str, dict[int, float]] = {}
    for m in msgs:
        for ev in m.events:
            events.setdefault(ev.shaft, {})[int(ev.sample_index)] = float(ev.fraction)
    out = {}
    for shaft, evs in events.items():
        idx = np.array(sorted(evs), dtype=np.int64)
        frac = np.array([evs[i] for i in idx], dtype=np.float64)
        out[shaft] = KeyphasorTrack(idx, frac, (idx + frac) / fs)
    return out


def _faults(msgs: list[Any], first: int, stop: int):
    changes = sorted(
        (FaultChange(int(m.effective_sample_index), m.change, [_active_dict(a) for a in m.active]) for m in msgs),
        key=lambda c: c.sample_index,
    )
    spans: dict[int, list[Any]] = {}  # id -> [start, stop, label]
    prev: set[int] = set()
    for ch in changes:
        now = {a["id"]: a for a in ch.active}
        for fid in prev - set(now):
            spans[fid][1] = ch.sample_index
        for fid in set(now) - prev:
            a = now[fid]
            primary = next(iter(a["params"].values()), None)
            label = f"{a['kind']}:{a['target']}" + ("" if primary is None else f":{primary:g}")
            spans[fid] = [ch.sample_index, stop, label]
        prev = set(now)
    ids = sorted(spans)
    mask = np.zeros((len(ids), stop - first), dtype=bool)
    for row, fid in enumerate(ids):
        a, z, _ = spans[fid]
        a, z = max(a, first), min(z, stop)
        if a < z:
            mask[row, a - first : z - first] = True
    return np.array(ids, dtype=np.int64), [spans[f][2] for f in ids], mask, changes


# --------------------------------------------------------------------------------------------- CLI


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="compander-model bag", description="Convert a recorded bag to .npz.")
    p.add_argument("bag", metavar="BAG", help="bag directory or .mcap file")
    p.add_argument("--out", metavar="FILE.npz", required=True, help="output file")
    p.add_argument("--allow-gaps", action="store_true", help="fill missing samples with NaN instead of failing")
    args = p.parse_args(argv)
    try:
        data = load_bag(args.bag, allow_gaps=args.allow_gaps)
    except BagFormatError as exc:
        print(f"compander-model bag: error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    tmp = out.with_name(out.name + ".tmp.npz")
    np.savez(tmp, **data.to_npz_arrays())
    os.replace(tmp, out)
    active = ", ".join(data.fault_labels) or "none"
    print(
        f"{args.bag}: {len(data.t)} samples at {data.fs_hz:g} Hz ({len(data.t) / data.fs_hz:.3f} s), "
        f"{len(data.channels)} channels, faults: {active} -> {out}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
