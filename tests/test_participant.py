"""The simulated participant: parameter sets, traits, feedforward, detection, adaptation."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.linalg import solve_continuous_lyapunov

from app.config import ExperimentConfig, load_config
from app.dynamics.controlled_element import DYN1_EXPERIMENT, DYN2_EXPERIMENT, ControlledElement
from app.dynamics.forcing import ForcingFunction
from app.pilot.model import (
    VAR_DYN1,
    VAR_DYN2,
    closed_loop_u_responses,
    crossover_and_margin,
    remnant_gain_for_vaf,
    remnant_variance_integral,
    var_pilot,
)
from app.pilot.participant import (
    IDENTIFIED_DYN1,
    DetectionSettings,
    FeedforwardSettings,
    ParticipantTraits,
    SimulatedParticipant,
    experiment_pilots,
    participant_traits,
    pilot_pair,
)
from app.stick.simulated import build_pilot

TRAITS = {
    "k_e": 3.8,
    "k_de": 4.8,
    "k_spread": 0.4,
    "reaction_time_s": 0.8,
    "reaction_time_spread_s": 0.15,
    "gain_spread": 0.12,
    "delay_spread_s": 0.015,
}


def _forcing() -> ForcingFunction:
    exp = ExperimentConfig()
    fc = exp.forcing
    return ForcingFunction(
        n=fc.n_t,
        amp_deg=tuple(math.degrees(a) for a in fc.A_t_rad),
        phase_rad=fc.realizations[1],
        base_period_s=fc.base_period_s,
    )


def test_experiment_set_is_appendix_e_with_a_derived_dyn2() -> None:
    for display, (Kp, tau_L, tau_e, w_nm, z_nm, vaf) in IDENTIFIED_DYN1.items():
        p1, p2, v = experiment_pilots(display, DYN1_EXPERIMENT, DYN2_EXPERIMENT)
        assert (p1.Kp, p1.tau_L, p1.tau_e, p1.w_nm, p1.z_nm) == pytest.approx(
            (Kp, tau_L, tau_e, w_nm, z_nm), rel=1e-12
        )
        assert v == pytest.approx(vaf / 100.0)
        wc1, _ = crossover_and_margin(p1, *DYN1_EXPERIMENT)
        wc2, pm2 = crossover_and_margin(p2, *DYN2_EXPERIMENT)
        assert wc2 == pytest.approx(wc1 * VAR_DYN2[0] / VAR_DYN1[0], rel=1e-9)
        assert p2.tau_e == pytest.approx(tau_e + VAR_DYN2[1] - VAR_DYN1[1])
        assert p2.tau_L == pytest.approx(1.0 / DYN2_EXPERIMENT[1])
        assert (p2.w_nm, p2.z_nm) == (w_nm, z_nm)
        assert 20.0 < pm2 < 40.0  # a stable, less damped DYN2 loop, like Table 1's
    # the identified compensatory pilot: 2.55 rad/s and 65.9 deg on the experiment's DYN1
    p1, _, _ = experiment_pilots("compensatory", DYN1_EXPERIMENT, DYN2_EXPERIMENT)
    assert crossover_and_margin(p1, *DYN1_EXPERIMENT) == pytest.approx((2.5517, 65.860), abs=1e-3)
    # another CE keeps the crossover, not the gain
    q1, _, _ = experiment_pilots("compensatory", (30.0, 20.0), DYN2_EXPERIMENT)
    assert q1.Kp == pytest.approx(p1.Kp / 2.0, rel=1e-9)
    with pytest.raises(ValueError, match="display"):
        experiment_pilots("both", DYN1_EXPERIMENT, DYN2_EXPERIMENT)


def test_var_set_is_table_1() -> None:
    p1, p2, Kn1, Kn2 = pilot_pair("var", "pursuit", DYN1_EXPERIMENT, DYN2_EXPERIMENT, _forcing())
    assert p1 == var_pilot(*DYN1_EXPERIMENT, *VAR_DYN1)
    assert p2 == var_pilot(*DYN2_EXPERIMENT, *VAR_DYN2)
    assert Kn1 > 0 and Kn2 > 0
    with pytest.raises(ValueError, match="parameter_set"):
        pilot_pair("vra", "pursuit", DYN1_EXPERIMENT, DYN2_EXPERIMENT, _forcing())


def test_remnant_gain_reproduces_the_vaf() -> None:
    f = _forcing()
    p1, _, vaf = experiment_pilots("compensatory", DYN1_EXPERIMENT, DYN2_EXPERIMENT)
    tau_n = 0.06
    Kn = remnant_gain_for_vaf(vaf, p1, *DYN1_EXPERIMENT, f.amp_deg, f.omega_rad_s, tau_n)
    # remnant at the pilot's output: Lyapunov of K_n / (tau_n s + 1)^2 driven by unit white noise
    A = np.array([[-1 / tau_n, 0.0], [1 / tau_n, -1 / tau_n]])
    B = np.array([[1 / tau_n], [0.0]])
    P = solve_continuous_lyapunov(A, -B @ B.T)
    sigma_n2 = Kn * Kn * P[1, 1]
    # u: the forcing part at the ten sines plus the closed-loop remnant part
    u_ft, _ = closed_loop_u_responses(np.asarray(f.omega_rad_s), p1, *DYN1_EXPERIMENT)
    sigma_uft2 = float(np.sum(np.asarray(f.amp_deg) ** 2 / 2 * np.abs(u_ft) ** 2))
    sigma_un2 = Kn * Kn * remnant_variance_integral(p1, *DYN1_EXPERIMENT, tau_n) / math.pi
    assert 1.0 - sigma_n2 / (sigma_uft2 + sigma_un2) == pytest.approx(0.7585, abs=1e-6)
    with pytest.raises(ValueError, match="vaf"):
        remnant_gain_for_vaf(0.0, p1, *DYN1_EXPERIMENT, f.amp_deg, f.omega_rad_s)


def test_traits_are_the_participants_own() -> None:
    a = participant_traits("03", **TRAITS)
    assert a == participant_traits(3, **TRAITS) == participant_traits("P03", **TRAITS)
    b = participant_traits(4, **TRAITS)
    assert a != b
    nominal = participant_traits("", **TRAITS)
    assert nominal == ParticipantTraits(1.0, 0.0, 3.8, 4.8, 0.8)
    many = [participant_traits(p, **TRAITS) for p in range(1, 201)]
    assert np.mean([t.k_e for t in many]) == pytest.approx(3.8, abs=0.1)
    assert np.std([math.log(t.Kp_mult) for t in many]) == pytest.approx(0.12, abs=0.03)
    # any other id is a participant of its own, the same every time
    assert participant_traits("pilot-a", **TRAITS) == participant_traits("pilot-a", **TRAITS)
    assert participant_traits("pilot-a", **TRAITS) != participant_traits("pilot-b", **TRAITS)


def _participant(
    display: str,
    G: float,
    traits: ParticipantTraits,
    seed: int = 5,
    detection: DetectionSettings | None = None,
):
    p1, p2, Kn1, Kn2 = pilot_pair(display=display, parameter_set="experiment",
                                  dyn1=DYN1_EXPERIMENT, dyn2=DYN2_EXPERIMENT, forcing=_forcing())  # fmt: skip
    return SimulatedParticipant(
        p1,
        p2,
        Kn1,
        Kn2,
        G if G > 0 else 1.0,
        0.01,
        seed,
        traits=traits,
        detection=detection or DetectionSettings(),
        feedforward=FeedforwardSettings(0.1, 0.2, 0.3),
        display=display,
        ce_model1=DYN1_EXPERIMENT,
        ce_model2=DYN2_EXPERIMENT,
        ce_transition=(G, 35.0) if G > 0 else None,
    )


def _fly(pilot: SimulatedParticipant, G: float, run_in: float = 5.0) -> tuple[np.ndarray, ...]:
    f = _forcing()
    ce = ControlledElement(DYN1_EXPERIMENT, DYN2_EXPERIMENT, G, 35.0)
    n = round((run_in + 50.0) * 100)
    t = np.arange(n) * 0.01 - run_in
    e = np.empty(n)
    kp = np.empty(n)
    u = 0.0
    for k in range(n):
        ft = f.value(t[k])
        y = ce.y
        e[k] = ft - y
        kp[k] = pilot.params(t[k])[0]
        ce.step(u, t[k], 0.01)
        u = pilot.observe(t[k], ft, y)
    return t, e, kp


@pytest.mark.parametrize("display", ["compensatory", "pursuit"])
def test_detection_press_and_adaptation(display: str) -> None:
    traits = ParticipantTraits(k_e=3.6, k_de=4.5, reaction_time_s=0.8, k_y=2.0)
    pilot = _participant(display, 100.0, traits)
    t, e, kp = _fly(pilot, 100.0)
    det, press = pilot.detected_at, pilot.press_time
    assert det is not None and press is not None
    assert 35.0 < det < 45.0  # after the step, not before
    assert press == pytest.approx(det + pilot.reaction_time_s)
    assert pilot.M_pilot == pytest.approx(press + 0.5)
    # DYN1 pilot until the press, then towards DYN2
    p1 = pilot.p1
    assert np.all(np.abs(kp[t < press - 2.0] - p1.Kp) < 1e-3 * p1.Kp)
    assert kp[-1] < 0.2 * p1.Kp
    assert pilot.button(press) and not pilot.button(press - 0.01)
    # the steady state is tracked like the seed's participants (RMSE about 0.7 deg)
    ss = (t >= 0) & (t < 30)
    assert 0.5 < float(np.sqrt(np.mean(e[ss] ** 2))) < 0.9


def test_pursuit_notices_a_fast_change_sooner() -> None:
    traits = ParticipantTraits(
        k_e=50.0, k_de=50.0, reaction_time_s=0.8, k_y=2.0, k_u=50.0, k_du=50.0
    )
    blind = DetectionSettings(k_y_compensatory=0.0)
    comp = _participant("compensatory", 100.0, traits, detection=blind)
    purs = _participant("pursuit", 100.0, traits)
    _fly(comp, 100.0)
    _fly(purs, 100.0)
    # with e, de/dt and u thresholds out of reach only the pursuit model mismatch can fire
    assert comp.press_time is None and comp.detected_cues == ()
    assert purs.detected_at is not None and 35.0 < purs.detected_at < 38.0
    assert purs.detected_cues == ("y",)


def test_compensatory_sees_the_ce_answer_its_stick_differently() -> None:
    # the same internal-model cue on what the compensatory display shows, -e = y - f_t,
    # its threshold raised by k_y_compensatory (the forcing's own rate is noise to it):
    # with every other cue out of reach it notices a step of the CE, and not a DYN1 run
    traits = ParticipantTraits(
        k_e=50.0, k_de=50.0, reaction_time_s=0.8, k_y=2.0, k_u=50.0, k_du=50.0
    )
    seeing = DetectionSettings(k_y_compensatory=1.8)
    assert DetectionSettings().k_y_compensatory == 1.8  # the configuration's default
    comp = _participant("compensatory", 100.0, traits, detection=seeing)
    _fly(comp, 100.0, run_in=10.0)
    assert comp.detected_at is not None and 35.0 < comp.detected_at < 38.0
    assert comp.detected_cues == ("y",)
    still = _participant("compensatory", 0.0, traits, detection=seeing)
    _fly(still, 0.0, run_in=10.0)
    assert still.press_time is None and still.detected_cues == ()


def test_the_own_stick_alone_reveals_the_change() -> None:
    # e, de/dt and the pursuit mismatch out of reach: only proprioception (u, du/dt) is left
    traits = ParticipantTraits(
        k_e=50.0, k_de=50.0, reaction_time_s=0.8, k_y=50.0, k_u=3.5, k_du=3.5
    )
    moved = _participant("compensatory", 100.0, traits)
    _fly(moved, 100.0, run_in=10.0)
    assert moved.detected_at is not None and 35.0 < moved.detected_at < 45.0
    assert moved.detected_cues and set(moved.detected_cues) <= {"u", "du"}
    still = _participant("compensatory", 0.0, traits)
    _fly(still, 0.0, run_in=10.0)
    assert still.press_time is None
    off = _participant(
        "compensatory", 100.0, traits, detection=DetectionSettings(proprioception=False)
    )
    _fly(off, 100.0, run_in=10.0)
    assert off.press_time is None


def _pilot_weight(pilot: SimulatedParticipant, kp: np.ndarray) -> np.ndarray:
    # K_p is blended linearly between the DYN1 and DYN2 pilots (Appendix A)
    return (kp - pilot.p1.Kp) / (pilot.p2.Kp - pilot.p1.Kp)


def test_a_slow_change_is_followed_unawares_a_fast_one_is_not() -> None:
    # every cue out of reach: only the unconscious adaptation moves the pilot
    traits = ParticipantTraits(
        k_e=50.0, k_de=50.0, k_y=50.0, k_u=50.0, k_du=50.0, implicit_fraction=0.6
    )
    det = DetectionSettings(implicit_tau_s=2.0, implicit_rate_per_s=0.1)
    slow = _participant("compensatory", 0.5, traits, detection=det)
    t, _, kp = _fly(slow, 0.5)
    assert slow.press_time is None
    s = _pilot_weight(slow, kp)
    assert np.all(np.abs(s[t < 25.0]) < 0.01)  # CE weight below 0.7 %: nothing to follow
    # the CE's weight 0.6 * 1 / (1 + e^(-0.5 (t - 35))) is followed through a 2 s lag:
    # 2 s behind it on the way (its rate 0.075 / s is below the limit), all of it at the end
    k = int(np.searchsorted(t, 37.0))
    behind = 0.6 / (1.0 + math.exp(-0.5 * (37.0 - 2.0 - 35.0)))
    assert s[k] == pytest.approx(behind, abs=0.03)
    assert s[-1] == pytest.approx(0.6 * (1.0 / (1.0 + math.exp(-0.5 * 15.0))), abs=0.01)
    fast = _participant("compensatory", 100.0, traits, detection=det)
    t, _, kp = _fly(fast, 100.0)
    s = _pilot_weight(fast, kp)
    # a step outruns it: at most 0.1 of the transition per second, then the full 0.6
    for after in (1.0, 3.0):
        k = int(np.searchsorted(t, 35.0 + after))
        assert 0.0 < s[k] <= 0.1 * after + 0.011
    assert s[-1] == pytest.approx(0.6, abs=0.01)
    # a DYN1 run has nothing to follow
    still = _participant("compensatory", 0.0, traits, detection=det)
    _, _, kp = _fly(still, 0.0)
    assert np.all(kp == still.p1.Kp)


def test_a_sustained_larger_error_alone_reveals_the_change() -> None:
    # e, de/dt, u and the pursuit mismatch out of reach: only the error's RMS over the last
    # 2 s against its running RMS is left
    traits = ParticipantTraits(
        k_e=50.0, k_de=50.0, k_y=50.0, k_u=50.0, k_du=50.0, k_rms=2.0, reaction_time_s=0.8
    )
    moved = _participant("compensatory", 2.94, traits)
    _fly(moved, 2.94, run_in=10.0)
    assert moved.detected_at is not None and 35.0 < moved.detected_at < 45.0
    assert moved.detected_cues == ("rms",)
    still = _participant("compensatory", 0.0, traits)
    _fly(still, 0.0, run_in=10.0)
    assert still.press_time is None
    blind = _participant("compensatory", 2.94, ParticipantTraits(
        k_e=50.0, k_de=50.0, k_y=50.0, k_u=50.0, k_du=50.0, reaction_time_s=0.8))  # fmt: skip
    _fly(blind, 2.94, run_in=10.0)
    assert blind.press_time is None


def test_no_detection_while_the_spread_is_learnt() -> None:
    # thresholds far inside the spread: it fires at the first moment it may. The fade-in
    # (2 s) teaches nothing, then 8 s of learning: with a 5 s run-in that is t = 5 s
    # and it notices a deviation that lasts dwell_s
    traits = ParticipantTraits(k_e=0.3, k_de=0.3, reaction_time_s=0.8)
    dwell = DetectionSettings().dwell_s
    assert dwell > 0.0
    pilot = _participant("compensatory", 2.94, traits)
    _fly(pilot, 2.94, run_in=5.0)
    assert pilot.detected_at == pytest.approx(5.0 + dwell, abs=0.015)
    at_once = _participant("compensatory", 2.94, traits, detection=DetectionSettings(dwell_s=0.0))
    _fly(at_once, 2.94, run_in=5.0)
    assert at_once.detected_at == pytest.approx(5.0, abs=0.015)
    late = _participant("compensatory", 2.94, traits, detection=DetectionSettings(dwell_s=0.0))
    _fly(late, 2.94, run_in=15.0)  # the longest run-in covers it: armed from t = 0
    assert late.detected_at == pytest.approx(0.0, abs=0.015)


def test_a_skilled_participant_has_more_gain_and_less_remnant() -> None:
    many = [participant_traits(p, **TRAITS) for p in range(1, 41)]
    for tr in many:
        assert math.log(tr.remnant_mult) == pytest.approx(-2.0 * math.log(tr.Kp_mult))
    _, _, Kn1, _ = pilot_pair("experiment", "compensatory", DYN1_EXPERIMENT,
                               DYN2_EXPERIMENT, _forcing())  # fmt: skip
    tr = many[0]
    pilot = _participant("compensatory", 0.0, tr)
    assert pilot.Kn1 == pytest.approx(Kn1 * tr.remnant_mult)


def test_dyn1_run_keeps_the_dyn1_pilot_even_after_a_false_alarm() -> None:
    traits = ParticipantTraits(k_e=1.0, k_de=50.0, reaction_time_s=0.5, k_y=50.0)
    pilot = _participant("compensatory", 0.0, traits)
    _, _, kp = _fly(pilot, 0.0)
    assert pilot.press_time is not None  # threshold 1 sigma: it cries wolf
    assert np.all(kp == pilot.p1.Kp)
    # it watches again after each unconfirmed press (3 s later) and presses again
    ps = pilot.presses
    assert len(ps) > 3 and ps[0] == pilot.press_time
    assert all(b - a >= 3.0 for a, b in itertools.pairwise(ps))
    assert pilot.button(ps[1]) and not pilot.button(ps[1] - 0.01)


def test_reaction_time_is_seeded_lognormal() -> None:
    traits = ParticipantTraits(reaction_time_s=0.8)
    rts = np.array(
        [_participant("compensatory", 2.94, traits, s).reaction_time_s for s in range(300)]
    )
    assert rts.mean() == pytest.approx(0.8, rel=0.05)
    assert rts.std() / rts.mean() == pytest.approx(0.3, rel=0.2)
    assert _participant("compensatory", 2.94, traits, 7).reaction_time_s == pytest.approx(
        _participant("compensatory", 2.94, traits, 7).reaction_time_s
    )


def test_feedforward_is_the_filtered_inverse_ce() -> None:
    traits = ParticipantTraits()
    pilot = _participant("pursuit", 2.94, traits)
    w = 1.885
    t = np.arange(0, 60.0, 0.01)
    out = np.array([pilot._feedforward(float(tk), math.sin(w * tk)) for tk in t])
    s = 1j * w
    Kc, wb = DYN1_EXPERIMENT
    h = 0.1 * s * (s + wb) / Kc * np.exp(-0.2 * s) / (0.3 * s + 1) ** 2
    ref = np.abs(h) * np.sin(w * t + np.angle(h))
    late = t > 20.0
    # the filter derivatives are exact for the ZOH-held input; the residual is the
    # discretisation (half a step) of the delayed, interpolated input
    assert np.max(np.abs(out[late] - ref[late])) < 0.02 * np.abs(h)


def test_build_pilot_from_configuration() -> None:
    exp = load_config(ExperimentConfig)
    assert exp.pilot.parameter_set == "experiment" and exp.pilot.detection == "perceived"
    pilot = build_pilot(exp, 2.94, 1, 100.0, 1, "pursuit", "03")
    assert isinstance(pilot, SimulatedParticipant)
    pc = exp.pilot
    assert pilot.traits == participant_traits(
        "03",
        k_e=pc.detect_k_e,
        k_de=pc.detect_k_de,
        k_spread=pc.detect_k_spread,
        reaction_time_s=pc.reaction_time_s,
        reaction_time_spread_s=pc.reaction_time_spread_s,
        gain_spread=pc.gain_spread,
        delay_spread_s=pc.delay_spread_s,
        k_y=pc.detect_k_y,
        k_y_spread=pc.detect_k_y_spread,
        k_u=pc.detect_k_u,
        k_du=pc.detect_k_du,
        k_rms=pc.detect_k_rms,
        k_rms_spread=pc.detect_k_rms_spread,
        implicit_fraction=pc.implicit_fraction,
        implicit_fraction_spread=pc.implicit_fraction_spread,
        remnant_skill=pc.remnant_skill,
    )
    # the participant's knobs are configuration: the detection settings come from it
    d = pilot.detection
    assert (d.dwell_s, d.learn_s, d.learn_skip_s) == (pc.dwell_s, pc.learn_s, pc.learn_skip_s)
    assert (d.k_e_pursuit, d.k_y_compensatory) == (
        pc.detect_k_e_pursuit,
        pc.detect_k_y_compensatory,
    )
    assert (d.implicit_tau_s, d.implicit_rate_per_s, d.rms_window_s) == (
        pc.implicit_tau_s,
        pc.implicit_rate_per_s,
        pc.rms_window_s,
    )
    tuned = load_config(ExperimentConfig, None, {"pilot.dwell_s": 0.5, "pilot.detect_k_rms": 2.5})
    other = build_pilot(tuned, 2.94, 1, 100.0, 1, "pursuit", "03")
    assert other.detection.dwell_s == 0.5
    assert other.traits.k_rms != pilot.traits.k_rms
    var = load_config(ExperimentConfig, None, {"pilot.parameter_set": "var",
                                               "pilot.detection": "scheduled"})  # fmt: skip
    sched = build_pilot(var, 2.94, 1, 100.0, 1, "compensatory")
    assert sched.press_time == var.M_s + var.pilot.dM_s
    assert sched.p1.Kp == pytest.approx(var_pilot(*DYN1_EXPERIMENT, *VAR_DYN1).Kp)


def test_the_record_says_when_and_from_what_the_participant_noticed(tmp_path) -> None:
    # a fast run of the simulated participant: the record keeps its own account of the
    # detection beside the press the analysis sees (press = noticed + reaction time)
    from app.record.hdf5 import read_record
    from tests.conftest import cli, run_args

    cli(*run_args(tmp_path, display="pursuit", G="100", fast=True, extra=["--participant", "04"]))
    (path,) = tmp_path.glob("*.h5")
    rec = read_record(path, ["events/button_press_t"])
    a = rec.attrs
    assert a["sim_detection"] == "perceived"
    detected = float(a["sim_detected_s"])
    cues = str(a["sim_detect_cues"]).split(",")
    assert cues and set(cues) <= {"e", "de", "rms", "y", "u", "du"}
    press = float(rec["events/button_press_t"][0])
    # the press edge is seen on the next device sample after the pilot's press time
    assert press == pytest.approx(detected + float(a["sim_reaction_time_s"]), abs=0.011)
