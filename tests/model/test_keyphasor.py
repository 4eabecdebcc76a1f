"""Keyphasor detection against a plain per-sample loop, in blocks of any size."""

import math

import numpy as np
import pytest
from compander_model.sensors import KeyphasorDetector, KeyphasorEvents

FS = 25600.0
ANGLE, WIDTH = 0.3, 0.2


def reference(angles: np.ndarray) -> list[tuple[str, int, float]]:
    """(shaft, sample before the crossing, fraction) for every pass of ANGLE + 2 pi k, sample by sample."""
    out = []
    for k in range(1, angles.shape[1]):
        for row, shaft in enumerate("abc"):
            prev, cur = (angles[row, k - 1] - ANGLE) / (2 * math.pi), (angles[row, k] - ANGLE) / (2 * math.pi)
            if math.floor(cur) > math.floor(prev):
                out.append((k - 1 + (math.floor(cur) - prev) / (cur - prev), shaft, k - 1))
    return [(s, i, t - i) for t, s, i in sorted(out)]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_events_match_a_per_sample_loop_whatever_the_blocks(seed):
    rng = np.random.default_rng(seed)
    n = 3000
    rate = rng.uniform(50.0, 900.0, 3)[:, None] * 2 * math.pi / FS * rng.uniform(0.5, 1.5, (3, n))
    angles = np.cumsum(rate, axis=1) + rng.uniform(0.0, 7.0, (3, 1))
    cuts = sorted({0, n, *rng.integers(0, n, 6).tolist()})
    det, events = KeyphasorDetector("abc", ANGLE, WIDTH, FS), []
    for lo, hi in zip(cuts[:-1], cuts[1:], strict=True):
        block, pulse = det.process(angles[:, lo:hi], lo)
        assert isinstance(block, KeyphasorEvents) and len(block) == len(list(block))
        rel = (angles[:, lo:hi] - ANGLE) / (2 * math.pi)
        assert np.array_equal(pulse, ((rel - np.floor(rel)) < WIDTH / (2 * math.pi)).astype(float))
        events += list(block)
    ref = reference(angles)
    assert len(ref) > 100
    assert [(e.shaft, e.sample_index) for e in events] == [(s, i) for s, i, _ in ref]
    assert max(abs(e.fraction - f) for e, (_, _, f) in zip(events, ref, strict=True)) < 1e-9
    assert all(abs(e.time_s - (e.sample_index + e.fraction) / FS) < 1e-15 for e in events)
    last = list(block)
    assert len(last) < 3 or (block[1:3] == last[1:3] and block[-1] == last[-1])  # indexing = iterating


def test_an_empty_block_has_no_events():
    det = KeyphasorDetector("abc", ANGLE, WIDTH, FS)
    events, pulse = det.process(np.zeros((3, 0)), 0)
    assert len(events) == 0 and not events and pulse.shape == (3, 0)
