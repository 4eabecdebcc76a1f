"""In-process checks of the node's building blocks: pacing schedule (pure Python), parameter table and message
packing (these import rclpy / the generated messages: marked ``ros``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

BLOCK_NS = 20_000_000  # 512 samples at 25.6 kHz


def test_schedule_has_no_drift_over_a_long_run():
    from compander_sim_node.pacing import Pacer

    p = Pacer(BLOCK_NS, 1.0)
    p.anchor(1_000, 5)
    k = 5 + 50 * 86400 * 30  # a month of blocks later
    assert p.due_ns(k) == 1_000 + (k - 5) * BLOCK_NS
    p.set_rtf(2.5)
    assert not p.anchored
    p.anchor(7_000, 100)
    assert p.due_ns(100) == 7_000
    assert p.due_ns(100 + 25_000_000) == 7_000 + 25_000_000 * 8_000_000
    assert p.period_ns() == 8_000_000


def test_lateness_overruns_and_unpaced_mode():
    from compander_sim_node.pacing import Pacer

    p = Pacer(BLOCK_NS, 1.0)
    p.anchor(0, 0)
    assert not p.is_due(1, BLOCK_NS - 1) and p.is_due(1, BLOCK_NS)
    for k, late_ms in enumerate([1, 2, 3, 25, 1]):
        p.note_done(k, k * BLOCK_NS + late_ms * 1_000_000)
    assert p.overruns == 1  # 25 ms > one 20 ms period
    assert p.tick_ns() == BLOCK_NS
    p.set_rtf(40.0)
    assert p.period_ns() == 500_000 and p.tick_ns() == 1_000_000  # at most 1000 timer calls per second
    p.set_rtf(1.0)
    p.anchor(0, 0)
    assert p.max_lateness_ns == 25_000_000 and p.last_lateness_ns == 1_000_000
    p50, p99 = p.lateness_percentiles()
    assert p50 == 2_000_000 and 20_000_000 < p99 <= 25_000_000
    assert p.lag_ns(5, 5 * BLOCK_NS + 3_000_000) == 3_000_000
    p.set_rtf(0.0)
    p.anchor(123, 5)
    assert p.is_due(10**9, 0) and p.period_ns() == 0 and p.lag_ns(6, 10**12) == 0


@pytest.mark.ros
def test_defaults_file_declares_every_parameter_validly():
    from compander_sim_node import params

    defaults = params.load_defaults()
    assert set(defaults) == set(params.BY_NAME)
    assert params.check_all(defaults) == []
    assert defaults["fs_hz"] == 25600.0 and defaults["real_time_factor"] == 1.0
    for spec in params.SPECS:
        desc = spec.descriptor()
        assert desc.description and desc.read_only == (not spec.runtime)
        if spec.lo is not None:
            assert desc.floating_point_range or desc.integer_range, spec.name
        if spec.type_ == params.T.DOUBLE:
            assert spec.unit and f"[{spec.unit}]" in desc.description, spec.name
    runtime = {s.name for s in params.SPECS if s.runtime}
    assert runtime == {"speed_setpoint_hz", "real_time_factor", *params.NOISE_NAMES}


@pytest.mark.ros
@pytest.mark.parametrize(
    ("name", "value", "words"),
    [
        ("real_time_factor", math.nan, "not finite"),
        ("real_time_factor", -0.5, "out of range"),
        ("speed_setpoint_hz", 40.0, "0 to 33 Hz"),
        ("start_mode", "flying", "one of steady, rest"),
        ("record_compression", "gzip", "none, lz4, zstd"),
    ],
)
def test_check_names_the_parameter_and_what_is_allowed(name, value, words):
    from compander_sim_node import params

    reason = params.check(params.BY_NAME[name], value)
    assert reason is not None and name in reason and words in reason and "allowed" in reason


@pytest.mark.ros
def test_waveform_block_is_channel_major():
    from compander_sim_node.convert import SampleClock, WaveformPacker

    data = np.arange(3 * 5, dtype=float).reshape(3, 5)
    msg = WaveformPacker("g", ["a", "b", "c"], ["m"] * 3, 100.0).pack(40, data, SampleClock(0, 100.0).ns_at(40))
    assert msg.num_samples == 5 and msg.first_sample_index == 40 and msg.header.frame_id == "g"
    assert np.array_equal(np.asarray(msg.data).reshape(3, 5), data)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (0, 400_000_000)


@pytest.mark.ros
def test_joint_states_decimate_across_block_boundaries():
    from compander_sim_node.convert import JointStateDecimator, SampleClock

    fs = 25600.0
    dec = JointStateDecimator(["a", "b"], fs, 50.0)  # one every 512 samples
    clock = SampleClock(0, fs)
    speeds = np.vstack([np.full(5000, 10.0), np.linspace(0.0, 1.0, 5000)])
    picked, first = [], 0
    for n in (300, 300, 1000, 77, 3323):
        for msg in dec.messages(first, speeds[:, first : first + n], clock):
            k = round((msg.header.stamp.sec * 1e9 + msg.header.stamp.nanosec) * fs / 1e9)
            picked.append(k)
            assert msg.velocity[1] == pytest.approx(speeds[1, k])
            expected = math.remainder(10.0 * (k + 1) / fs, 2 * math.pi)
            assert msg.position[0] == pytest.approx(expected, abs=1e-9)
        first += n
    assert picked == list(range(0, 5000, 512))


@pytest.mark.parametrize("rtf", [5e-324, 1e-300, math.inf, math.nan, -1.0])
def test_pacer_refuses_a_pace_without_a_representable_period(rtf):
    from compander_sim_node.pacing import Pacer

    with pytest.raises(ValueError, match="representable"):
        Pacer(BLOCK_NS, rtf)
    p = Pacer(BLOCK_NS, 1.0)
    with pytest.raises(ValueError):
        p.set_rtf(rtf)
    assert p.rtf == 1.0 and Pacer(BLOCK_NS, 0.01).period_ns() == 2_000_000_000


def test_admission_caps_service_time_and_changes():
    from compander_sim_node.admission import Admission

    now = [0]
    adm = Admission(busy_fraction=0.25, burst_s=0.1, changes_per_s=10.0, change_burst=2.0, clock=lambda: now[0])
    assert adm.refusal() is None
    adm.done(200_000_000)  # a request took 0.2 s: more than the 0.1 s the bucket holds
    reason = adm.refusal()
    assert reason is not None and "overloaded" in reason and "retry in" in reason
    now[0] += 1_000_000_000  # 1 s later: 0.25 s of service time refilled
    assert adm.refusal() is None
    assert adm.change_refusal() is None and adm.change_refusal() is None
    assert "model changes per second" in adm.change_refusal()
    now[0] += 100_000_000
    assert adm.change_refusal() is None and adm.refused == 2
