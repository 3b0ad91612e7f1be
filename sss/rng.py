"""Counter-seeded xoshiro256+ random streams for the kernel.

Each photon chunk draws from its own stream whose state is derived from
``(seed, stream_id)`` with SplitMix64 (Vigna's recommended seeding), so a chunk's
numbers do not depend on which thread or worker runs it. xoshiro256+ (Blackman &
Vigna 2018) is the member of the xoshiro family meant for floating-point output: its
upper 53 bits pass BigCrush (its lowest bits are weak and never used here).

Uniform doubles are formed from the upper 52 bits as ``((x >> 12) + 0.5) * 2^-52``,
exactly, so they lie in the open interval (0, 1): ``log(u)`` never sees 0 or 1 and
``u < p`` never accepts with ``p = 0``.

Exponential variates (the free paths) come from the ziggurat of Marsaglia & Tsang
(2000) with 256 layers: the top 8 bits of one output pick a layer and the next 52 bits
a point in it; 97.8% of draws are accepted at once with one multiplication and one
comparison, the rest go through the exact wedge test (an ``exp``) or, for the base
layer, the tail ``r - log(u)``. The result is exactly exponential up to the 52-bit
resolution of the point, and never 0.

The state is four ``uint64`` words owned by one chunk. The kernel keeps them in a tuple
(``st``, passed and returned by value: :func:`u64`, :func:`uniform`, :func:`exponential`)
so that they stay in registers between draws; :func:`stream_state` gives the same state
as a ``uint64`` array of length 4.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = [
    "RNG_NAME",
    "stream_state",
    "stream_tuple",
    "u64",
    "uniform",
    "exponential",
    "splitmix64",
]

RNG_NAME = (
    "xoshiro256+ (SplitMix64-seeded per (seed, stream); 52-bit uniforms, ziggurat exponentials)"
)

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S4 = np.uint64(4)
_S12 = np.uint64(12)
_S56 = np.uint64(56)
_M52 = np.uint64((1 << 52) - 1)
_S17 = np.uint64(17)
_S45 = np.uint64(45)
_S19 = np.uint64(19)
_TO_DOUBLE = 1.0 / 4503599627370496.0  # 2^-52


@njit(cache=True, error_model="numpy", fastmath=False)
def splitmix64(x: np.uint64) -> np.uint64:
    """SplitMix64 finalizer of ``x + golden`` (one output of the SplitMix64 generator).

    Parameters
    ----------
    x : numpy.uint64
        The generator's state before the step (arithmetic wraps modulo 2**64).

    Returns
    -------
    numpy.uint64
        The output for state ``x + golden``, ``golden = 0x9E3779B97F4A7C15``.
    """
    z = x + _GOLDEN
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


@njit(cache=True, error_model="numpy", fastmath=False)
def stream_state(seed: int, stream_id: int) -> np.ndarray:
    """Initial xoshiro256+ state of stream ``stream_id`` under ``seed``.

    The pair is hashed with two rounds of SplitMix64 and the hash seeds a SplitMix64
    sequence whose next four outputs are the state (never all zero in practice).

    Parameters
    ----------
    seed : int
        Seed of the run, in [0, 2**63 - 1].
    stream_id : int
        Stream number, >= 0 (the engine uses ``angle * 2**32 + chunk``).

    Returns
    -------
    numpy.ndarray
        The state, four ``uint64`` words.
    """
    x = splitmix64(splitmix64(np.uint64(seed)) ^ np.uint64(stream_id))
    state = np.empty(4, dtype=np.uint64)
    for k in range(4):
        x = x + _GOLDEN
        state[k] = splitmix64(x)
    return state


@njit(cache=True, error_model="numpy", fastmath=False)
def stream_tuple(seed: int, stream_id: int):
    """The state of :func:`stream_state` as a tuple of four ``uint64`` words.

    Parameters
    ----------
    seed, stream_id : int
        As for :func:`stream_state`.

    Returns
    -------
    tuple of numpy.uint64
        ``(s0, s1, s2, s3)``, the state the kernel's draws take and return.
    """
    state = stream_state(seed, stream_id)
    return (state[0], state[1], state[2], state[3])


@njit(cache=True, error_model="numpy", inline="always")
def u64(st):
    """Next 64-bit output and the advanced state ``(x, st)`` (upper bits are the best).

    Parameters
    ----------
    st : tuple of numpy.uint64
        xoshiro256+ state (:func:`stream_tuple`).

    Returns
    -------
    x : numpy.uint64
        The output ``s0 + s3`` (modulo 2**64).
    st : tuple of numpy.uint64
        The state after one step.
    """
    s0, s1, s2, s3 = st
    result = s0 + s3
    t = s1 << _S17
    s2 ^= s0
    s3 ^= s1
    s1 ^= s2
    s0 ^= s3
    s2 ^= t
    s3 = (s3 << _S45) | (s3 >> _S19)
    return result, (s0, s1, s2, s3)


@njit(cache=True, error_model="numpy", inline="always")
def uniform(st):
    """A double uniformly distributed in (0, 1) and the advanced state ``(u, st)``.

    Parameters
    ----------
    st : tuple of numpy.uint64
        xoshiro256+ state (:func:`stream_tuple`).

    Returns
    -------
    u : float
        ``((x >> 12) + 0.5) * 2**-52`` of one output ``x``: in the open interval (0, 1).
    st : tuple of numpy.uint64
        The state after one draw.
    """
    x, st = u64(st)
    return (float(x >> _S12) + 0.5) * _TO_DOUBLE, st


def _ziggurat_tables():
    """Marsaglia & Tsang's exponential ziggurat for 256 layers, scaled to 52 bits.

    Layer ``i`` (1..255) is the box ``0 <= x < x_i`` under ``f(x_{i-1})``, with
    ``x_255 = r`` and ``x_i`` decreasing to ``x_0 = 0``; layer 0 is the base strip of
    width ``v / f(r)`` (box and tail). ``K[i] = 2^52 x_{i-1} / x_i`` is the fast-accept
    threshold, ``W[i] = x_i / 2^52`` the scale, ``F[i] = exp(-x_i)``.
    """
    m = 2.0**52
    r = 7.697117470131487
    v = 3.949659822581572e-3
    k = np.zeros(256, dtype=np.uint64)
    w = np.zeros(256)
    f = np.zeros(256)
    q = v / np.exp(-r)
    k[0] = np.uint64(r / q * m)
    w[0] = q / m
    w[255] = r / m
    f[0] = 1.0
    f[255] = np.exp(-r)
    x = r
    for i in range(254, 0, -1):
        x_prev = x
        x = -np.log(v / x_prev + np.exp(-x_prev))
        k[i + 1] = np.uint64(x / x_prev * m)
        w[i] = x / m
        f[i] = np.exp(-x)
    return r, k, w, f


_ZIG_R, _ZIG_K, _ZIG_W, _ZIG_F = _ziggurat_tables()


@njit(cache=True, error_model="numpy", inline="always")
def exponential(st):
    """An exponential variate of mean 1 (ziggurat) and the advanced state ``(x, st)``.

    Parameters
    ----------
    st : tuple of numpy.uint64
        xoshiro256+ state (:func:`stream_tuple`).

    Returns
    -------
    x : float
        Exponential variate of mean 1, > 0 (a free path in mean free paths,
        dimensionless).
    st : tuple of numpy.uint64
        The state after the draw (one output, more when the fast test fails).
    """
    while True:
        b, st = u64(st)
        i = int(b >> _S56)  # layer, from the top 8 bits
        j = (b >> _S4) & _M52  # point in the layer, from the next 52 bits
        x = (float(j) + 0.5) * _ZIG_W[i]
        if j < _ZIG_K[i]:
            return x, st
        u, st = uniform(st)
        if i == 0:  # beyond the base box: the tail past r
            return _ZIG_R - np.log(u), st
        if _ZIG_F[i] + u * (_ZIG_F[i - 1] - _ZIG_F[i]) < np.exp(-x):
            return x, st
