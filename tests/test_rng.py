"""The random streams of the kernel: xoshiro256+ against an independent pure-Python
implementation of its published recurrence, SplitMix64 seeding, the open-interval
uniforms, and the ziggurat exponentials against the exponential distribution."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit
from scipy import stats

from sss import rng

MASK = (1 << 64) - 1


def _rotl(x: int, k: int) -> int:
    return ((x << k) | (x >> (64 - k))) & MASK


def _xoshiro256plus(s: list[int]) -> int:
    """One step of Blackman & Vigna's reference ``next()`` for xoshiro256+."""
    result = (s[0] + s[3]) & MASK
    t = (s[1] << 17) & MASK
    s[2] ^= s[0]
    s[3] ^= s[1]
    s[1] ^= s[2]
    s[0] ^= s[3]
    s[2] ^= t
    s[3] = _rotl(s[3], 45)
    return result


def _splitmix64(x: int) -> int:
    z = (x + 0x9E3779B97F4A7C15) & MASK
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK
    return z ^ (z >> 31)


def _reference_state(seed: int, stream: int) -> list[int]:
    x = _splitmix64(_splitmix64(seed) ^ stream)
    out = []
    for _ in range(4):
        x = (x + 0x9E3779B97F4A7C15) & MASK
        out.append(_splitmix64(x))
    return out


@njit
def _draw_u64(seed, stream, n):
    st = rng.stream_tuple(seed, stream)  # the state tuple stays in compiled code
    out = np.empty(n, dtype=np.uint64)
    for k in range(n):
        x, st = rng.u64(st)
        out[k] = x
    return out


@njit
def _draw(seed, stream, n, kind):
    st = rng.stream_tuple(seed, stream)
    out = np.empty(n)
    for k in range(n):
        if kind == 0:
            out[k], st = rng.uniform(st)
        else:
            out[k], st = rng.exponential(st)
    return out


@pytest.mark.parametrize("seed, stream", [(0, 0), (1, 7), (2**63 - 1, 2**40 + 3)])
def test_state_and_outputs_match_the_reference_recurrence(seed, stream):
    state = rng.stream_state(seed, stream)
    ref = _reference_state(seed, stream)
    assert [int(v) for v in state] == ref
    assert tuple(int(v) for v in rng.stream_tuple(seed, stream)) == tuple(ref)
    got = _draw_u64(seed, stream, 1000)
    want = [_xoshiro256plus(ref) for _ in range(1000)]
    assert [int(v) for v in got] == want


def test_uniforms_are_in_the_open_interval_and_uniform():
    u = _draw(11, 0, 1_000_000, 0)
    assert u.min() > 0.0 and u.max() < 1.0
    # the values are (k + 1/2) 2^-52 for the upper 52 bits k of the output
    k = u * 2.0**52 - 0.5
    assert np.array_equal(k, np.round(k))
    assert stats.kstest(u, "uniform").pvalue > 1e-3


def test_streams_of_different_ids_or_seeds_differ():
    a = _draw(1, 0, 100, 0)
    b = _draw(1, 1, 100, 0)
    c = _draw(2, 0, 100, 0)
    assert not np.array_equal(a, b) and not np.array_equal(a, c)
    assert abs(stats.pearsonr(a, b)[0]) < 0.4


def test_ziggurat_exponentials_follow_the_exponential_distribution():
    x = _draw(3, 9, 2_000_000, 1)
    assert x.min() > 0.0
    n = x.size
    # mean 1 and variance 1: z-scores from the sample's own standard error
    assert abs(x.mean() - 1.0) / (x.std() / np.sqrt(n)) < 4.0
    assert stats.kstest(x, "expon").pvalue > 1e-3
    # the tail past the ziggurat's base layer (r = 7.697) has probability exp(-r)
    tail = np.count_nonzero(x > rng._ZIG_R)
    p = np.exp(-rng._ZIG_R)
    assert abs(tail - n * p) < 5.0 * np.sqrt(n * p * (1 - p))
    # binned chi-square over equal-probability bins (wedges and tail included)
    edges = stats.expon.ppf(np.linspace(0.0, 1.0, 201))
    counts, _ = np.histogram(x, edges)
    chi2 = np.sum((counts - n / 200) ** 2 / (n / 200))
    assert stats.chi2.sf(chi2, 199) > 1e-4


def test_shared_kernels_state_their_fast_math():
    """numba compiles a function called from a fast-math caller with the caller's flags
    unless the function sets its own. The kernel compiles with ``contract``; every
    compiled function of the modules it shares with the analytic code must therefore say
    which flags it takes, or its cached code (and the analytic tables) would depend on
    which caller compiled it first."""
    from numba.core.registry import CPUDispatcher

    from sss import fresnel, kernel, nee, phase, rng

    missing = []
    for mod in (fresnel, phase, rng, nee, kernel):
        for name in dir(mod):
            fn = getattr(mod, name)
            if isinstance(fn, CPUDispatcher) and fn.__module__ == mod.__name__:
                opts = fn.targetoptions  # inlined ones compile with their caller's flags
                if "fastmath" not in opts and opts.get("inline") != "always":
                    missing.append(f"{mod.__name__}.{name}")
    assert not missing, missing
