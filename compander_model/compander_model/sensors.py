"""Sensors: proximity-probe layout (API 670 X/Y pairs at every bearing) and keyphasor event detection."""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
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


class KeyphasorEvents(Sequence):
    """The keyphasor events of one block, in time order, held as arrays; indexing and iteration give
    :class:`KeyphasorEvent` objects (made on access, so a consumer of the arrays, e.g. the dataset writer, makes none).

    ``shafts``: the shaft names; ``row``: each event's index into them; ``sample_index`` (int64), ``fraction``,
    ``time_s`` (float64): as in KeyphasorEvent.
    """

    __slots__ = ("shafts", "row", "sample_index", "fraction", "time_s")

    def __init__(self, shafts, row: np.ndarray, sample_index: np.ndarray, fraction: np.ndarray, time_s: np.ndarray):
        self.shafts, self.row, self.sample_index = shafts, row, sample_index
        self.fraction, self.time_s = fraction, time_s

    def __len__(self) -> int:
        return self.row.size

    def __getitem__(self, k):
        if isinstance(k, slice):
            return [self[i] for i in range(*k.indices(len(self)))]
        return KeyphasorEvent(
            self.shafts[self.row[k]], int(self.sample_index[k]), float(self.fraction[k]), float(self.time_s[k])
        )

    def __iter__(self) -> Iterator[KeyphasorEvent]:
        shafts = self.shafts
        for r, i, f, t in zip(self.row.tolist(), self.sample_index.tolist(), self.fraction.tolist(),
                              self.time_s.tolist(), strict=True):  # fmt: skip
            yield KeyphasorEvent(shafts[r], i, f, t)

    def __eq__(self, other) -> bool:
        return isinstance(other, Sequence) and list(self) == list(other)

    def __repr__(self) -> str:
        return f"KeyphasorEvents({list(self)!r})"


class KeyphasorDetector:
    """Finds the instants where a shaft's own-sense angle passes keyphasor_angle + 2 pi k.

    Angles are given per sample; the crossing between samples k-1 and k is located by linear interpolation.
    """

    def __init__(self, shafts, angle_rad: float, pulse_width_rad: float, fs_hz: float):
        self.shafts = tuple(shafts)
        self.angle = angle_rad
        self.width = pulse_width_rad
        self.fs = fs_hz
        self._last = None  # (angles in turns of the previous sample, its whole turns)

    def process(self, angles: np.ndarray, first_index: int):
        """angles: (n_shafts, n) own-sense angles (rad). Returns (KeyphasorEvents, pulse array (n_shafts, n))."""
        rel = angles - self.angle
        rel *= 1.0 / (2.0 * math.pi)
        turns = np.floor(rel)
        pulse = np.empty(rel.shape)
        np.less(rel - turns, self.width / (2.0 * math.pi), out=pulse)  # 1.0 within the pulse, else 0.0
        n = rel.shape[1]
        if n == 0:
            return self._events(np.zeros(0, np.intp), np.zeros(0, np.intp), np.zeros(0)), pulse
        # a crossing between samples k-1 and k: the whole turns grew (sample -1 is the previous block's last)
        rows, cols = np.divmod(np.flatnonzero(turns[:, 1:] > turns[:, :-1]), max(n - 1, 1))
        cols += 1
        prev_rel = rel[rows, cols - 1]
        if self._last is not None:
            first = np.flatnonzero(turns[:, 0] > self._last[1])
            rows, cols = np.concatenate([first, rows]), np.concatenate([np.zeros(first.size, np.intp), cols])
            prev_rel = np.concatenate([self._last[0][first], prev_rel])
        self._last = (rel[:, -1].copy(), turns[:, -1].copy())
        frac = (turns[rows, cols] - prev_rel) / (rel[rows, cols] - prev_rel)
        frac = np.clip(frac, 0.0, np.nextafter(1.0, 0.0))
        index = first_index - 1 + cols
        return self._events(rows, index, frac), pulse

    def _events(self, rows: np.ndarray, index: np.ndarray, frac: np.ndarray) -> KeyphasorEvents:
        times = (index + frac) / self.fs
        order = np.argsort(times, kind="stable")
        return KeyphasorEvents(self.shafts, rows[order], index[order].astype(np.int64), frac[order], times[order])
