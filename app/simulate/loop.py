"""Per-frequency-domain-case loop coefficients and the frozen-time margins (ROI).

Everything here depends only on the frequency-domain case (G_CE, G_pilot, K_p x, dM), so it is
computed once per case and shared by its 400 time-domain cases.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from app.dynamics.controlled_element import zoh_matrices_batch
from app.dynamics.sigmoid import sigmoid_weight
from app.pilot.model import PilotParams, remnant_gain, var_pilot
from app.pilot.simulated import zoh_discretise
from app.pilot.transition import (
    PilotElements,
    canonical_transfer_function,
    frozen_margins,
    pilot_elements,
    pilot_matrices,
    pilot_state_space,
    transfer_function_margins,
)
from app.simulate.expm import expm_batch
from app.simulate.kernel import LoopCoefficients
from app.simulate.study import Study, fcase_table

__all__ = ["FCase", "fcase", "fdomain_margins", "loop_coefficients", "var_pilots"]


@dataclass(frozen=True)
class FCase:
    """One frequency-domain case of a study."""

    fcase_id: int
    G_ce: float
    G_pilot: float
    kp_mult: float
    dM: float

    @property
    def M_pilot_offset(self) -> float:
        """``dM``: the pilot's sigmoid centre is ``M_CE + dM``."""
        return self.dM


def fcase(study: Study, fcase_id: int) -> FCase:
    """The frequency-domain case ``fcase_id`` of ``study``."""
    f = fcase_table(study)
    i = int(fcase_id)
    return FCase(
        i, float(f["G_ce"][i]), float(f["G_pilot"][i]), float(f["kp_mult"][i]), float(f["dM"][i])
    )


def var_pilots(study: Study, kp_mult: float) -> tuple[PilotParams, PilotParams]:
    """VAR pilots of Table 1 for DYN1 and DYN2, ``K_p`` solved for the study's CE."""
    p1 = var_pilot(*study.dyn1, *study.var1, kp_mult, w_nm=study.w_nm, z_nm=study.z_nm)
    p2 = var_pilot(*study.dyn2, *study.var2, kp_mult, w_nm=study.w_nm, z_nm=study.z_nm)
    return p1, p2


@lru_cache(maxsize=64)
def _unit_remnant_gains(study: Study, kp_mult: float) -> tuple[float, float]:
    """``K_n`` of DYN1 and DYN2 for ``P_n = 0.5`` (Eq. C.8), i.e. ``sqrt(P_n/(1-P_n)) = 1``.

    ``K_n`` is proportional to ``sqrt(P_n / (1 - P_n))`` at fixed dynamics, so a case's remnant
    is this unit remnant times its own factor, applied to its noise.
    """
    p1, p2 = var_pilots(study, kp_mult)
    ff = study.forcing(1)  # sigma_uft does not depend on the phases
    kn = []
    for p, (Kc, wb) in ((p1, study.dyn1), (p2, study.dyn2)):
        kn.append(
            remnant_gain(0.5, p, Kc, wb, ff.amp_deg, ff.omega_rad_s, study.tau_n, study.delay)
        )
    return kn[0], kn[1]


def remnant_gains(study: Study, kp_mult: float, P_n: float) -> tuple[float, float]:
    """``(K_n1, K_n2)`` [deg] of Eq. C.8 for the DYN1 and DYN2 pilots."""
    q = math.sqrt(P_n / (1.0 - P_n))
    k1, k2 = _unit_remnant_gains(study, kp_mult)
    return k1 * q, k2 * q


def _ce_tick_params(study: Study, G_ce: float, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    s = sigmoid_weight(t, G_ce, study.M_ce)
    Kc = study.dyn1[0] + (study.dyn2[0] - study.dyn1[0]) * s
    wb = study.dyn1[1] + (study.dyn2[1] - study.dyn1[1]) * s
    return Kc, wb


def _elements(
    study: Study, kp_mult: float, G_pilot: float, dM: float, t: np.ndarray, unit_kn: bool
) -> PilotElements:
    """Appendix A elements (``app.pilot.transition``) of the case's pilot at ``t``."""
    p1, p2 = var_pilots(study, kp_mult)
    kn1, kn2 = _unit_remnant_gains(study, kp_mult) if unit_kn else (0.0, 0.0)
    return pilot_elements(t, p1, p2, G_pilot, study.M_ce + dM, kn1, kn2)


@lru_cache(maxsize=32)
def _pilot_discretisation(
    study: Study, G_pilot: float, dM: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """ZOH ``(Ad, Bd)`` per tick of the pilot's states and the exact delay in samples.

    The state matrix of Eq. A.4 holds only the Pade and neuromuscular terms (the gains sit
    in the output row), so it is shared by the four gain multipliers.
    """
    t = study.t
    el = _elements(study, 1.0, G_pilot, dM, t, unit_kn=False)
    if study.delay == "pade2":
        A, B, _, _ = _pilot_matrices(study, 1.0, G_pilot, dM, t)
        n = A.shape[-1]
        aug = np.zeros((t.size, n + 1, n + 1))
        aug[:, :n, :n] = A * study.dt
        aug[:, :n, n] = B[:, :, 0] * study.dt
        # Unique rows only: a fast sigmoid is exactly 0 or 1 on most ticks.
        uniq, inv = np.unique(aug.reshape(t.size, -1), axis=0, return_inverse=True)
        ex = expm_batch(uniq.reshape(-1, n + 1, n + 1))[np.asarray(inv).reshape(-1)]
        return ex[:, :n, :n].copy(), ex[:, :n, n].copy(), None
    # Exact delay: the neuromuscular filter acts on the delayed error; the lead
    # (K_e s + K_p) commutes with it and becomes the output row (K_p, K_e) on (x, x').
    wn, z = study.w_nm, study.z_nm
    ad, bd = zoh_discretise(
        np.array([[0.0, 1.0], [-wn * wn, -2.0 * z * wn]]), np.array([0.0, wn * wn]), study.dt
    )
    return (
        np.broadcast_to(ad, (t.size, 2, 2)).copy(),
        np.broadcast_to(bd, (t.size, 2)).copy(),
        el.tau_e / study.dt,
    )


@lru_cache(maxsize=16)
def _ce_discretisation(study: Study, G_ce: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ZOH ``(Ad, Bd)`` per tick of the CE and the output gain, read-only.

    Why cached: a study has a few G_CE values and a worker computes many chunks of each;
    the slow transitions have about 11,000 distinct ticks, 0.07 s a chunk.
    """
    t = study.t
    Kc, wb = _ce_tick_params(study, G_ce, t)
    pairs, inv = np.unique(np.stack([Kc, wb], axis=1), axis=0, return_inverse=True)
    pairA, pairB = zoh_matrices_batch(pairs[:, 0], pairs[:, 1], study.dt, study.ce_gain_on)
    idx = np.asarray(inv).reshape(-1)
    out = (
        pairA[idx],
        pairB[idx],
        Kc if study.ce_gain_on == "output" else np.ones_like(t),  # Kc: a new array, ours
    )
    for a in out:
        a.flags.writeable = False
    return out


def _pilot_matrices(
    study: Study, kp_mult: float, G_pilot: float, dM: float, t: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Eq. A.4 matrices of the case's pilot at ``t`` under the study's ``tv_scheme``."""
    p1, p2 = var_pilots(study, kp_mult)
    if study.tv_scheme == "parameters":
        return pilot_state_space(_elements(study, kp_mult, G_pilot, dM, t, unit_kn=False))
    return pilot_matrices(t, p1, p2, G_pilot, study.M_ce + dM, study.tv_scheme)


def loop_coefficients(study: Study, fc: FCase) -> LoopCoefficients:
    """Tick coefficients of the loop for the frequency-domain case ``fc`` (unit remnant)."""
    t = study.t
    Ad, Bd, delay = _pilot_discretisation(study, fc.G_pilot, fc.dM)
    el = _elements(study, fc.kp_mult, fc.G_pilot, fc.dM, t, unit_kn=True)
    if study.delay == "pade2":
        pilot_C = _pilot_matrices(study, fc.kp_mult, fc.G_pilot, fc.dM, t)[2][:, 0, :]
    else:
        pilot_C = np.stack([el.Kp, el.Ke], axis=1)
    ceA, ceB, y_gain = _ce_discretisation(study, fc.G_ce)
    tn = study.tau_n
    rem_Ad, rem_Bd = zoh_discretise(
        np.array([[-1.0 / tn, 0.0], [1.0 / tn, -1.0 / tn]]), np.array([1.0 / tn, 0.0]), study.dt
    )
    return LoopCoefficients(
        pilot_Ad=Ad,
        pilot_Bd=Bd,
        pilot_C=pilot_C,
        delay_steps=delay,
        ce_Ad=ceA,
        ce_Bd=ceB,
        y_gain=y_gain,
        rem_Ad=rem_Ad,
        rem_Bd=rem_Bd,
        Kn=el.Kn,
    )


def fdomain_margins(study: Study, fc: FCase, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Crossover [rad/s] and phase margin [deg] of the frozen-time open loop at ``t``."""
    Kc, wb = _ce_tick_params(study, fc.G_ce, t)
    if study.tv_scheme == "matrices":
        A, _, C, _ = _pilot_matrices(study, fc.kp_mult, fc.G_pilot, fc.dM, t)
        return transfer_function_margins(*canonical_transfer_function(A, C), Kc, wb)
    el = _elements(study, fc.kp_mult, fc.G_pilot, fc.dM, t, unit_kn=False)
    return frozen_margins(el, Kc, wb, delay=study.delay)
