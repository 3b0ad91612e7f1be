"""The original C MCML 1.2.2 as a reference, run on an sss stack.

MCML (Wang, Jacques and Zheng 1995) is not part of sss and is not needed to use it. Given
the path of an MCML 1.2.2 executable built by the user, :func:`run_mcml` writes MCML's
input file (``.mci``, file version 1.0) for a :class:`sss.Stack` at normal incidence,
runs it, and reads back the CPU time it took and the totals of its output file
(``.mco``): specular and diffuse reflectance, absorbed fraction and total transmittance.
:mod:`sss.bench` uses it (``--mcml PATH``) to measure the speed ratio to MCML on the
same machine, in the same run.

Conventions of the translation:

- A layer given by ``thickness, mu_a, mu_s`` keeps its values (lengths in MCML's cm);
  one given by ``optical_depth, albedo`` gets ``mu_t = 1`` per cm, so ``d = tau``,
  ``mu_a = 1 - albedo``, ``mu_s = albedo``.
- MCML has no semi-infinite layer: an infinite last layer becomes
  ``SEMI_INFINITE_CM`` thick, through which no weight is transmitted in practice.
- The recording grid (``dz, dr, nz, nr, na``) is that of MCML's ``sample.mci``. MCML
  scores every absorption and exit in its grids, so its timing includes them; sss reads
  only the totals.
"""

from __future__ import annotations

import math
import os
import subprocess
from dataclasses import dataclass
from pathlib import Path

from .stack import Stack

__all__ = ["SEMI_INFINITE_CM", "MCMLRun", "mci_text", "read_mco_totals", "run_mcml"]

#: Thickness (cm) written for a semi-infinite last layer.
SEMI_INFINITE_CM = 1e8

#: Recording grid of MCML's sample.mci: dz, dr (cm), and nz, nr, na.
GRID = (0.01, 0.01, 40, 50, 1)


def _layer_values(layer) -> tuple[float, float, float, float, float]:
    """``(n, mu_a, mu_s, g, d)`` of one layer in MCML's units (1/cm, cm)."""
    if layer.thickness is not None:
        mu_a, mu_s, d = float(layer.mu_a), float(layer.mu_s), float(layer.thickness)
    else:
        mu_a, mu_s, d = 1.0 - layer.albedo, layer.albedo, layer.optical_depth
    if math.isinf(d):
        d = SEMI_INFINITE_CM
    return layer.n, mu_a, mu_s, layer.g, d


def mci_text(stack: Stack, photons: int, output_name: str) -> str:
    """MCML input file (file version 1.0, one run) for ``stack`` at normal incidence.

    Parameters
    ----------
    stack : Stack
        The layers and ambient media.
    photons : int
        Photons of the run (>= 1).
    output_name : str
        Name of MCML's output file (ASCII), relative to the directory MCML runs in; no
        white space.

    Returns
    -------
    str
        The file's text.
    """
    if photons < 1:
        raise ValueError(f"photons = {photons} outside allowed range >= 1")
    if not output_name or any(c.isspace() for c in output_name):
        raise ValueError(f"output_name = {output_name!r}: needs a name without white space")
    dz, dr, nz, nr, na = GRID
    rows = [
        "1.0\t# file version",
        "1\t# number of runs",
        "",
        f"{output_name}\tA\t# output file name, ASCII",
        f"{int(photons)}\t# no. of photons",
        f"{dz!r}\t{dr!r}\t# dz, dr [cm]",
        f"{nz}\t{nr}\t{na}\t# no. of dz, dr, da",
        "",
        f"{len(stack.layers)}\t# number of layers",
        f"{stack.n_above!r}\t# n for medium above",
    ]
    for k, layer in enumerate(stack.layers):
        rows.append("\t".join(repr(float(v)) for v in _layer_values(layer)) + f"\t# layer {k + 1}")
    n_below = stack.layers[-1].n if stack.semi_infinite else stack.n_below
    rows.append(f"{float(n_below)!r}\t# n for medium below")
    return "\n".join(rows) + "\n"


_RAT_KEYS = ("R_specular", "R_diffuse", "absorbed", "T_total")


def read_mco_totals(path: str | os.PathLike) -> dict[str, float]:
    """The four totals of an MCML output file's ``RAT`` section.

    Returns
    -------
    dict
        ``R_specular``, ``R_diffuse``, ``absorbed`` and ``T_total`` (unscattered and
        diffuse transmittance together), fractions of the incident power.

    Raises
    ------
    ValueError
        If the file has no complete ``RAT`` section.
    """
    lines = Path(path).read_text(errors="replace").splitlines()
    for i, line in enumerate(lines):
        if line.startswith("RAT"):
            try:
                vals = [float(lines[i + 1 + k].split()[0]) for k in range(4)]
            except (IndexError, ValueError):
                break
            return dict(zip(_RAT_KEYS, vals, strict=True))
    raise ValueError(f"{path}: no RAT section with four totals (not an MCML 1.2.2 output file)")


@dataclass(frozen=True)
class MCMLRun:
    """One MCML run: its CPU time (s, user + system of the MCML process) and totals."""

    photons: int
    cpu_seconds: float
    totals: dict[str, float]


def run_mcml(
    executable: str | os.PathLike, stack: Stack, photons: int, workdir: str | os.PathLike
) -> MCMLRun:
    """Run MCML once on ``stack`` with ``photons`` photons, in ``workdir``.

    Parameters
    ----------
    executable : path
        An MCML 1.2.2 executable (it takes the input file as its first argument).
    stack : Stack
        The stack, at normal incidence.
    photons : int
        Photons to trace.
    workdir : path
        Existing directory for the input and output files (overwritten).

    Returns
    -------
    MCMLRun

    Raises
    ------
    RuntimeError
        If MCML fails or writes no readable output; the message has MCML's exit status
        and the end of its error output.
    """
    import resource  # Unix only; MCML's CPU time is that of the child process

    work = Path(workdir)
    mci = work / "sss_ref.mci"
    mco = work / "sss_ref.mco"
    mco.unlink(missing_ok=True)
    mci.write_text(mci_text(stack, photons, mco.name))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    proc = subprocess.run(
        [os.fspath(executable), mci.name],
        cwd=work,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        check=False,
    )
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if proc.returncode != 0 or not mco.exists():
        tail = proc.stderr.decode(errors="replace").strip()[-500:]
        raise RuntimeError(
            f"MCML ({executable}) failed on {mci}: exit status {proc.returncode}"
            + (f": {tail}" if tail else "; no output file")
        )
    try:
        totals = read_mco_totals(mco)
    except ValueError as exc:
        raise RuntimeError(f"MCML ({executable}): {exc}") from None
    return MCMLRun(photons=int(photons), cpu_seconds=cpu, totals=totals)
