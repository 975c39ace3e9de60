"""The quadratic constraints (QCs) eq. (9) can carry, one registry entry each.

A variant says what it needs: which :class:`certify.bounds.SectorBounds` fields it reads (and
whether the bounds must be ``structured``), and which multipliers it adds to the S-procedure.
``certify.lmi.assemble``, ``certify.search`` and ``rossgc certify --variant/--nn-qc`` all read
these dicts; a new variant is one more entry here plus its assembly step. ``certify.check``
re-reads the variant names on its own (it shares no code with the LMI path).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["NN_QCS", "QC_VARIANTS", "NnQc", "SectorQc", "get_nn_qc", "get_sector_qc", "help_text"]


@dataclass(frozen=True)
class SectorQc:
    """A sector QC on the uncertain entries of J_zeta (paper eq. 9).

    Attributes
    ----------
    name : str
        ``--variant`` value, stored as the certificate's ``qc_variant``.
    max_abs_radius : bool
        True: radius rho = max(|lo|, |hi|) (c-bar of eq. 9 as written); False: rho = (hi - lo) / 2.
    exact_centres : bool
        True: entries of zero width stay in A and B as known constants; False: only lifted
        entries keep their centre (eq. 9 treats every nonzero entry as an uncertain sector).
    bound_fields : tuple of str
        The :class:`~certify.bounds.SectorBounds` fields :func:`certify.lmi.assemble` reads;
        ``channels`` means bounds made with ``structured=True`` (see :attr:`structured`).
    multipliers : tuple of str
        The :class:`~certify.lmi.LmiResult` multiplier fields it fills besides the NN QC's gamma:
        ``lam`` (one per lifted entry), ``mu`` (one per structured channel).
    summary : str
        One line for ``--help``.
    """

    name: str
    max_abs_radius: bool
    exact_centres: bool
    bound_fields: tuple[str, ...]
    multipliers: tuple[str, ...]
    summary: str

    @property
    def structured(self) -> bool:
        """Needs structured bounds: one scalar uncertainty (multiplier mu) per channel."""
        return "channels" in self.bound_fields

    def radius(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Sector radius of each entry.

        Parameters
        ----------
        lo, hi : (12, 16) array
            Entrywise bounds of J_zeta (or of the secant matrix) [units of d zeta / d v].

        Returns
        -------
        rho : (12, 16) array
            Radius about the centre (lo + hi) / 2, same units.
        """
        return np.maximum(np.abs(lo), np.abs(hi)) if self.max_abs_radius else 0.5 * (hi - lo)


@dataclass(frozen=True)
class NnQc:
    """A QC of the NN term u_NN in U_{L,S} = {||u_NN||_2 <= L ||s||_2}.

    Attributes
    ----------
    name : str
        ``--nn-qc`` value, stored in the certificate's ``extra["nn_qc"]``.
    per_entry : bool
        True: paper Prop. 1, u_k = sum_j eta_kj with gamma_kj (L^2 s_j^2 - eta_kj^2) >= 0, so
        gamma is (4, 12) and z carries the 48 eta_kj; False: one gamma (L^2 |s|^2 - |u|^2) >= 0,
        gamma is (1,) and z carries u itself.
    summary : str
        One line for ``--help``.
    """

    name: str
    per_entry: bool
    summary: str


_SECTOR = ("lo", "hi")
QC_VARIANTS: dict[str, SectorQc] = {q.name: q for q in (
    SectorQc("paper", max_abs_radius=True, exact_centres=False, bound_fields=_SECTOR,
             multipliers=("lam",), summary="eq. (9) as written, c-bar = max(|lo|, |hi|)"),
    SectorQc("tight", max_abs_radius=False, exact_centres=True, bound_fields=_SECTOR,
             multipliers=("lam",), summary="c-bar = half-width of each entry"),
    SectorQc("structured", max_abs_radius=False, exact_centres=True, bound_fields=(*_SECTOR, "channels"),
             multipliers=("lam", "mu"), summary="tight, plus one scalar uncertainty per alpha and thrust-tilt channel"),
)}

NN_QCS: dict[str, NnQc] = {q.name: q for q in (
    NnQc("per-entry", per_entry=True, summary="|delta_ij| <= L per entry (paper Prop. 1)"),
    NnQc("l2", per_entry=False, summary="one multiplier, ||u_NN||^2 <= L^2 ||s||^2"),
)}


def get_sector_qc(name: str) -> SectorQc:
    """The registered sector QC ``name``; ValueError naming the choices otherwise."""
    return _lookup(QC_VARIANTS, name, "qc_variant")


def get_nn_qc(name: str) -> NnQc:
    """The registered NN QC ``name``; ValueError naming the choices otherwise."""
    return _lookup(NN_QCS, name, "nn_qc")


def _lookup(registry: dict, name: str, what: str):
    try:
        return registry[name]
    except KeyError:
        raise ValueError(f"{what} must be one of {tuple(registry)}, found {name!r}") from None


def help_text(registry: dict) -> str:
    """``name: summary`` of every entry of QC_VARIANTS or NN_QCS, for argparse help."""
    return "; ".join(f"{q.name}: {q.summary}" for q in registry.values())
