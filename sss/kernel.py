"""The photon random walk (numba): one readable walk, per-chunk tallies.

A chunk is a fixed number of photons at one incident angle with its own random stream
(:mod:`sss.rng`), so its tallies do not depend on the thread that runs it. A *block* is
a fixed list of chunks run in parallel (``prange``) into per-chunk tally slots; the
caller reduces the slots in chunk order. Results are therefore bit-identical for any
thread count.

The hot path is compiled with ``fastmath={"contract"}``: the compiler may fuse a multiply
and an add into one FMA instruction (one rounding instead of two), and nothing else of
fast-math (no reassociation, no assumptions about NaN or infinity). The same machine gives
the same bits; CPUs with and without FMA may differ in the last bits. numba passes a
caller's fast-math flags on to the functions it compiles for it, so the functions the
kernel shares with other modules (Fresnel, Henyey-Greenstein density, random streams)
say ``fastmath=False``: otherwise their compiled (and cached) code, and so the analytic
tables, would depend on which caller compiled them first.

Coordinates. The walk tracks, per packet, its layer, its optical depth ``d`` below the
top of that layer (0..tau), and its direction ``(ux, uy, uz)`` with ``uz`` the cosine
from the *downward* normal (``uz > 0`` goes deeper). The incident light comes from
azimuth 0, so the refracted beam starts with ``ux = -sin(theta_t)``. On exit the
azimuth of the propagation direction, ``atan2(|uy|, ux)``, is the folded relative
azimuth of PHYSICS.md section 1 (0 = light side, pi = mirror side), above and below.

Per-chunk tally slots (one row per chunk of the block):

- ``tab``: ``(B, O, P, 8)``: per exit bin, 0/1 weight and squared weight leaving the top,
  2/3 the same through the bottom, 4/5 top with exactly one scattering and no internal
  reflection (direct single scatter), 6/7 the same through the bottom (the eight sums of
  a bin share one cache line).
- ``order``: ``(B, 2, K, O, P)`` weight by scattering order, top (0) and bottom (1).
- ``scalars``: ``(B, N_SCALARS)``, see the ``S_*`` indices.
- ``absorbed``: ``(B, 2, L)`` weight and per-photon squared weight absorbed per layer.

Each photon leaves at most once, so per-photon sums of squares give exact variances.
:func:`run_block` zeroes each chunk's slots just before its walk, so the slots are written
while they are in the cache.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from .fresnel import _fresnel_crossing, _fresnel_fraction
from .nee import nee_event
from .phase import _hg_sample
from .rng import exponential, stream_tuple, uniform

__all__ = [
    "run_block",
    "walk_chunk",
    "add_slots",
    "floor_kernel",
    "scatter",
    "N_SCALARS",
    "CHUNK_SIZE",
    "KERNEL_REVISION",
]

#: Photons per chunk (one random stream each). Part of the result's identity.
CHUNK_SIZE = 4096

#: Revision of the walk's numbers, raised with every change that alters the tallies of a
#: given seed (part of the result's identity: results files store it, and a file of
#: another revision is not resumed, so that one file never mixes cases of two walks).
#: 2: directions near the normal are rotated about themselves (:func:`scatter`).
#: 3: the Henyey-Greenstein density in its cancellation-free form (next-event tallies;
#: :func:`sss.phase.hg_density`).
#: 4: a matched top interface passes the incident cosine through unchanged
#: (:func:`sss.fresnel.refracted_cos`; near grazing incidence the packet had lost it, and
#: with it all its weight); internal reflections count toward the cap on events per
#: photon (``max_interactions``), as scatterings do.
KERNEL_REVISION = 4

#: Russian roulette: packets below this weight survive with probability 1/ROULETTE_M.
ROULETTE_THRESHOLD = 1e-4
ROULETTE_M = 10.0

# Scalar tally indices.
S_R_DIFFUSE = 0
S_R_DIFFUSE_SQ = 1
S_R_DIRECT = 2
S_R_DIRECT_SQ = 3
S_T_DIRECT = 4
S_T_DIRECT_SQ = 5
S_T_DIFFUSE = 6
S_T_DIFFUSE_SQ = 7
S_ROULETTE_GAIN = 8
S_ROULETTE_LOSS = 9
S_TRUNCATED = 10
S_INTERACTIONS = 11
N_SCALARS = 12

# Bin look-up without arccos / arctan2. The polar bin of an exit cosine ``c`` is the
# largest ``k`` with ``c <= cos(theta_k)`` (``theta_k = k * 90 / O`` degrees), and the
# azimuth bin of ``(ux, |uy|)`` the largest ``k`` whose edge ``phi_k = k * 180 / P`` it
# has reached, ``cos(phi_k) |uy| - sin(phi_k) ux >= 0``. A table over ``c``, and one
# over ``p = ux / (|ux| + |uy|)`` (monotone in the azimuth, no square root), with
# ``_CELLS`` cells per bin give a first guess that the comparisons with the edges
# (computed once per chunk) then settle exactly; cells rarely hold an edge, so the
# correction loops seldom run.
_CELLS = 8
_HALF_PI = 0.5 * np.pi


@njit(cache=True, error_model="numpy", fastmath=False)
def _bin_tables(n_theta: int, n_phi: int):
    """Bin edges and guess tables for the exit bins of :func:`walk_chunk`.

    Returns ``(cos_t, cos_p, sin_p, guess_t, guess_p)``: the cosines of the polar edges,
    the cosines and sines of the azimuth edges, and the bin at the upper end in ``c``
    (the lower end in azimuth) of each table cell, i.e. the smallest bin of the cell.
    The last edges are sentinels that no exit reaches (``cos_t[O] = -1``,
    ``cos_p[P] = -inf``, ``sin_p[P] = 0``), and the first ones (``cos_t[0] = 1``,
    ``cos_p[0] = 1``, ``sin_p[0] = 0``) no exit passes, so the correction loops of the
    walk need no test of the bin index.
    """
    cos_t = np.cos(np.arange(n_theta + 1) * (_HALF_PI / n_theta))
    ap = np.arange(n_phi + 1) * (np.pi / n_phi)
    cos_p = np.cos(ap)
    sin_p = np.sin(ap)
    m_t = _CELLS * n_theta
    guess_t = np.empty(m_t + 1, dtype=np.int64)
    k = n_theta - 1
    for j in range(m_t + 1):
        c = min(1.0, (j + 1.0) / m_t)
        while k > 0 and c > cos_t[k]:
            k -= 1
        guess_t[j] = k
    m_p = _CELLS * n_phi
    guess_p = np.empty(m_p + 1, dtype=np.int64)
    k = 0
    for j in range(m_p + 1):
        p = max(-1.0, 1.0 - 2.0 * j / m_p)  # direction (p, 1 - |p|)
        while k < n_phi - 1 and cos_p[k + 1] * (1.0 - abs(p)) - sin_p[k + 1] * p >= 0.0:
            k += 1
        guess_p[j] = k
    cos_t[n_theta] = -1.0  # below every exit cosine (>= 0)
    cos_p[n_phi] = -np.inf  # -inf * |uy| - 0 * ux is -inf or NaN: never >= 0
    sin_p[n_phi] = 0.0
    return cos_t, cos_p, sin_p, guess_t, guess_p


# Azimuth: psi = 2 pi u - pi, uniform on [-pi, pi), is reduced exactly to one of 16
# sectors (the top 4 bits of u) and an angle |t| <= pi/16 from the sector's centre c_k;
# cos t and sin t are their Taylor polynomials (truncation error below 1e-17) and the
# sector's rotation is applied with the tabulated cosine and sine of c_k: no branch,
# one draw, a few ulp from libm.
_SECTORS = 16
_SECTOR_CENTRES = (np.arange(_SECTORS) + 0.5) * (2.0 * np.pi / _SECTORS) - np.pi
_SECTOR_COS = np.cos(_SECTOR_CENTRES)
_SECTOR_SIN = np.sin(_SECTOR_CENTRES)
# Taylor coefficients of sin t (odd powers) and cos t (even powers)
_S3, _S5, _S7 = (-1.0 / 6.0, 1.0 / 120.0, -1.0 / 5040.0)
_S9, _S11 = (1.0 / 362880.0, -1.0 / 39916800.0)
_C2, _C4, _C6 = (-1.0 / 2.0, 1.0 / 24.0, -1.0 / 720.0)
_C8, _C10 = (1.0 / 40320.0, -1.0 / 3628800.0)


@njit(cache=True, error_model="numpy", inline="always", fastmath={"contract"})
def _cos_sin_psi(u: float) -> tuple[float, float]:
    """``(cos psi, sin psi)`` of ``psi = 2 pi u - pi`` for ``u`` in [0, 1)."""
    v = u * _SECTORS
    k = int(v)
    t = (v - k - 0.5) * (2.0 * np.pi / _SECTORS)
    z = t * t
    sn = t * (1.0 + z * (_S3 + z * (_S5 + z * (_S7 + z * (_S9 + z * _S11)))))
    cs = 1.0 + z * (_C2 + z * (_C4 + z * (_C6 + z * (_C8 + z * _C10))))
    ck = _SECTOR_COS[k]
    sk = _SECTOR_SIN[k]
    return ck * cs - sk * sn, sk * cs + ck * sn


@njit(cache=True, error_model="numpy", inline="always", fastmath={"contract"})
def scatter(st, ux: float, uy: float, uz: float, g: float):
    """New direction and random state ``(ux, uy, uz, st)`` after a Henyey-Greenstein
    scattering event (2 random draws from the state tuple ``st``, :mod:`sss.rng`).

    The polar cosine ``ct`` comes from :func:`sss.phase.hg_sample`, the azimuth ``psi``
    is uniform (its cosine and sine from :func:`_cos_sin_psi`), and the direction is
    rotated about the old one with the formulae of MCML's ``Spin``: with
    ``sin_t = sqrt(1 - ct^2)`` and ``sw = sqrt(1 - uz^2)``, the new ``uz`` is
    ``uz ct - sin_t cos(psi) sw`` and the tangential parts carry ``f = sin_t / sw``. The
    new ``uz`` needs only ``sw`` of the old one (one square root, no division, on the
    chain of dependent operations from one scattering to the next); the division for
    ``f`` runs beside it.

    Within 0.26 degrees of a pole (``|uz| > 0.99999``), where ``1 - uz^2`` loses its
    digits, ``sw`` is taken as ``sqrt(ux^2 + uy^2)`` (exact there); only a direction
    along the axis (``sw < 1e-150``, e.g. normal incidence: ``sw = 0``) takes the axis as
    the frame, which is exact since the azimuth is uniform. (Taking every direction of that
    cone as the axis, as this kernel once did, forgot its tilt: a bias of a few percent
    in the near-normal BTDF bins of media with ``g >= 0.999``.)
    """
    xi, st = uniform(st)
    ct = _hg_sample(xi, g)
    xi, st = uniform(st)
    cp, sp = _cos_sin_psi(xi)
    sin_t = np.sqrt(max(0.0, 1.0 - ct * ct))
    if abs(uz) > 0.99999:
        sw = np.sqrt(ux * ux + uy * uy)
        if sw < 1e-150:  # on the axis (to within a tilt no tally can see)
            return sin_t * cp, sin_t * sp, (ct if uz > 0.0 else -ct), st
    else:
        sw = np.sqrt(1.0 - uz * uz)
    f = sin_t / sw
    nux = f * (ux * uz * cp - uy * sp) + ux * ct
    nuy = f * (uy * uz * cp + ux * sp) + uy * ct
    nuz = uz * ct - (sin_t * cp) * sw
    return nux, nuy, nuz, st


@njit(cache=True, error_model="numpy", fastmath={"contract"})
def walk_chunk(
    tau,
    albedo,
    g,
    n,
    cos_i,
    n_photons,
    seed,
    stream_id,
    max_order,
    max_interactions,
    tab,
    order,
    scalars,
    absorbed,
    nee,
    esc_top,
    esc_bottom,
    cos_phi,
    sin_phi,
    nee_tab,
    nee_order,
):
    """Walk ``n_photons`` packets at incidence cosine ``cos_i`` into one chunk's slots.

    Parameters
    ----------
    tau, albedo, g : numpy.ndarray
        Per-layer optical depth (inf allowed for the last), albedo, HG asymmetry.
    n : numpy.ndarray
        Indices ``[n_above, n_0, ..., n_{L-1}, n_below]``.
    cos_i : float
        Cosine of the incident polar angle outside the stack.
    n_photons, seed, stream_id, max_order, max_interactions : int
        Packets to launch, random stream key, order entries, cap on events per photon
        (scatterings and internal reflections).
    tab, order, scalars, absorbed : numpy.ndarray
        This chunk's tally slots (``(O, P, 8)``, ``(2, K, O, P)``, ``(N_SCALARS,)``,
        ``(2, L)``), accumulated into.
    nee : bool
        Also score the next-event estimator (:mod:`sss.nee`) at every scattering event.
    esc_top, esc_bottom : numpy.ndarray
        Packed escape tables ``(L, 10, O)`` toward the table directions above and below
        (:func:`sss.escape.escape_tables`); ``esc_bottom`` is ignored for a semi-infinite
        stack.
    cos_phi, sin_phi : numpy.ndarray
        Cosines and sines of the azimuth bin centres, ``(P,)``.
    nee_tab, nee_order : numpy.ndarray
        Next-event slots ``(8, O, P)`` (sums like ``tab``'s, values at bin centres) and
        ``(2, K, O, P)``; unused (any shape) when ``nee`` is False.
    """
    st = stream_tuple(seed, stream_id)  # the random state, kept in registers
    bottom_open = not np.isinf(tau[tau.shape[0] - 1])
    nee_buf = np.zeros((2, nee_tab.shape[1], nee_tab.shape[2]))
    buf_top = nee_buf[0]
    buf_bottom = nee_buf[1]
    order_top = nee_order[0]
    order_bottom = nee_order[1]
    single_top = nee_tab[4:6]
    single_bottom = nee_tab[6:8]
    n_layers = tau.shape[0]
    # Specular reflection at the top is taken deterministically: every packet enters
    # with the transmitted weight, refracted into layer 0.
    r_spec, m0 = _fresnel_crossing(cos_i, n[0], n[1])
    w_in = 1.0 - r_spec
    if w_in <= 0.0:
        return
    ux0 = -np.sqrt(max(0.0, 1.0 - cos_i * cos_i)) * n[0] / n[1]
    # Index ratios n1 / n2 of the interface below (eta_down) and above (eta_up) each layer
    eta_down = np.empty(tau.shape[0])
    eta_up = np.empty(tau.shape[0])
    for k in range(tau.shape[0]):
        eta_down[k] = n[k + 1] / n[k + 2]
        eta_up[k] = n[k + 1] / n[k]
    photon_abs = np.zeros(n_layers)
    n_theta = tab.shape[0]
    n_phi = tab.shape[1]
    cos_t, cos_p, sin_p, guess_t, guess_p = _bin_tables(n_theta, n_phi)
    n_cells = n_theta * n_phi
    tab_flat = tab.reshape(tab.size)  # views of the slots (O, P, 8), (2, K, O, P), C order
    order_flat = order.reshape(order.size)
    cells_t = float(_CELLS * n_theta)  # guess-table cells per unit of exit cosine
    cells_p = 0.5 * _CELLS * n_phi  # per unit of 1 - ux / (|ux| + |uy|)
    gain = 0.0
    loss = 0.0
    truncated = 0.0
    interactions = 0
    for _ in range(n_photons):
        w = w_in
        layer = 0
        d = 0.0
        ux = ux0
        uy = 0.0
        uz = m0
        reflected = False
        steps = 0
        cap = max_interactions  # events left: scatterings, and one less per reflection
        # Properties of the current layer, kept in locals while the packet is in it.
        tau_k = tau[0]
        a_k = albedo[0]
        g_k = g[0]
        abs_k = 0.0
        s, st = exponential(st)  # remaining optical path (mean free paths)
        while True:
            # Free flights and interactions inside the current layer, until the remaining
            # optical path reaches an interface. The depth it reaches is compared with the
            # layer's boundaries (no division unless the packet reaches an interface; d
            # stays in [0, tau_k], so for either sign of uz one of the two bounds holds
            # trivially and the test needs no branch on the direction).
            d_new = d + s * uz
            rare = False
            while 0.0 < d_new < tau_k or uz == 0.0:
                # Interaction inside the layer: absorb (1 - albedo) of the weight.
                d = d_new
                steps += 1
                dw = w * (1.0 - a_k)
                abs_k += dw
                w -= dw
                if nee:  # expected escape toward every table direction, before scattering
                    ko = min(steps, max_order) - 1
                    direct = steps == 1 and not reflected
                    nee_event(
                        esc_top, False, cos_phi, sin_phi, layer, d, tau_k, ux, uy, uz, g_k,
                        w, direct, buf_top, order_top, ko, single_top,
                    )  # fmt: skip
                    if bottom_open:
                        nee_event(
                            esc_bottom, True, cos_phi, sin_phi, layer, d, tau_k, ux, uy, uz,
                            g_k, w, direct, buf_bottom, order_bottom, ko, single_bottom,
                        )  # fmt: skip
                ux, uy, uz, st = scatter(st, ux, uy, uz, g_k)
                if w < ROULETTE_THRESHOLD or steps >= cap:
                    rare = True
                    break
                s, st = exponential(st)  # remaining optical path (mean free paths)
                d_new = d + s * uz
            if rare:
                if w < ROULETTE_THRESHOLD:  # unbiased Russian roulette
                    if w == 0.0:
                        break
                    xi, st = uniform(st)
                    if xi * ROULETTE_M < 1.0:
                        gain += w * (ROULETTE_M - 1.0)
                        w *= ROULETTE_M
                    else:
                        loss += w
                        break
                if steps >= cap:
                    truncated += w
                    break
                s, st = exponential(st)
                continue
            # Reach the interface; carry the rest of the optical path across it.
            down = uz > 0.0
            s = max(0.0, s - ((tau_k - d) if down else -d) / uz)
            d = tau_k if down else 0.0
            eta = eta_down[layer] if down else eta_up[layer]  # n1 / n2
            c_out = abs(uz)
            if eta != 1.0:
                num, den, c_t = _fresnel_fraction(c_out, eta)
                reflect = c_t < 0.0  # total internal reflection draws no number
                if not reflect:
                    xi, st = uniform(st)
                    reflect = xi * den < num  # xi < F
                if reflect:
                    uz = -uz  # Fresnel reflection back into the layer
                    reflected = True
                    cap -= 1  # a clear slab near its critical angle reflects ~1/(1 - F) times
                    if steps >= cap:
                        truncated += w
                        break
                    continue
                ux *= eta  # Snell: the tangential part scales by n1 / n2
                uy *= eta
                uz = c_t if down else -c_t
                c_out = c_t
            photon_abs[layer] += abs_k
            abs_k = 0.0
            layer += 1 if down else -1
            if layer == n_layers or layer < 0:  # leaves the stack
                side = 0 if layer < 0 else 1
                ww = w * w
                if steps == 0:  # unscattered: a delta, kept out of the bins
                    k = S_R_DIRECT if side == 0 else S_T_DIRECT
                    scalars[k] += w
                    scalars[k + 1] += ww
                    break
                # Exit bins (see _bin_tables; written out here: a helper taking the
                # tables would cost reference counting on every exit). The indices are
                # unsigned, and the tallies flat views, so that no access carries the
                # code for negative indices.
                c = min(c_out, 1.0)
                it = guess_t[np.uint64(c * cells_t)]
                while c <= cos_t[np.uint64(it + 1)]:  # sentinels bound both loops
                    it += 1
                while c > cos_t[np.uint64(it)]:
                    it -= 1
                a = abs(uy)
                den = abs(ux) + a
                ip = 0  # along the normal: no azimuth
                if den > 0.0:
                    ip = guess_p[np.uint64((1.0 - ux / den) * cells_p)]
                    while cos_p[np.uint64(ip + 1)] * a - sin_p[np.uint64(ip + 1)] * ux >= 0.0:
                        ip += 1
                    while cos_p[np.uint64(ip)] * a - sin_p[np.uint64(ip)] * ux < 0.0:
                        ip -= 1
                cell = it * n_phi + ip
                j = np.uint64(8 * cell + 2 * side)
                tab_flat[j] += w
                tab_flat[j + np.uint64(1)] += ww
                ko = min(steps, max_order) - 1
                order_flat[np.uint64((side * max_order + ko) * n_cells + cell)] += w
                if steps == 1 and not reflected:  # direct single scatter
                    tab_flat[j + np.uint64(4)] += w
                    tab_flat[j + np.uint64(5)] += ww
                k = S_R_DIFFUSE if side == 0 else S_T_DIFFUSE
                scalars[k] += w
                scalars[k + 1] += ww
                break
            tau_k = tau[layer]
            a_k = albedo[layer]
            g_k = g[layer]
            d = 0.0 if down else tau_k
        if layer >= 0 and layer < n_layers:
            photon_abs[layer] += abs_k
        interactions += steps
        if nee:  # per-photon next-event sums and squares, zeroed for the next photon
            for side in range(2):
                for it in range(nee_buf.shape[1]):
                    for ip in range(nee_buf.shape[2]):
                        v = nee_buf[side, it, ip]
                        nee_tab[2 * side, it, ip] += v
                        nee_tab[2 * side + 1, it, ip] += v * v
                        nee_buf[side, it, ip] = 0.0
        for k in range(n_layers):  # per-photon sums (and squares), zeroed for the next
            pa = photon_abs[k]
            absorbed[0, k] += pa
            absorbed[1, k] += pa * pa
            photon_abs[k] = 0.0
    scalars[S_ROULETTE_GAIN] += gain
    scalars[S_ROULETTE_LOSS] += loss
    scalars[S_TRUNCATED] += truncated
    scalars[S_INTERACTIONS] += interactions


@njit(parallel=True, cache=True, error_model="numpy", nogil=True, fastmath=False)
def run_block(
    tau,
    albedo,
    g,
    n,
    task_scene,
    task_cos_i,
    task_photons,
    task_seed,
    task_stream,
    max_order,
    max_interactions,
    tab,
    order,
    scalars,
    absorbed,
    esc_top,
    esc_bottom,
    cos_phi,
    sin_phi,
    nee_tab,
    nee_order,
    nee=False,
):
    """Run a block of chunks in parallel, one tally slot per chunk.

    The block may mix scenes (the cases of a sweep): ``tau``, ``albedo``, ``g`` are
    ``(S, L)``, ``n`` is ``(S, L + 2)`` and ``esc_top``/``esc_bottom`` ``(S, L, 10, O)``, and
    chunk ``b`` walks scene ``task_scene[b]`` at incidence cosine ``task_cos_i[b]`` with
    ``task_photons[b]`` photons from stream ``(task_seed[b], task_stream[b])``. The slot
    arrays have the block size as their first axis; each chunk's slots are zeroed here,
    just before its walk, so they need not be initialized (and are in the cache when the
    walk writes them).

    Parameters
    ----------
    tau, albedo, g : numpy.ndarray
        Per scene and layer, ``(S, L)``: optical depth (dimensionless, ``inf`` allowed
        for the last layer), single-scattering albedo and HG asymmetry (dimensionless).
    n : numpy.ndarray
        Refractive indices ``[n_above, n_0, ..., n_{L-1}, n_below]`` per scene
        (dimensionless), ``(S, L + 2)``.
    task_scene : numpy.ndarray
        Scene index of each chunk, int64 ``(B,)``.
    task_cos_i : numpy.ndarray
        Cosine of each chunk's incident polar angle outside the stack, ``(B,)``.
    task_photons : numpy.ndarray
        Photons of each chunk, int64 ``(B,)``.
    task_seed, task_stream : numpy.ndarray
        Random stream key ``(seed, stream_id)`` of each chunk, int64 ``(B,)``.
    max_order : int
        Scattering-order entries ``K`` (the last collects orders ``>= K``).
    max_interactions : int
        Cap on events per photon: scatterings and internal (Fresnel) reflections.
    tab, order, scalars, absorbed : numpy.ndarray
        Tally slots ``(B, O, P, 8)``, ``(B, 2, K, O, P)``, ``(B, N_SCALARS)`` and
        ``(B, 2, L)`` (layouts in the module docstring), overwritten.
    esc_top, esc_bottom : numpy.ndarray
        Packed escape tables per scene, ``(S, L, 10, O)`` (used only with ``nee``).
    cos_phi, sin_phi : numpy.ndarray
        Cosine and sine of the azimuth bin centres, ``(P,)`` (used only with ``nee``).
    nee_tab, nee_order : numpy.ndarray
        Next-event slots ``(B, 8, O, P)`` and ``(B, 2, K, O, P)``, overwritten; with
        ``nee`` off, placeholders of size 1 per chunk.
    nee : bool, optional
        Also score the next-event estimator (last, keyword). Left out, it is the
        constant False of a separate compilation (numba compiles an omitted argument as
        its default), whose walk has no estimator code at all (about 2% faster on shallow
        scenes), and compiled only when first used, like the estimator's.
    """
    for b in prange(task_cos_i.shape[0]):
        k = task_scene[b]
        tab[b][...] = 0.0
        order[b][...] = 0.0
        scalars[b][...] = 0.0
        absorbed[b][...] = 0.0
        nee_tab[b][...] = 0.0
        nee_order[b][...] = 0.0
        walk_chunk(
            tau[k],
            albedo[k],
            g[k],
            n[k],
            task_cos_i[b],
            task_photons[b],
            task_seed[b],
            task_stream[b],
            max_order,
            max_interactions,
            tab[b],
            order[b],
            scalars[b],
            absorbed[b],
            nee,
            esc_top[k],
            esc_bottom[k],
            cos_phi,
            sin_phi,
            nee_tab[b],
            nee_order[b],
        )


@njit(cache=True, error_model="numpy", inline="always")
def _add_into(acc, part):
    a = acc.reshape(acc.size)
    b = part.reshape(part.size)
    for i in range(a.size):
        a[i] += b[i]


@njit(cache=True, error_model="numpy", nogil=True, fastmath=False)
def add_slots(tab, order, scalars, absorbed, nee_tab, nee_order, s_tab, s_order, s_scalars,
              s_absorbed, s_nee_tab, s_nee_order, k0, k1):  # fmt: skip
    """Add the chunk slots ``k0 .. k1 - 1`` of a block, one after the other, into one
    group's tallies (the canonical chunk-order sum of :func:`sss.engine.run_many`).

    Parameters
    ----------
    tab, order, scalars, absorbed, nee_tab, nee_order : numpy.ndarray
        One group's tally arrays (:meth:`sss.engine.RunPlan.empty_tally`), added into.
    s_tab, s_order, s_scalars, s_absorbed, s_nee_tab, s_nee_order : numpy.ndarray
        The block's slots of :func:`run_block` (the chunk as first axis).
    k0, k1 : int
        First and one past the last slot to add.
    """
    for k in range(k0, k1):
        _add_into(tab, s_tab[k])
        _add_into(order, s_order[k])
        _add_into(scalars, s_scalars[k])
        _add_into(absorbed, s_absorbed[k])
        _add_into(nee_tab, s_nee_tab[k])
        _add_into(nee_order, s_nee_order[k])


@njit(cache=True, error_model="numpy", fastmath={"contract"})
def _floor_chunk(n_interactions, g, seed, stream_id):
    """``n_interactions`` free paths and scatterings of one packet (no boundaries, no
    tallies). All three direction cosines feed the result, so the compiler cannot drop
    any part of the rotation."""
    st = stream_tuple(seed, stream_id)
    ux = 0.0
    uy = 0.0
    uz = 1.0
    acc = 0.0
    for _ in range(n_interactions):
        s, st = exponential(st)
        ux, uy, uz, st = scatter(st, ux, uy, uz, g)
        acc += s * uz
    return acc + ux + uy


@njit(parallel=True, cache=True, error_model="numpy", fastmath=False)
def floor_kernel(n_chunks, interactions_per_chunk, g, seed):
    """The irreducible work of interactions only: random draws, free path, HG sample,
    azimuth and rotation.

    The same code as the walk (:func:`sss.rng.exponential`, :func:`scatter`), run
    from a ``prange`` like :func:`run_block` so that both are compiled alike. Used by the
    benchmark as the speed floor the engine is compared with.

    Parameters
    ----------
    n_chunks : int
        Packets to run, one per chunk; chunk ``c`` draws from stream ``(seed, c)``.
    interactions_per_chunk : int
        Free paths and scatterings of each packet.
    g : float
        HG asymmetry of the scatterings (dimensionless, in (-1, 1)).
    seed : int
        Seed of the random streams.

    Returns
    -------
    float
        A checksum of the final directions and paths (no physical meaning: it keeps the
        compiler from dropping the work).
    """
    out = np.zeros(n_chunks)
    for c in prange(n_chunks):
        out[c] = _floor_chunk(interactions_per_chunk, g, seed, c)
    return out.sum()
