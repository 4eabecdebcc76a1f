"""Sensors: proximity-probe layout (API 670 X/Y pairs at every bearing) and keyphasor event detection."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .params import BEARINGS

PROBE_CHANNELS = tuple(f"{b}_{axis}" for b in BEARINGS for axis in ("x", "y"))


def probe_layout(params):
    """[(shaft, z_m, angle_from_vertical_rad)] for each probe channel, in PROBE_CHANNELS order."""
    out = []
    for b in BEARINGS:
        shaft, side = b.rsplit("_", 1)
        z = -params[f"rotors.{shaft}.bearing_a_m"] if side == "1" else params[f"rotors.{shaft}.bearing_b_m"]
        for axis in ("x", "y"):
            out.append((shaft, z, params[f"sensors.probe_angle_{axis}_rad"]))
    return out


def to_volts(params, displacement_m: np.ndarray) -> np.ndarray:
    """Probe voltage: gap voltage + sensitivity * displacement toward the probe (gap closes, output rises)."""
    return params["sensors.probe_gap_voltage_V"] + params["sensors.probe_sensitivity_V_m"] * displacement_m


@dataclass(frozen=True)
class KeyphasorEvent:
    """Once-per-revolution event: time = (sample_index + fraction) / fs."""

    shaft: str
    sample_index: int
    fraction: float
    time_s: float


class KeyphasorDetector:
    """Finds the instants where a shaft's own-sense angle passes keyphasor_angle + 2 pi k.

    Angles are given per sample; the crossing between samples k-1 and k is located by linear interpolation.
    """

    def __init__(self, shafts, angle_rad: float, pulse_width_rad: float, fs_hz: float):
        self.shafts = tuple(shafts)
        self.angle = angle_rad
        self.width = pulse_width_rad
        self.fs = fs_hz
        self._last = None  # (angles of the previous sample, its index)

    def process(self, angles: np.ndarray, first_index: int):
        """angles: (n_shafts, n) own-sense angles (rad). Returns (events list, pulse array (n_shafts, n))."""
        rel = (angles - self.angle) * (1.0 / (2.0 * math.pi))
        turns = np.floor(rel)
        pulse = ((rel - turns) < self.width / (2.0 * math.pi)).astype(np.float64)
        if rel.shape[1] == 0:
            return [], pulse
        last = rel[:, -1].copy()
        if self._last is not None:
            prev_rel = np.concatenate([self._last[:, None], rel[:, :-1]], axis=1)
            base = first_index - 1
        else:
            prev_rel = rel[:, :-1]
            rel, turns = rel[:, 1:], turns[:, 1:]
            base = first_index
        self._last = last
        rows, cols = np.nonzero(turns > np.floor(prev_rel))
        frac = (turns[rows, cols] - prev_rel[rows, cols]) / (rel[rows, cols] - prev_rel[rows, cols])
        frac = np.clip(frac, 0.0, np.nextafter(1.0, 0.0))
        index = base + cols
        times = (index + frac) / self.fs
        order = np.argsort(times, kind="stable")
        events = [
            KeyphasorEvent(self.shafts[r], int(i), float(f), float(t))
            for r, i, f, t in zip(rows[order], index[order], frac[order], times[order], strict=True)
        ]
        return events, pulse
