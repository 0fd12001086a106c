"""A level's board as the world renders it: which reading the robot gets, and when.

A gauge takes sample k at robot time ``t_k = (k + u_k) x period`` (``u_0 = 0``: its first
reading at the start; after that at instants its own timer sets, never the robot's), and
reports ``clip(round(truth(t_k) + noise x z_k, resolution), min, max)``. ``u_k`` and ``z_k``
are a counter-based function of the world's seed, the level and k — no stream is consumed —
so the fast simulator, which asks for a reading at a decision point, and the emulated board,
which publishes every sample as it is taken, render the very same readings from the same
seed, whichever asks first and however often.

The normal is Box-Muller on two 53-bit uniforms, so ``|z| <= Z_MAX``: a sample whose truth
lies further than ``Z_MAX x noise`` below a target cannot reach it, which lets the world
find the first sample that reads a level full without reading every one before it.
"""

from __future__ import annotations

import math

import numpy as np

from maggie_hw.scenario.model import LevelSpec, Reading

Z_MAX = math.sqrt(-2.0 * math.log(0.5 * 2.0 ** -53))     # the largest |z| Box-Muller gives here
TIME_TOLERANCE_S = 1e-9     # a sample this close after a time counts as taken by then
BLOCK = 512                 # samples computed at once (and kept) when one of them is first asked for
KEPT_BLOCKS = 64            # blocks a gauge keeps

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)


def _mix(x: np.ndarray) -> np.ndarray:
    """splitmix64's finaliser: a bijection of 64-bit words that scrambles every bit."""
    x = (x ^ (x >> np.uint64(30))) * _M1
    x = (x ^ (x >> np.uint64(27))) * _M2
    return x ^ (x >> np.uint64(31))


def uniforms(key: int, k: np.ndarray, stream: int) -> np.ndarray:
    """U(0, 1) (never 0 or 1) for each counter in ``k``: a function of key, counter and
    stream, consuming nothing."""
    with np.errstate(over="ignore"):
        x = _mix(np.uint64(key) ^ _mix(k.astype(np.uint64) * _GOLDEN + np.uint64(stream)))
    return ((x >> np.uint64(11)).astype(np.float64) + 0.5) * 2.0 ** -53


class Gauge:
    """The readings of one level; ``key`` is the world's own (from its seed)."""

    def __init__(self, spec: Reading, level: LevelSpec, key: int) -> None:
        self.spec = spec
        self.period = spec.period_s
        self.noise = spec.noise
        self.resolution = spec.resolution
        self.minimum, self.maximum = level.minimum, level.maximum
        self.key = key & ((1 << 64) - 1)
        self._blocks: dict[int, tuple[list[float], list[float], np.ndarray, np.ndarray]] = {}

    def _block(self, b: int) -> tuple[list[float], list[float], np.ndarray, np.ndarray]:
        """(times, normal deviates; the same as arrays) of samples b x BLOCK ... (b + 1) x
        BLOCK - 1."""
        got = self._blocks.get(b)
        if got is None:
            k = np.arange(b * BLOCK, (b + 1) * BLOCK, dtype=np.int64)
            times = (k + np.where(k == 0, 0.0, uniforms(self.key, k, 1))) * self.period
            radius = np.sqrt(-2.0 * np.log(uniforms(self.key, k, 2)))       # Box-Muller
            z = radius * np.cos(2.0 * np.pi * uniforms(self.key, k, 3))
            if len(self._blocks) >= KEPT_BLOCKS:
                self._blocks.pop(next(iter(self._blocks)))
            got = self._blocks[b] = (times.tolist(), z.tolist(), times, z)
        return got

    def first_reading_at_least(self, k: int, until: float, t0: float, x0: float, rate: float,
                               target: float) -> tuple[int, bool]:
        """Scan samples k, k + 1, ... taken by ``until`` for the first that reads at least
        ``target``, the truth moving from ``x0`` at ``t0`` at ``rate`` (within the bounds):
        (that sample, True), or (the first sample not looked at, False). The same readings
        as :meth:`reading`, a block at a time."""
        while True:
            b, i = divmod(k, BLOCK)
            _, _, times, z = self._block(b)
            tk = times[i:]
            inside = tk <= until + TIME_TOLERANCE_S
            x = np.minimum(np.maximum(x0 + rate * (tk - t0), self.minimum), self.maximum)
            if self.noise > 0:
                x = x + self.noise * z[i:]
            if self.resolution > 0:
                x = np.round(x / self.resolution) * self.resolution
            hit = np.flatnonzero(inside & (np.minimum(np.maximum(x, self.minimum), self.maximum)
                                           >= target - 1e-9))
            if len(hit):
                return k + int(hit[0]), True
            if not inside.all():
                return k + int(np.argmin(inside)), False
            k = (b + 1) * BLOCK

    # -- when ---------------------------------------------------------------------------
    def time(self, k: int) -> float:
        """When sample ``k`` is taken."""
        b, i = divmod(k, BLOCK)
        got = self._blocks.get(b)
        return (got if got is not None else self._block(b))[0][i]

    def latest(self, t: float) -> int:
        """The last sample taken at or before ``t`` (sample 0 is at the start): sample k is
        taken in [k, k + 1) periods, so it is the one of t's period or the one before."""
        k = max(int(t / self.period), 0)
        limit = t + TIME_TOLERANCE_S
        time = self.time
        while k > 0 and time(k) > limit:
            k -= 1
        while time(k + 1) <= limit:
            k += 1
        return k

    def between(self, a: float, b: float) -> list[int]:
        """The samples taken in (a, b], in order."""
        k = self.latest(a) + 1
        out = []
        while self.time(k) <= b + TIME_TOLERANCE_S:
            out.append(k)
            k += 1
        return out

    # -- what -----------------------------------------------------------------------------
    def deviate(self, k: int) -> float:
        """Sample ``k``'s standard normal error (|z| <= Z_MAX)."""
        b, i = divmod(k, BLOCK)
        got = self._blocks.get(b)
        return (got if got is not None else self._block(b))[1][i]

    def reading(self, k: int, truth: float) -> float:
        """What sample ``k`` reads when the level truly is ``truth``."""
        x = truth + self.noise * self.deviate(k) if self.noise > 0 else truth
        if self.resolution > 0:
            x = round(x / self.resolution) * self.resolution
        return min(max(x, self.minimum), self.maximum)

    def lowest_truth_reading(self, target: float) -> float:
        """A truth below this never reads ``target`` or more."""
        return target - self.resolution / 2 - Z_MAX * self.noise - 1e-9
