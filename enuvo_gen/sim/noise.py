r"""Deterministic sensor noise shared by the Python simulator and the exported C example.

Counter-based splitmix64 (Steele, Lea, Flood 2014): the 64-bit word of counter :math:`c` is
:math:`z = \mathrm{mix}(s + (c + 1)\gamma)`, :math:`\gamma` = 0x9E3779B97F4A7C15, mix the finaliser
of splitmix64 (xor-shift 30, 27, 31 with the multipliers 0xBF58476D1CE4E5B9, 0x94D049BB133111EB).
Uniforms :math:`u_1 = (\lfloor z_1/2^{11}\rfloor + 1)\,2^{-53} \in (0, 1]` and
:math:`u_2 = \lfloor z_2/2^{11}\rfloor\,2^{-53}` from the counters :math:`c = 2(k\,n_c + j)` and
:math:`c + 1` of sample :math:`k`, channel :math:`j` (:data:`CHANNELS` channels), then Box-Muller
:math:`n = \sqrt{-2\ln u_1}\cos(2\pi u_2)`. Being counter-based, any sample is computed on its own, so
NumPy vectorises it and the C (``templates/export/main.c.jinja``) computes the same numbers.
"""
import functools

import numpy as np

__all__ = ["GAMMA", "MIX1", "MIX2", "CHANNELS", "TILT", "GYRO", "DEFAULT_SEED", "splitmix64", "normals",
           "splitmix_channels"]

GAMMA = 0x9E3779B97F4A7C15
MIX1 = 0xBF58476D1CE4E5B9
MIX2 = 0x94D049BB133111EB
#: Noise channels per sample: the tilt sensor and the gyro.
CHANNELS = 2
TILT, GYRO = 0, 1
#: The fixed seed of the gate's noise runs.
DEFAULT_SEED = 20261215


def splitmix64(seed: int, counter: np.ndarray) -> np.ndarray:
    """The splitmix64 word of each counter (uint64 arithmetic, wrapping)."""
    with np.errstate(over="ignore"):
        z = np.uint64(seed) + (counter.astype(np.uint64) + np.uint64(1)) * np.uint64(GAMMA)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(MIX1)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(MIX2)
        return z ^ (z >> np.uint64(31))


@functools.lru_cache(maxsize=8)
def normals(seed: int, channel: int, n: int, start: int = 0, channels: int = CHANNELS) -> np.ndarray:
    """Unit normals of ``channel`` for the samples start .. start + n - 1 (``channels`` per sample: the counters
    2 (k channels + channel) and the next), read-only. Kept for the last few arguments: a design or a gate runs
    hundreds of loops with the same seed and length (a cautious export: 7048 calls, 13 s of 140 s)."""
    out = _normals(seed, channel, n, start, channels)
    out.setflags(write=False)
    return out


def _normals(seed: int, channel: int, n: int, start: int, channels: int) -> np.ndarray:
    k = np.arange(start, start + n, dtype=np.uint64)
    c = np.uint64(2) * (k * np.uint64(channels) + np.uint64(channel))
    u1 = ((splitmix64(seed, c) >> np.uint64(11)).astype(np.float64) + 1.0) * 2.0**-53
    u2 = (splitmix64(seed, c + np.uint64(1)) >> np.uint64(11)).astype(np.float64) * 2.0**-53
    return np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2)


def splitmix_channels(seed: int, channels: int, n: int) -> np.ndarray:
    """(n, channels) unit normals of samples 0 .. n - 1, ``channels`` per sample (the real-floor harness's IMU:
    export/floor_harness.py)."""
    return np.column_stack([normals(seed, j, n, channels=channels) for j in range(channels)])
