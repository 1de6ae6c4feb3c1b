"""The experiment definition (docs/methods/experiment.md): every value with the seed's default.

Numbers come from the seed's tables: Table 2 (forcing function), Table 6
(realization phases), Table 7 (controlled element, G, M), Table 1 and Eq. 3
(pilot), Table 3 (pilot variation ranges).
"""

from __future__ import annotations

from dataclasses import field
from typing import Annotated, Literal

from pydantic import ConfigDict, Field, model_validator
from pydantic.dataclasses import dataclass

from app.seed_tables import A_T_RAD, BASE_PERIOD_S, N_T, REALIZATION_PHASES

#: allow_inf_nan=False: .inf / .nan are refused everywhere (why: an infinite run length or
#: gain reaches numpy as an endless allocation or an all-NaN record)
_STRICT = ConfigDict(extra="forbid", allow_inf_nan=False)

Positive = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]


#: seconds: nothing in one run lasts longer than an hour (a run is ~60 s)
Seconds = Annotated[float, Field(gt=0, le=3600)]
SecondsOrZero = Annotated[float, Field(ge=0, le=3600)]
#: gains, rates and frequencies: 1e4 is far beyond any controlled element or pilot
Gain = Annotated[float, Field(gt=0, le=1e4)]
GainOrZero = Annotated[float, Field(ge=0, le=1e4)]


@dataclass(frozen=True, config=_STRICT)
class ForcingConfig:
    """Multisine forcing function (Table 2) and its realizations (Table 6)."""

    n_t: Annotated[tuple[Annotated[int, Field(gt=0, le=10_000)], ...], Field(max_length=100)] = N_T
    #: amplitudes in rad (1 rad is 57 deg, far beyond the stick)
    A_t_rad: Annotated[tuple[Annotated[float, Field(gt=0, le=1.0)], ...], Field(max_length=100)] = (
        A_T_RAD
    )
    base_period_s: Seconds = BASE_PERIOD_S
    realizations: dict[
        Annotated[int, Field(ge=1, le=1000)],
        tuple[Annotated[float, Field(ge=-1000, le=1000)], ...],
    ] = field(default_factory=lambda: dict(REALIZATION_PHASES))
    training_realization: Annotated[int, Field(ge=1, le=1000)] = 6
    #: raised-cosine fade-in from the run's first sample (a decision: docs/methods/experiment.md)
    fade_in_s: SecondsOrZero = 2.0

    @model_validator(mode="after")
    def _shapes(self) -> ForcingConfig:
        if len(self.n_t) != len(self.A_t_rad):
            raise ValueError(
                f"n_t has {len(self.n_t)} entries but A_t_rad has {len(self.A_t_rad)}; "
                "expected one amplitude per sinusoid"
            )
        for r, phases in self.realizations.items():
            if len(phases) != len(self.n_t):
                raise ValueError(
                    f"realization {r} has {len(phases)} phases; expected {len(self.n_t)}"
                )
        if self.training_realization not in self.realizations:
            raise ValueError(
                f"training_realization {self.training_realization} is not one of the "
                f"realizations {sorted(self.realizations)}"
            )
        return self


@dataclass(frozen=True, config=_STRICT)
class DynamicsConfig:
    """One steady state of H_CE = K_c / (s (s + w_b))."""

    Kc: Gain
    wb: GainOrZero


@dataclass(frozen=True, config=_STRICT)
class PilotConfig:
    """The simulated pilot (docs/methods/pilot.md; Eq. 3, Table 1, Table 3, Appendix C)."""

    w_nm: Gain = 15.0
    z_nm: Annotated[float, Field(gt=0, le=10)] = 0.7
    #: crossover frequency and effective delay per dynamics (Table 1, from the VAR of Eq. 4)
    dyn1_w_c: Gain = 3.17
    dyn1_tau_e: Annotated[float, Field(gt=0, le=10)] = 0.183
    dyn2_w_c: Gain = 2.80
    dyn2_tau_e: Annotated[float, Field(gt=0, le=10)] = 0.323
    #: remnant filter K_n / (tau_n s + 1)^2 and its power ratio (Eq. C.8; Table 3: 5-20 %)
    tau_n: Annotated[float, Field(gt=0, le=10)] = 0.06
    P_n: Annotated[float, Field(ge=0, lt=1)] = 0.15
    #: Table 3: pilot gain multiplier 0.25-1.0
    Kp_mult: Annotated[float, Field(gt=0, le=100)] = 1.0
    #: delayed adaptation: M_pilot = M + dM (Table 3: 0-6 s); G_pilot 0 = the run's own G
    dM_s: SecondsOrZero = 3.0
    #: per-run spread of dM: uniform in dM_s +/- dM_spread_s, drawn from the run's pilot seed
    #: (0: every simulated press comes exactly at M + dM_s)
    dM_spread_s: SecondsOrZero = 0.0
    G_pilot: GainOrZero = 0.0
    press_duration_s: Annotated[float, Field(gt=0, le=60)] = 0.3
    #: which pilot: "experiment" (the seed's identified participants, Appendix E, with a
    #: derived DYN2 pilot and the identified VAF as remnant) or "var" (Table 1, the seed's
    #: simulation pilot; w_nm, z_nm, dyn*_w_c, dyn*_tau_e and P_n above apply to it)
    parameter_set: Literal["var", "experiment"] = "experiment"
    #: "perceived": the participant presses when it notices the change in what it sees,
    #: then adapts; "scheduled": press and adaptation at M + dM_s (the seed's simulations)
    detection: Literal["perceived", "scheduled"] = "perceived"
    #: perceived detection: population mean thresholds in units of the participant's own
    #: running spread of the perceived e and de/dt, and their spread between participants
    detect_k_e: Annotated[float, Field(gt=0, le=100)] = 3.6
    detect_k_de: Annotated[float, Field(gt=0, le=100)] = 4.5
    detect_k_spread: Annotated[float, Field(ge=0, le=100)] = 0.4
    #: pursuit only: the e threshold times this (e is the distance between two moving
    #: symbols, not one symbol's distance from a fixed centre; docs/realism.md)
    detect_k_e_pursuit: Annotated[float, Field(gt=0, le=100)] = 1.15
    #: pursuit only: threshold on the mismatch between the seen rate of y and the rate the
    #: participant's internal DYN1 model predicts from its stick (fraction of the seen rate's
    #: running RMS), mean and spread between participants
    detect_k_y: Annotated[float, Field(gt=0, le=100)] = 1.8
    detect_k_y_spread: Annotated[float, Field(ge=0, le=100)] = 0.3
    #: compensatory: the same cue on the seen -e = y - f_t, its threshold k_y times this
    #: (0: not watched)
    detect_k_y_compensatory: Annotated[float, Field(ge=0, le=100)] = 1.8
    #: reaction time from noticing to pressing: population mean and spread between
    #: participants [s], per-run coefficient of variation (lognormal)
    reaction_time_s: Annotated[float, Field(gt=0, le=60)] = 0.5
    reaction_time_spread_s: Annotated[float, Field(ge=0, le=60)] = 0.15
    reaction_time_cv: Annotated[float, Field(ge=0, le=10)] = 0.3
    #: perceptual lag of e [s] and memory of the running spread [s]
    perception_tau_s: Annotated[float, Field(gt=0, le=10)] = 0.1
    spread_memory_s: Seconds = 15.0
    #: adaptation sigmoid centred this long after the press [s]
    adapt_delay_s: SecondsOrZero = 0.5
    #: spread between participants of ln K_p and of tau_e [s]
    gain_spread: Annotated[float, Field(ge=0, le=10)] = 0.12
    delay_spread_s: Annotated[float, Field(ge=0, le=1)] = 0.015
    #: pursuit feedforward K_ff H_CE^-1 e^(-s tau) / (T s + 1)^2 on the visible target
    feedforward_gain: Annotated[float, Field(ge=0, le=10)] = 0.0
    feedforward_delay_s: Annotated[float, Field(ge=0, le=10)] = 0.2
    feedforward_filter_s: Annotated[float, Field(gt=0, le=10)] = 0.3
    #: proprioceptive thresholds: the own stick u and its rate against their running spread
    #: (means; spread between participants detect_k_spread)
    detect_k_u: Annotated[float, Field(gt=0, le=100)] = 4.5
    detect_k_du: Annotated[float, Field(gt=0, le=100)] = 4.5
    #: threshold on the RMS of the perceived error over the last rms_window_s (exponential
    #: window) as a multiple of its running RMS, mean and spread between participants (the
    #: seed's Discussion: a skilled operator uses a filtered e; a sustained larger error)
    detect_k_rms: Annotated[float, Field(gt=1, le=100)] = 1.75
    detect_k_rms_spread: Annotated[float, Field(ge=0, le=100)] = 0.15
    rms_window_s: Annotated[float, Field(gt=0, le=10)] = 2.0
    #: unconscious adaptation before the press: the pilot follows this fraction of the CE's
    #: transition through a lag of implicit_tau_s (mean and spread between participants;
    #: 0 = none, the pilot adapts only after pressing)
    implicit_fraction: Annotated[float, Field(ge=0, le=1)] = 0.4
    implicit_fraction_spread: Annotated[float, Field(ge=0, le=1)] = 0.1
    implicit_tau_s: Annotated[float, Field(gt=0, le=60)] = 2.0
    #: the fastest change it follows unawares [fraction of the transition per s; 0 = any]
    implicit_rate_per_s: Annotated[float, Field(ge=0, le=100)] = 0.1
    #: a cue must stay beyond its threshold this long to be noticed [s]
    dwell_s: Annotated[float, Field(ge=0, le=10)] = 0.2
    #: the spread is learnt from learn_skip_s after the run's start (the fade-in) and nothing
    #: is detected before it has been learnt for learn_s [s]
    learn_skip_s: Annotated[float, Field(ge=0, le=60)] = 2.0
    learn_s: Annotated[float, Field(ge=0, le=60)] = 8.0
    #: watch the own stick (u, du/dt) as well; its proprioceptive lag [s]
    proprioception: bool = True
    proprio_tau_s: Annotated[float, Field(gt=0, le=10)] = 0.05
    #: ln(remnant multiplier) = -remnant_skill * ln(gain multiplier) per participant
    remnant_skill: Annotated[float, Field(ge=0, le=10)] = 2.0


@dataclass(frozen=True, config=_STRICT)
class ExperimentConfig:
    """Everything that defines the experiment, independent of the lab it runs in."""

    name: str = "patel2024"
    forcing: ForcingConfig = field(default_factory=ForcingConfig)
    dyn1: DynamicsConfig = field(default_factory=lambda: DynamicsConfig(Kc=15.0, wb=20.0))
    dyn2: DynamicsConfig = field(default_factory=lambda: DynamicsConfig(Kc=2.0, wb=0.2))
    #: transition rates of the DYN12 cases (Table 7); G = 0 is DYN1
    G_values: Annotated[tuple[Gain, ...], Field(max_length=100)] = (0.5, 2.94, 5.88, 100.0)
    #: centre of the sigmoid on the measurement clock
    M_s: SecondsOrZero = 35.0
    run_in_choices_s: Annotated[
        tuple[Annotated[float, Field(ge=0, le=600)], ...], Field(min_length=1, max_length=100)
    ] = (5.0, 10.0, 15.0)
    #: at most an hour (why: the record and the forcing are built for the whole run)
    measurement_s: Seconds = 50.0
    #: DYN1 steady state used for sigma and the RMSE: 0 <= t < steady_state_s
    steady_state_s: Seconds = 30.0
    #: a decision (docs/methods/experiment.md): the gain acts on the input (control effectiveness); "output" = seed Eq. A.3
    gain_on: Literal["input", "output"] = "input"
    max_deflection_deg: Annotated[float, Field(gt=0, le=90)] = 15.0
    pilot: PilotConfig = field(default_factory=PilotConfig)

    @model_validator(mode="after")
    def _times(self) -> ExperimentConfig:
        if self.M_s >= self.measurement_s:
            raise ValueError(
                f"M_s ({self.M_s}) must lie inside the measurement window "
                f"(measurement_s = {self.measurement_s})"
            )
        if self.steady_state_s > self.measurement_s:
            raise ValueError("steady_state_s must not exceed measurement_s")
        return self
