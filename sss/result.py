"""The result of a simulation: BRDF/BTDF tables with standard errors and the totals.

Shapes use ``T = len(theta_i)``, ``O = theta_o_bins``, ``P = phi_bins``,
``K = max_order`` and ``L = n_layers``. Angles are in degrees; BRDF/BTDF values are in
1/sr and are bin averages ``f_b = W_b / (N * Omega_perp_b)`` (PHYSICS.md section 2);
totals are fractions of the incident power.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .stack import Stack

__all__ = ["Result", "TABLE_FIELDS", "TOTAL_FIELDS", "NEE_TABLE_FIELDS", "NEE_ORDER_FIELDS"]

#: Table fields, each of shape ``(T, O, P)`` (orders: ``(K, T, O, P)``), in 1/sr.
TABLE_FIELDS = (
    "brdf",
    "brdf_stderr",
    "brdf_single_direct",
    "brdf_single_direct_stderr",
    "btdf",
    "btdf_stderr",
    "btdf_single_direct",
    "btdf_single_direct_stderr",
)

#: Per-incident-angle totals, each of shape ``(T,)``, fractions of incident power.
TOTAL_FIELDS = (
    "R_specular",
    "R_direct",
    "R_direct_stderr",
    "R_diffuse",
    "R_diffuse_stderr",
    "T_direct",
    "T_direct_stderr",
    "T_diffuse",
    "T_diffuse_stderr",
)


#: Next-event tables (values at bin centres), each ``(T, O, P)``; filled only when
#: ``estimator == "next-event"``.
NEE_TABLE_FIELDS = (
    "brdf_nee",
    "brdf_nee_stderr",
    "brdf_nee_single_direct",
    "brdf_nee_single_direct_stderr",
    "btdf_nee",
    "btdf_nee_stderr",
    "btdf_nee_single_direct",
    "btdf_nee_single_direct_stderr",
)

#: Next-event tables by order, each ``(K, T, O, P)``.
NEE_ORDER_FIELDS = ("brdf_nee_order", "btdf_nee_order")


@dataclass
class Result:
    """Tables and totals of one simulated scene.

    Tables are in 1/sr; the totals (``R_*``, ``T_*``, ``absorbed``, the ``ledger`` terms)
    are fractions of the incident power (dimensionless); each ``*_stderr`` has the units
    of its quantity.

    Attributes
    ----------
    stack : Stack
        The simulated stack.
    theta_i : numpy.ndarray
        Incident polar angles, degrees, shape ``(T,)``.
    theta_o_edges, phi_edges : numpy.ndarray
        Bin edges in degrees: polar angle 0..90 (``O + 1``), relative azimuth folded
        onto 0..180 (``P + 1``); phi = 0 is the light's side, 180 the mirror side.
    brdf, brdf_stderr : numpy.ndarray
        Diffuse BRDF (specular and every unscattered path excluded) and its standard
        error, 1/sr, ``(T, O, P)``.
    brdf_order : numpy.ndarray
        BRDF by scattering order, ``(K, T, O, P)``: entry ``k`` is order ``k + 1``, the
        last entry collects orders ``>= K``. Sums to ``brdf``.
    brdf_single_direct, brdf_single_direct_stderr : numpy.ndarray
        Paths with exactly one scattering event and no reflection inside the stack,
        the part :func:`sss.analytic.single_scatter_brdf` predicts exactly.
    btdf, btdf_stderr, btdf_order, btdf_single_direct, btdf_single_direct_stderr
        The same below the stack (zero for a semi-infinite stack).
    R_specular : numpy.ndarray
        Fresnel reflectance of the top interface at ``theta_i`` (deterministic), ``(T,)``.
    R_direct, R_direct_stderr : numpy.ndarray
        Unscattered light leaving the top after internal reflections (a delta in the
        mirror direction, not binned), ``(T,)``.
    R_diffuse, R_diffuse_stderr : numpy.ndarray
        Scattered light leaving the top (the BRDF integrated), ``(T,)``.
    T_direct, T_direct_stderr : numpy.ndarray
        Unscattered light leaving the bottom, ``(T,)``.
    T_diffuse, T_diffuse_stderr : numpy.ndarray
        Scattered light leaving the bottom, ``(T,)``.
    absorbed, absorbed_stderr : numpy.ndarray
        Weight absorbed in each layer, ``(T, L)``.
    ledger : dict of numpy.ndarray
        Energy bookkeeping per incident angle: ``roulette_gain`` (weight created by
        surviving roulette), ``roulette_loss`` (weight of terminated packets),
        ``truncated`` (weight of packets stopped at the cap on events, scatterings and
        internal reflections, per photon) and
        ``closure`` = 1 - (all outgoing, absorbed, truncated and roulette terms);
        zero up to rounding on every run.
    photons : int
        Photons launched per incident angle.
    interactions : numpy.ndarray
        Scattering/absorption events per incident angle, ``(T,)`` (int64).
    seed : int
        Seed of the random streams.
    wall_time : float
        Seconds spent in the simulation.
    rng : str
        Name of the random generator.
    chunk_size : int
        Photons per independent random stream.
    max_interactions : int
        Cap on events per photon: scatterings and internal (Fresnel) reflections.
    method : str
        The method that produced the tables: ``"monte-carlo"`` (:func:`sss.simulate`, the
        default), or ``"single-scattering"`` or ``"diffusion"`` (deterministic models
        picked or forced by :func:`sss.auto.solve`, with zero standard errors).
    info : dict
        Free-form notes (e.g. the reason for a method choice).
    estimator : str
        ``"binned"``, or ``"next-event"`` when the ``*_nee`` fields are filled.
    brdf_nee, brdf_nee_stderr, brdf_nee_order, brdf_nee_single_direct, ...
        The next-event estimates of the BRDF (and ``btdf_nee...`` of the BTDF) at the
        bin *centres* (not bin averages), 1/sr, same shapes as the binned tables;
        ``None`` unless ``estimator == "next-event"``.
    """

    stack: Stack
    theta_i: np.ndarray
    theta_o_edges: np.ndarray
    phi_edges: np.ndarray
    brdf: np.ndarray
    brdf_stderr: np.ndarray
    brdf_order: np.ndarray
    brdf_single_direct: np.ndarray
    brdf_single_direct_stderr: np.ndarray
    btdf: np.ndarray
    btdf_stderr: np.ndarray
    btdf_order: np.ndarray
    btdf_single_direct: np.ndarray
    btdf_single_direct_stderr: np.ndarray
    R_specular: np.ndarray
    R_direct: np.ndarray
    R_direct_stderr: np.ndarray
    R_diffuse: np.ndarray
    R_diffuse_stderr: np.ndarray
    T_direct: np.ndarray
    T_direct_stderr: np.ndarray
    T_diffuse: np.ndarray
    T_diffuse_stderr: np.ndarray
    absorbed: np.ndarray
    absorbed_stderr: np.ndarray
    ledger: dict
    photons: int
    interactions: np.ndarray
    seed: int
    wall_time: float
    rng: str
    chunk_size: int
    max_interactions: int
    method: str = "monte-carlo"
    info: dict = field(default_factory=dict)
    estimator: str = "binned"
    brdf_nee: np.ndarray | None = None
    brdf_nee_stderr: np.ndarray | None = None
    brdf_nee_order: np.ndarray | None = None
    brdf_nee_single_direct: np.ndarray | None = None
    brdf_nee_single_direct_stderr: np.ndarray | None = None
    btdf_nee: np.ndarray | None = None
    btdf_nee_stderr: np.ndarray | None = None
    btdf_nee_order: np.ndarray | None = None
    btdf_nee_single_direct: np.ndarray | None = None
    btdf_nee_single_direct_stderr: np.ndarray | None = None

    @property
    def max_order(self) -> int:
        """Number of order entries ``K``."""
        return int(self.brdf_order.shape[0])

    @property
    def theta_o_centers(self) -> np.ndarray:
        """Polar bin centres, degrees."""
        return 0.5 * (self.theta_o_edges[1:] + self.theta_o_edges[:-1])

    @property
    def phi_centers(self) -> np.ndarray:
        """Azimuth bin centres, degrees."""
        return 0.5 * (self.phi_edges[1:] + self.phi_edges[:-1])

    def total(self) -> np.ndarray:
        """``R_specular + R_direct + R_diffuse + T_direct + T_diffuse + sum(absorbed)``."""
        return (
            self.R_specular
            + self.R_direct
            + self.R_diffuse
            + self.T_direct
            + self.T_diffuse
            + self.absorbed.sum(axis=1)
        )
