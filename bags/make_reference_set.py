#!/usr/bin/env python3
"""Produce the small reference set of bags: a normal run, then one run per fault kind.

    source tools/ros_env.sh
    python bags/make_reference_set.py [--out bags/reference] [--duration 4] [--fault-at 1]
                                      [--compression zstd] [--only NAME ...]

Each scenario is one rosbag2 MCAP bag ``<out>/<name>/``: the fault (if any) is injected ``--fault-at``
seconds into a ``--duration`` s run at the default 25.6 kHz, so every bag starts with a normal segment.
The runs drive ``compander_model.Simulator`` and ``compander_sim_node.recorder.BagRecorder`` directly (no
ROS graph, deterministic for a seed, faster than real time), with the node's own message builders, topic
names and QoS, so the bags have the layout of a node recording (``record:=true``) at real_time_factor 1.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

SCENARIOS = {
    "normal": None,
    "imbalance_pinion2": "imbalance:pinion2:2.63e-5",
    "tooth_width_bull_gear": "tooth_width:bull_gear:80",
    "bearing_pinion2_1": "bearing:pinion2_1:0.5",
    "aero_load_stage1": "aero_load:stage1:1.5",
    "impeller_mass_loss_stage3": "impeller_mass_loss:stage3:0.005",
}
NS = 1_000_000_000


def record_direct(
    out_dir: str | Path,
    duration_s: float,
    schedule: list[tuple[float, str, str]] = (),
    *,
    fs_hz: float = 25600.0,
    block_s: float = 0.02,
    seed: int = 0,
    probe_noise_m: float = 0.0,
    compression: str = "zstd",
    start_ns: int | None = None,
    recorder_kwargs: dict | None = None,
    on_message=None,
) -> dict:
    """Simulate ``duration_s`` and record it like the node does. ``schedule``: (time_s, "inject", spec) or
    (time_s, "clear", "") events, applied at block boundaries. ``on_message(topic, msg, log_ns)`` sees every
    written message. Returns {"bag", "events": [(action, sample_index, id)], "samples"}."""
    from compander_model.noise import NoiseConfig
    from compander_sim_node.convert import (
        JointStateDecimator,
        SampleClock,
        WaveformPacker,
        describe_fault,
        fault_state_msg,
        keyphasor_msg,
    )
    from compander_sim_node.outputs import TOPICS
    from compander_sim_node.record_sink import type_name
    from compander_sim_node.recorder import BagRecorder

    from compander_model import Simulator, parse_fault

    noise = NoiseConfig(probe_white_m=probe_noise_m) if probe_noise_m else None
    sim = Simulator(fs_hz=fs_hz, seed=seed, noise=noise)
    clock = SampleClock(time.time_ns() if start_ns is None else start_ns, fs_hz)
    custom = {
        "generator": "bags/make_reference_set.py",
        "fs_hz": repr(fs_hz),
        "seed": str(seed),
        "duration_s": repr(duration_s),
        "schedule": json.dumps([list(e) for e in schedule]),
        "probe_unit": sim.probe_unit,
    }
    rec = BagRecorder(out_dir, compression=compression, custom_data=custom, **(recorder_kwargs or {}))
    names = {}
    for key in ("probes", "speeds", "keyphasor", "pulse", "joints", "faults"):
        topic, cls, qos = TOPICS[key]
        names[key] = "/" + topic.lstrip("/")
        rec.add_topic(names[key], type_name(cls), qos)

    def emit(key, msg, log_ns):
        rec.write(names[key], msg, log_ns)
        if on_message is not None:
            on_message(names[key], msg, log_ns)

    probes = WaveformPacker("probes", sim.probe_channels, [sim.probe_unit] * 12, fs_hz)
    speeds = WaveformPacker("torsional_speeds", sim.speed_channels, ["rad/s"] * 8, fs_hz)
    pulse_names = [f"keyphasor_{s}" for s in sim.keyphasor_shafts]
    pulse = WaveformPacker("keyphasor_pulse", pulse_names, ["1"] * len(pulse_names), fs_hz)
    joints = JointStateDecimator([c.removesuffix("_speed") for c in sim.speed_channels], fs_hz, 50.0)
    block_n = max(1, round(block_s * fs_hz))
    total = round(duration_s * fs_hz)
    pending = sorted(schedule, key=lambda e: e[0])
    events = []
    emit("faults", fault_state_msg(0, "start", sim.active_faults, clock), clock.ns_at(0))
    while sim.sample_index < total:
        while pending and round(pending[0][0] * fs_hz) <= sim.sample_index:
            _at, action, spec = pending.pop(0)
            if action == "inject":
                r = sim.inject(parse_fault(spec))
                idx, text, fid = r.start_index, f"inject {r.id} {describe_fault(r)}", r.id
            else:
                ids, idx = sim.clear_all()
                text, fid = "clear " + " ".join(str(i) for i in ids), ids[0] if ids else -1
            events.append((action, int(idx), int(fid)))
            emit("faults", fault_state_msg(idx, text, sim.active_faults, clock), clock.ns_at(idx))
        n = min(block_n, total - sim.sample_index)
        block = sim.advance(n)
        first = block.first_index
        stamp = clock.ns_at(first)
        emit("probes", probes.pack(first, block.probes, stamp), stamp)
        emit("speeds", speeds.pack(first, block.speeds, stamp), stamp)
        emit("keyphasor", keyphasor_msg(block, clock), stamp)
        emit("pulse", pulse.pack(first, block.keyphasor_pulse, stamp), stamp)
        for msg in joints.messages(first, block.speeds, clock):
            emit("joints", msg, stamp)
    timeline = {
        str(k): json.dumps(
            {
                "sample_index": ev.sample_index,
                "action": ev.action,
                "kind": ev.record.kind,
                "target": ev.record.target,
                "id": ev.record.id,
            }
        )
        for k, ev in enumerate(sim.fault_timeline)
    }
    rec.add_metadata("fault_timeline", timeline)
    rec.close()
    return {"bag": Path(out_dir), "events": events, "samples": total}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default=str(Path(__file__).resolve().parent / "reference"), help="output folder")
    p.add_argument("--duration", type=float, default=4.0, help="seconds per bag (default 4)")
    p.add_argument("--fault-at", type=float, default=1.0, help="fault start, s into the run (default 1)")
    p.add_argument("--compression", choices=("none", "lz4", "zstd"), default="zstd")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--only", nargs="+", choices=sorted(SCENARIOS), help="make only these scenarios")
    args = p.parse_args(argv)
    if not 0 <= args.fault_at < args.duration:
        p.error("--fault-at must lie inside the run")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for name, spec in SCENARIOS.items():
        if args.only and name not in args.only:
            continue
        bag = out / name
        if bag.exists():
            print(f"{bag}: exists, skipped (delete it to remake it)")
            continue
        schedule = [] if spec is None else [(args.fault_at, "inject", spec)]
        t = time.monotonic()
        res = record_direct(bag, args.duration, schedule, seed=args.seed, compression=args.compression)
        size = sum(f.stat().st_size for f in bag.iterdir()) / 1e6
        print(f"{bag}: {spec or 'no fault'}, {res['events']}, {size:.1f} MB, {time.monotonic() - t:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
