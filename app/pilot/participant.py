"""A simulated participant: the pilot model plus what a person adds (docs/methods/pilot.md).

The seed's Section III participants differ from its Section II simulation pilot in three
ways that every headless result depends on:

1. **Parameters.** ``PARAMETER_SETS``: ``var`` is the simulation pilot (Verbal Adjustment
   Rules, Table 1, ``K_p`` solved for the configured CE). ``experiment`` is the participants'
   identified DYN1 pilot (Appendix E means: compensatory ``K_p`` 2.96, ``tau_L`` 0.20 s,
   ``tau_e`` 0.24 s, ``w_nm`` 12.37 rad/s, ``zeta_nm`` 0.36, VAF 75.85 %; pursuit 3.31, 0.15,
   0.23, 12.24, 0.28, 80.93 %). Nothing was identified after the transition, so its DYN2
   pilot is derived: the VAR rules' *changes* from DYN1 to DYN2 applied to the identified
   pilot -- crossover scaled by the VAR ratio 2.80 / 3.17, delay increased by the VAR
   difference 0.323 - 0.183 s, lead ``1 / w_b2`` (the rule that makes ``K/s^2`` look like
   ``K/s``), ``K_p`` solved for that crossover, same neuromuscular system. The remnant gain
   of the ``experiment`` set reproduces the identified VAF (the remnant is what the linear
   model does not account for), :func:`app.pilot.model.remnant_gain_for_vaf`.
2. **Pursuit feedforward.** In the pursuit display the target ``f_t`` is visible and skilled
   operators add an inverse-CE feedforward (Wasicko et al. 1966; Drop et al. 2013, cited by
   the seed): ``u_ff = K_ff H_CE,model^{-1}(s) e^{-s tau_ff} f_t / (T_ff s + 1)^2`` with the
   internal model of the CE the participant believes in (DYN1 until it adapts).
3. **Detection from perception.** The participant watches the error it sees: ``e`` through a
   perceptual lag ``1 / (tau_p s + 1)`` and its rate (the lag's derivative), each against
   the participant's own running spread of that signal (an exponentially weighted RMS with a
   memory of ``spread_memory_s``, learnt from the run-in on). It notices a change when a
   signal exceeds ``k`` times its spread (per-participant ``k_e``, ``k_de``), presses after a
   reaction time (lognormal, per-participant mean), and only then adapts: its pilot elements
   move to DYN2 on a sigmoid centred ``adapt_delay_s`` after the press (Appendix A scheme).
   Because the spread keeps learning, a slow transition raises its own reference and is
   noticed later -- lags depend on ``G`` by themselves, as in Section IV.B. Besides what it
   sees, it feels its own stick: ``u`` and its rate (proprioception, a short lag) against
   their own running spreads (``k_u``, ``k_du``), the growing effort that the seed's
   Discussion names as a cue. The spread is learnt from the end of the forcing function's
   fade-in and nothing is detected before ``learn_s`` of it (the seed's run-in covers this
   time; after the shortest run-in the first seconds of the measurement stay unarmed).
4. **Unconscious adaptation.** Before it has noticed anything, the participant's pilot follows
   a slow change part of the way (per-participant ``implicit_fraction`` of the CE's
   transition, through a lag ``implicit_tau_s``, at most ``implicit_rate_per_s`` per second):
   the seed's Discussion explains its slow-transition results by this continuous adaptation.
   The error then grows less, the threshold models often miss the change (as in Table 9),
   and the participant notices it from a sustained larger error -- the RMS of ``e`` over the
   last ``rms_window_s`` against its running RMS (``k_rms``; the seed's "filtered version of
   e") -- or, in pursuit, from ``y`` not moving as its internal model predicts (``k_y``).
   A fast transition outruns this adaptation and is noticed from ``e`` and its rate.
5. **Skill.** One draw sets a participant's gain multiplier and, with the opposite sign, its
   remnant (``remnant_mult``): a participant with a higher crossover also has less remnant,
   so RMSE and crossover correlate negatively across participants, as in Section IV.A.

Per-participant traits (gain, delay, thresholds, reaction time) are drawn from the
participant number alone, so a participant is the same person in every run and session.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass

import numpy as np

from app.dynamics.forcing import ForcingFunction
from app.pilot.model import (
    VAR_DYN1,
    VAR_DYN2,
    PilotParams,
    crossover_and_margin,
    open_loop_response,
    remnant_gain,
    remnant_gain_for_vaf,
    solve_pilot_gain,
    var_pilot,
)
from app.pilot.simulated import SimulatedPilot, zoh_discretise
from app.pilot.transition import blend

__all__ = [
    "IDENTIFIED_DYN1",
    "PARAMETER_SETS",
    "DetectionSettings",
    "FeedforwardSettings",
    "ParticipantTraits",
    "SimulatedParticipant",
    "experiment_pilots",
    "participant_traits",
    "pilot_pair",
]

PARAMETER_SETS: tuple[str, ...] = ("var", "experiment")

#: Appendix E: identified DYN1 means per display (K_p, tau_L, tau_e, w_nm, zeta_nm, VAF %).
IDENTIFIED_DYN1: dict[str, tuple[float, float, float, float, float, float]] = {
    "compensatory": (2.96, 0.20, 0.24, 12.37, 0.36, 75.85),
    "pursuit": (3.31, 0.15, 0.23, 12.24, 0.28, 80.93),
}
#: The CE the identification was made on (Table 7, DYN1).
_IDENTIFIED_ON: tuple[float, float] = (15.0, 20.0)


def experiment_pilots(
    display: str,
    dyn1: tuple[float, float],
    dyn2: tuple[float, float],
    Kp_mult: float = 1.0,
    tau_e_shift: float = 0.0,
) -> tuple[PilotParams, PilotParams, float]:
    """The ``experiment`` parameter set: identified DYN1 pilot and the derived DYN2 pilot.

    Parameters
    ----------
    display : {"compensatory", "pursuit"}
    dyn1, dyn2 : tuple of float
        ``(K_c, w_b)`` of the configured CE. The identified pilot's crossover on the seed's
        DYN1 (15, 20) is kept, so the default CE gets the identified ``K_p`` itself.
    Kp_mult : float
        Participant's gain multiplier (both dynamics).
    tau_e_shift : float
        Participant's delay offset [s] (both dynamics).

    Returns
    -------
    p1, p2 : PilotParams
    vaf : float
        Identified VAF as a fraction.
    """
    try:
        Kp, tau_L, tau_e, w_nm, z_nm, vaf = IDENTIFIED_DYN1[display]
    except KeyError:
        raise ValueError(
            f"display must be one of {tuple(IDENTIFIED_DYN1)}, got {display!r}"
        ) from None
    ident = PilotParams(Kp, tau_L, tau_e, w_nm, z_nm)
    w_c1, _ = crossover_and_margin(ident, *_IDENTIFIED_ON)
    tau_e1 = max(0.05, tau_e + tau_e_shift)
    unit1 = PilotParams(1.0, tau_L, tau_e1, w_nm, z_nm)
    Kp1 = float(1.0 / abs(open_loop_response(w_c1, unit1, *dyn1))) * Kp_mult
    w_c2 = w_c1 * VAR_DYN2[0] / VAR_DYN1[0]
    tau_e2 = tau_e1 + (VAR_DYN2[1] - VAR_DYN1[1])
    Kp2 = solve_pilot_gain(dyn2[0], dyn2[1], w_c2, tau_e2, w_nm, z_nm) * Kp_mult
    p1 = PilotParams(Kp1, tau_L, tau_e1, w_nm, z_nm)
    p2 = PilotParams(Kp2, 1.0 / dyn2[1], tau_e2, w_nm, z_nm)
    return p1, p2, vaf / 100.0


def pilot_pair(
    parameter_set: str,
    display: str,
    dyn1: tuple[float, float],
    dyn2: tuple[float, float],
    forcing: ForcingFunction,
    *,
    Kp_mult: float = 1.0,
    tau_e_shift: float = 0.0,
    P_n: float = 0.15,
    var1: tuple[float, float] = VAR_DYN1,
    var2: tuple[float, float] = VAR_DYN2,
    tau_n: float = 0.06,
    w_nm: float = 15.0,
    z_nm: float = 0.7,
) -> tuple[PilotParams, PilotParams, float, float]:
    """DYN1 and DYN2 pilots and remnant gains of a parameter set.

    ``var``: Table 1 rules with ``w_nm``, ``z_nm`` and the remnant power ratio ``P_n``
    (Eq. C.8). ``experiment``: :func:`experiment_pilots`, remnant from the identified VAF.

    Returns
    -------
    p1, p2 : PilotParams
    Kn1, Kn2 : float
    """
    amp, w = forcing.amp_deg, forcing.omega_rad_s
    if parameter_set == "var":
        p1 = var_pilot(dyn1[0], dyn1[1], var1[0], var1[1], Kp_mult, w_nm=w_nm, z_nm=z_nm)
        p2 = var_pilot(dyn2[0], dyn2[1], var2[0], var2[1], Kp_mult, w_nm=w_nm, z_nm=z_nm)
        if tau_e_shift:
            p1 = PilotParams(p1.Kp, p1.tau_L, max(0.05, p1.tau_e + tau_e_shift), w_nm, z_nm)
            p2 = PilotParams(p2.Kp, p2.tau_L, max(0.05, p2.tau_e + tau_e_shift), w_nm, z_nm)
        Kn1 = remnant_gain(P_n, p1, dyn1[0], dyn1[1], amp, w, tau_n)
        Kn2 = remnant_gain(P_n, p2, dyn2[0], dyn2[1], amp, w, tau_n)
        return p1, p2, Kn1, Kn2
    if parameter_set == "experiment":
        p1, p2, vaf = experiment_pilots(display, dyn1, dyn2, Kp_mult, tau_e_shift)
        Kn1 = remnant_gain_for_vaf(vaf, p1, dyn1[0], dyn1[1], amp, w, tau_n)
        Kn2 = remnant_gain_for_vaf(vaf, p2, dyn2[0], dyn2[1], amp, w, tau_n)
        return p1, p2, Kn1, Kn2
    raise ValueError(f"parameter_set must be one of {PARAMETER_SETS}, got {parameter_set!r}")


@dataclass(frozen=True)
class ParticipantTraits:
    """What makes one simulated participant differ from another.

    Attributes
    ----------
    Kp_mult : float
        Gain multiplier.
    tau_e_shift : float
        Delay offset [s].
    k_e, k_de : float
        Detection thresholds on the perceived error and error rate, in units of their spread.
    reaction_time_s : float
        Mean reaction time [s] (per run lognormal about it).
    k_y : float
        Pursuit only: detection threshold on the mismatch between the seen rate of ``y`` and
        the rate the participant's internal CE model predicts from its own stick, as a
        fraction of the running RMS of the seen rate.
    remnant_mult : float
        Multiplier of the remnant gain. Drawn from the same number as ``Kp_mult`` with the
        opposite sign (a skilled participant has a higher gain and less remnant), which gives
        the seed's negative correlation of RMSE and crossover across participants.
    k_u, k_du : float
        Proprioceptive thresholds: the participant's own stick ``u`` and its rate against
        their steady-state spread (the effort that grows when the CE changes).
    k_rms : float
        Threshold on a sustained larger error: the RMS of the perceived error over the last
        ``rms_window_s`` as a multiple of its running RMS (inf: not watched).
    implicit_fraction : float
        How far the participant's pilot follows a slow CE change before it has noticed it
        (0: not at all, 1: the whole way).
    """

    Kp_mult: float = 1.0
    tau_e_shift: float = 0.0
    k_e: float = 4.0
    k_de: float = 4.5
    reaction_time_s: float = 0.8
    k_y: float = 2.0
    remnant_mult: float = 1.0
    k_u: float = 4.5
    k_du: float = 4.5
    k_rms: float = math.inf
    implicit_fraction: float = 0.0


def participant_traits(
    participant: str | int,
    *,
    k_e: float,
    k_de: float,
    k_spread: float,
    reaction_time_s: float,
    reaction_time_spread_s: float,
    gain_spread: float,
    delay_spread_s: float,
    k_y: float = 2.0,
    k_y_spread: float = 0.0,
    remnant_skill: float = 2.0,
    k_u: float = 4.5,
    k_du: float = 4.5,
    k_rms: float = math.inf,
    k_rms_spread: float = 0.0,
    implicit_fraction: float = 0.0,
    implicit_fraction_spread: float = 0.0,
) -> ParticipantTraits:
    """The traits of a participant, drawn from its number alone (the same every run).

    Parameters
    ----------
    participant : str or int
        Participant id (``"03"``, ``"P03"`` and 3 are the same; another id such as
        ``"timing-check"`` gets a stable seed of its own); empty: the nominal participant.
    k_e, k_de, reaction_time_s : float
        Population means.
    k_spread, reaction_time_spread_s, gain_spread, delay_spread_s : float
        Population standard deviations (gain: of ``ln K_p``).
    k_y, k_y_spread : float
        Mean and spread of the pursuit model-mismatch threshold.
    remnant_skill : float
        ``ln(remnant_mult) = -remnant_skill * ln(Kp_mult)``: how strongly a participant's
        remnant falls as its gain rises.
    k_u, k_du : float
        Means of the proprioceptive thresholds (spread ``k_spread``).
    k_rms, k_rms_spread : float
        Mean and spread of the sustained-error threshold (at least 1.1).
    implicit_fraction, implicit_fraction_spread : float
        Mean and spread of the unconscious adaptation (clipped to 0..1).

    Returns
    -------
    ParticipantTraits
    """
    text = str(participant).strip()
    if text == "":
        return ParticipantTraits(
            1.0, 0.0, k_e, k_de, reaction_time_s, k_y, 1.0, k_u, k_du, k_rms, implicit_fraction
        )
    number = text.lstrip("Pp")
    # "03", "P03" and 3 are the same person; any other id gets a stable seed of its own
    key = int(number) if number.isdigit() else 1_000_000 + zlib.crc32(text.encode())
    rng = np.random.default_rng([key, 0x50415254])
    # the first six draws are the traits of earlier versions (the same people), then more
    z = rng.standard_normal(10)
    return ParticipantTraits(
        Kp_mult=float(math.exp(gain_spread * z[0])),
        remnant_mult=float(math.exp(-remnant_skill * gain_spread * z[0])),
        k_u=float(max(2.0, k_u + k_spread * z[6])),
        k_du=float(max(2.0, k_du + k_spread * z[7])),
        tau_e_shift=float(np.clip(delay_spread_s * z[1], -2 * delay_spread_s, 2 * delay_spread_s)),
        k_e=float(max(2.0, k_e + k_spread * z[2])),
        k_de=float(max(2.0, k_de + k_spread * z[3])),
        reaction_time_s=float(max(0.2, reaction_time_s + reaction_time_spread_s * z[4])),
        k_y=float(max(0.1, k_y + k_y_spread * z[5])),
        k_rms=float(max(1.1, k_rms + k_rms_spread * z[8])),
        implicit_fraction=float(
            np.clip(implicit_fraction + implicit_fraction_spread * z[9], 0.0, 1.0)
        ),
    )


@dataclass(frozen=True)
class FeedforwardSettings:
    """Pursuit feedforward ``K_ff H_CE^{-1} e^{-s tau} / (T s + 1)^2`` on ``f_t``.

    Attributes
    ----------
    gain : float
        ``K_ff`` (0 switches it off).
    delay_s : float
        ``tau_ff`` [s].
    filter_s : float
        ``T_ff`` [s], > 0 (makes the inverse CE proper).
    """

    gain: float = 0.0
    delay_s: float = 0.2
    filter_s: float = 0.15


@dataclass(frozen=True)
class DetectionSettings:
    """How the participant notices the change and adapts.

    Attributes
    ----------
    perceived : bool
        True: detection from perception; False: the scheduled press at ``M_pilot``.
    perception_tau_s : float
        Perceptual lag of ``e`` [s].
    spread_memory_s : float
        Memory of the running spread [s].
    reaction_time_cv : float
        Coefficient of variation of the per-run reaction time (lognormal).
    adapt_delay_s : float
        Centre of the adaptation sigmoid after the press [s].
    arm_s : float
        Earliest detection [s, measurement clock]; the run-in and the first seconds only
        teach the spread.
    anchor_s : float
        Pursuit: the internal model's predicted rate of ``y`` is pulled towards the seen one
        with this time constant [s], so only a recent mismatch counts.
    confirm_fraction : float
        A press leads to the adaptation only if the CE has moved this fraction of its
        transition by then.
    rearm_s : float
        After an unconfirmed press the participant watches again this much later [s].
    learn_skip_s : float
        The first seconds of the run (the forcing function's fade-in) teach nothing: the
        spread is learnt from then on.
    learn_s : float
        No detection before the spread has been learnt this long [s]. With the fade-in
        skipped, the seed's shortest run-in (5 s) leaves the first seconds of the
        measurement unarmed, longer run-ins none.
    dwell_s : float
        A cue must stay beyond its threshold this long [s] to be noticed (a person takes a
        sustained deviation, not one peak of the error they know, as a change); 0: at once.
    proprioception : bool
        Also watch the own stick ``u`` and its rate against their spread (``k_u``, ``k_du``).
    proprio_tau_s : float
        Lag of the proprioceptive sense of ``u`` [s].
    implicit_tau_s : float
        Lag [s] with which the unconscious adaptation follows the CE's transition.
    implicit_rate_per_s : float
        The fastest change the unconscious adaptation follows [fraction of the transition
        per s]; 0: any. A faster transition is left to the adaptation after the press.
    rms_window_s : float
        Time constant [s] of the exponential window of the sustained-error cue (``k_rms``).
    k_e_pursuit : float
        Pursuit: the participant's ``k_e`` times this. There ``e`` is not on the screen as
        one symbol's distance from a fixed centre but as the distance between two moving
        ones, judged less sharply.
    k_y_compensatory : float
        Compensatory: watch the same internal-model cue as in pursuit on what this display
        shows of the CE, ``-e = y - f_t``, with the threshold ``k_y`` times this (the
        forcing's own rate, unknown to the participant, is noise to it); 0: not watched.
        The seed's Discussion: in slow transitions its participants felt the CE answer
        their stick differently (the growing effort and lag between ``u`` and ``y``).
    """

    perceived: bool = True
    perception_tau_s: float = 0.1
    spread_memory_s: float = 15.0
    reaction_time_cv: float = 0.3
    adapt_delay_s: float = 0.5
    arm_s: float = 0.0
    anchor_s: float = 1.0
    confirm_fraction: float = 0.05
    rearm_s: float = 3.0
    learn_skip_s: float = 2.0
    dwell_s: float = 0.2
    learn_s: float = 8.0
    proprioception: bool = True
    proprio_tau_s: float = 0.05
    implicit_tau_s: float = 2.0
    implicit_rate_per_s: float = 0.1
    rms_window_s: float = 2.0
    k_e_pursuit: float = 1.15
    k_y_compensatory: float = 1.8


class SimulatedParticipant(SimulatedPilot):
    """A :class:`SimulatedPilot` that sees the display, detects the change itself and adapts.

    Parameters
    ----------
    p1, p2, Kn1, Kn2 : PilotParams, float
        Pilots and remnant gains before and after the adaptation.
    G_pilot : float
        Rate of the adaptation sigmoid [1/s].
    dt, seed : float, int
        Loop step and seed (remnant, reaction time: independent streams).
    traits : ParticipantTraits
    detection : DetectionSettings
    feedforward : FeedforwardSettings
        Used when ``display == "pursuit"``.
    display : {"compensatory", "pursuit"}
    ce_model1, ce_model2 : tuple of float
        ``(K_c, w_b)`` of the participant's internal CE model before / after adapting.
    ce_transition : tuple of float, optional
        ``(G, M)`` of the CE's sigmoid (None: a DYN1 run). A press is followed by the
        adaptation only if the CE has by then moved ``confirm_fraction`` of the way (the
        seed's detection -> identification -> adjustment: identification finds no change
        after a false alarm); otherwise the participant keeps its DYN1 pilot and watches
        again after ``rearm_s``. The first press is the one the analysis counts.
    tau_n, max_deflection_deg, press_duration_s : float
        As in :class:`SimulatedPilot`.
    """

    def __init__(
        self,
        p1: PilotParams,
        p2: PilotParams,
        Kn1: float,
        Kn2: float,
        G_pilot: float,
        dt: float,
        seed: int,
        *,
        traits: ParticipantTraits,
        detection: DetectionSettings,
        feedforward: FeedforwardSettings,
        display: str,
        ce_model1: tuple[float, float],
        ce_model2: tuple[float, float],
        ce_transition: tuple[float, float] | None = None,
        tau_n: float = 0.06,
        max_deflection_deg: float = 15.0,
        press_duration_s: float = 0.3,
    ) -> None:
        if display not in ("compensatory", "pursuit"):
            raise ValueError(f"display must be compensatory or pursuit, got {display!r}")
        if feedforward.filter_s <= 0.0 or feedforward.delay_s < 0.0:
            raise ValueError("feedforward filter_s must be > 0 and delay_s >= 0")
        self.traits = traits
        self.detection = detection
        self.feedforward = feedforward
        self.display = display
        self.ce_transition = ce_transition
        # what the display shows decides the cues once: the internal-model cue on y itself
        # in pursuit, on the seen -e in compensatory; each display's threshold factors
        pursuit = display == "pursuit"
        self._y_is_error = not pursuit
        self._watch_y = pursuit or detection.k_y_compensatory > 0.0
        self._ke_mult = detection.k_e_pursuit if pursuit else 1.0
        self._ky_mult = 1.0 if pursuit else detection.k_y_compensatory
        # each internal-model element on its own sigmoid: 1/K_c and w_b/K_c
        self._ffm1 = (1.0 / ce_model1[0], ce_model1[1] / ce_model1[0])
        self._ffm2 = (1.0 / ce_model2[0], ce_model2[1] / ce_model2[0])
        T = feedforward.filter_s
        ad, bd = zoh_discretise(
            np.array([[-1.0 / T, 0.0], [1.0 / T, -1.0 / T]]), np.array([1.0 / T, 0.0]), dt
        )
        self._ffd = (*(float(v) for v in ad.ravel()), *(float(v) for v in bd))
        self._ff_len = math.ceil(feedforward.delay_s / dt) + 3
        super().__init__(
            p1,
            p2,
            Kn1 * traits.remnant_mult,
            Kn2 * traits.remnant_mult,
            G_pilot,
            math.inf,
            True,
            dt,
            seed,
            tau_n=tau_n,
            max_deflection_deg=max_deflection_deg,
            press_duration_s=press_duration_s,
        )

    def reset(self) -> None:
        """Back to rest, nothing detected, the same run again."""
        super().reset()
        self.M_pilot = math.inf
        self._press: float | None = None
        self._presses: list[float] = []
        self._rearm = -math.inf
        self._adapted = False
        self._detected_t: float | None = None
        self._cues_now: list[str] = []
        self._dwell_cues: list[str] = []
        self._detected_cues: tuple[str, ...] = ()
        self._ep = 0.0
        self._yp = 0.0
        self._vhat = 0.0
        self._vlag = 0.0
        self._ms_v = 0.0
        self._u_prev = 0.0
        self._ms_e = 0.0
        self._ms_de = 0.0
        self._n_seen = 0
        self._t_first: float | None = None
        self._exceed_since: float | None = None
        self._up = 0.0
        self._ms_u = 0.0
        self._ms_du = 0.0
        self._ff_hist = [0.0] * self._ff_len
        self._ff_n = 0
        self._s_imp = 0.0
        self._ms_short = 0.0
        self._z1 = 0.0
        self._z2 = 0.0
        rng = np.random.default_rng([self.seed, 0x5254])
        cv = self.detection.reaction_time_cv
        s2 = math.log1p(cv * cv)
        self._rt = float(
            self.traits.reaction_time_s * math.exp(math.sqrt(s2) * rng.standard_normal() - s2 / 2)
        )

    @property
    def reaction_time_s(self) -> float:
        """This run's reaction time [s]."""
        return self._rt

    @property
    def detected_at(self) -> float | None:
        """When the participant noticed the change [s], None so far."""
        return self._detected_t

    @property
    def detected_cues(self) -> tuple[str, ...]:
        """The cues beyond their thresholds while the first detection's dwell lasted.

        In the order each first crossed: ``e``, ``de`` (its rate), ``rms`` (the sustained
        error), ``y`` (pursuit: the seen y-rate against the internal model's), ``u`` and
        ``du`` (the own stick and its rate). Empty until a detection (and when scheduled).
        """
        return self._detected_cues

    @property
    def press_time(self) -> float | None:
        """First press [s]: first detection + reaction time; None so far."""
        return self._press

    def _perceive(self, t: float, e: float, y: float) -> None:
        d = self.detection
        dt = self.dt
        # first-order perceptual lag; its derivative is the perceived rate
        a = dt / (d.perception_tau_s + dt)
        ep_new = self._ep + a * (e - self._ep)
        de = (ep_new - self._ep) / dt
        self._ep = ep_new
        # the error's power over the last seconds: a sustained larger error, not a peak
        self._ms_short += dt / (d.rms_window_s + dt) * (ep_new * ep_new - self._ms_short)
        mismatch = 0.0
        if self._watch_y:
            if self._y_is_error:
                # compensatory: only -e = y - f_t is seen; the forcing's rate is the noise
                y = -e
            # y is on the screen: its seen rate against the rate the internal model (DYN1
            # until adapted) predicts from the participant's own stick, anchored to the seen
            # one so that only a recent mismatch counts; the perceptual lag is applied to
            # the prediction too, so an unchanged CE gives no mismatch
            yp_new = self._yp + a * (y - self._yp)
            v_seen = (yp_new - self._yp) / dt
            self._yp = yp_new
            inv_k, wb_over_k = self._ffm1
            mismatch = abs(v_seen - self._vlag)
            v_dot = (self._u_prev - wb_over_k * self._vhat) / inv_k
            v_dot += (v_seen - self._vlag) / d.anchor_s
            self._vhat += dt * v_dot
            self._vlag += a * (self._vhat - self._vlag)
            self._ms_v += max(1.0 / (self._n_seen + 1), dt / d.spread_memory_s) * (
                v_seen * v_seen - self._ms_v
            )
        # the own stick, sensed with a short lag, and its rate
        b = dt / (d.proprio_tau_s + dt)
        up_new = self._up + b * (self._u_prev - self._up)
        du = (up_new - self._up) / dt
        self._up = up_new
        if self._t_first is None:
            self._t_first = t
        if t - self._t_first < d.learn_skip_s:
            return  # the fade-in: nothing to learn from yet
        if not self._adapted and t >= max(d.arm_s, self._rearm) and self._n_seen * dt >= d.learn_s:
            tr = self.traits
            ke = tr.k_e * math.sqrt(self._ms_e) * self._ke_mult
            kd = tr.k_de * math.sqrt(self._ms_de)
            ky = tr.k_y * math.sqrt(self._ms_v) * self._ky_mult
            cues = self._cues_now
            cues.clear()
            if abs(ep_new) > ke:
                cues.append("e")
            if abs(de) > kd:
                cues.append("de")
            if self._ms_short > tr.k_rms * tr.k_rms * self._ms_e:
                cues.append("rms")
            if mismatch > ky > 0.0:
                cues.append("y")
            if d.proprioception:
                if abs(up_new) > tr.k_u * math.sqrt(self._ms_u):
                    cues.append("u")
                if abs(du) > tr.k_du * math.sqrt(self._ms_du):
                    cues.append("du")
            if cues:
                # a deviation is noticed once it has lasted dwell_s, not at a single peak
                if self._exceed_since is None:
                    self._exceed_since = t
                    self._dwell_cues = []
                self._dwell_cues.extend(c for c in cues if c not in self._dwell_cues)
                if t - self._exceed_since >= d.dwell_s - 1e-9:
                    self._exceed_since = None
                    if self._detected_t is None:
                        self._detected_cues = tuple(self._dwell_cues)
                    self._press_at(t, t + self._rt)
            else:
                self._exceed_since = None
        # running mean square: cumulative at first, then exponential with the memory
        self._n_seen += 1
        w = max(1.0 / self._n_seen, dt / d.spread_memory_s)
        self._ms_e += w * (ep_new * ep_new - self._ms_e)
        self._ms_de += w * (de * de - self._ms_de)
        self._ms_u += w * (up_new * up_new - self._ms_u)
        self._ms_du += w * (du * du - self._ms_du)

    def _feedforward(self, t: float, ft: float) -> float:
        ff = self.feedforward
        hist = self._ff_hist
        size = self._ff_len
        n = self._ff_n
        hist[n % size] = ft
        self._ff_n = n + 1
        dly = ff.delay_s / self.dt
        k = int(dly)
        f = dly - k
        i0 = n - k
        i1 = i0 - 1
        x0 = hist[i0 % size] if i0 >= 0 else 0.0
        x1 = hist[i1 % size] if i1 >= 0 else 0.0
        fd = x0 + f * (x1 - x0)
        T = ff.filter_s
        z1, z2 = self._z1, self._z2
        dz2 = (z1 - z2) / T
        ddz2 = ((fd - z1) / T - dz2) / T
        s = 0.0 if not math.isfinite(self.M_pilot) else _weight(t, self.G_pilot, self.M_pilot)
        inv_k = self._ffm1[0] + (self._ffm2[0] - self._ffm1[0]) * s
        wb_k = self._ffm1[1] + (self._ffm2[1] - self._ffm1[1]) * s
        a11, a12, a21, a22, b1, b2 = self._ffd
        self._z1 = a11 * z1 + a12 * z2 + b1 * fd
        self._z2 = a21 * z1 + a22 * z2 + b2 * fd
        return ff.gain * (inv_k * ddz2 + wb_k * dz2)

    def params(self, t: float) -> tuple[float, float, float, float]:
        """Pilot elements at ``t``: the later of the implicit and the explicit adaptation."""
        if not self.transition:
            return self._el1
        s = _weight(t, self.G_pilot, self.M_pilot) if math.isfinite(self.M_pilot) else 0.0
        Kp, Ke, tau_e, Kn = blend(self._el1, self._el2, max(s, self._s_imp))
        return Kp, Ke, tau_e, Kn

    def _implicit(self, t: float) -> None:
        d = self.detection
        ct = self.ce_transition
        frac = self.traits.implicit_fraction
        if ct is None or frac <= 0.0:
            return
        target = frac * _weight(t, ct[0], ct[1])
        step = self.dt / (d.implicit_tau_s + self.dt) * (target - self._s_imp)
        if d.implicit_rate_per_s > 0.0:
            # a person follows unawares only a change slower than this; a faster one is
            # left to the conscious adaptation after the press
            lim = d.implicit_rate_per_s * self.dt
            step = max(-lim, min(lim, step))
        self._s_imp += step

    def observe(self, t: float, ft_deg: float, y_deg: float) -> float:
        """One tick: perceive, maybe detect, control (feedback, remnant, pursuit feedforward).

        Parameters
        ----------
        t : float
            Measurement-clock time [s].
        ft_deg, y_deg : float
            Target and CE output shown at ``t`` [deg].

        Returns
        -------
        float
            Stick angle [deg], clipped.
        """
        e = ft_deg - y_deg
        self._implicit(t)
        if self.detection.perceived:
            self._perceive(t, e, y_deg)
        u = self._feedback(t, e)
        if self.display == "pursuit" and self.feedforward.gain != 0.0:
            u += self._feedforward(t, ft_deg)
        self.u_linear = u
        out = self._clip(u)
        self._u_prev = out
        return out

    def _press_at(self, detected: float, press: float) -> None:
        if self._detected_t is None:
            self._detected_t = detected
            self._press = press
        self._presses.append(press)
        ct = self.ce_transition
        if ct is not None and _weight(press, ct[0], ct[1]) >= self.detection.confirm_fraction:
            self._adapted = True
            self.M_pilot = press + self.detection.adapt_delay_s
        else:
            self._rearm = press + self.detection.rearm_s

    @property
    def presses(self) -> tuple[float, ...]:
        """Every press so far [s] (a false alarm may be followed by a later press)."""
        return tuple(self._presses)

    def button(self, t: float) -> bool:
        """Whether the simulated button is held at time ``t`` (any of the presses)."""
        dur = self.press_duration_s
        return any(p <= t < p + dur for p in self._presses)

    def schedule(self, M_pilot: float) -> None:
        """Scheduled detection (``perceived=False``): press at ``M_pilot`` and adapt there."""
        self._detected_t = None
        self._press = float(M_pilot)
        self._presses = [float(M_pilot)]
        if self.ce_transition is not None:
            self._adapted = True
            self.M_pilot = float(M_pilot)


def _weight(t: float, G: float, M: float) -> float:
    x = G * (t - M)
    if x >= 0.0:
        return 1.0 / (1.0 + math.exp(-x))
    ex = math.exp(x)
    return ex / (1.0 + ex)
