"""The simulated stick: the seed's pilot model watching the display and moving a stick.

It behaves like the real device at the seam: it samples at the device's rate,
obeys the stick's deflection limit, and its button produces press and release
edges with receive times.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from app.config import ExperimentConfig, LabConfig
from app.dynamics.forcing import ForcingFunction
from app.pilot.participant import (
    DetectionSettings,
    FeedforwardSettings,
    SimulatedParticipant,
    participant_traits,
    pilot_pair,
)
from app.pilot.simulated import SimulatedPilot
from hardware.device import NO_SAMPLE, ButtonEdge, InputDevice, StickSample

__all__ = ["SimulatedStick", "build_pilot", "simulated_device"]


def _run_dM(dM: float, spread: float, seed: int) -> float:
    """This run's adaptation delay: the configured one, spread by the run's own seed."""
    if spread <= 0:
        return dM
    # a stream of its own, so the remnant noise of a seed is the same with or without spread
    rng = np.random.default_rng([seed, 0x644D])
    return max(0.0, dM + float(rng.uniform(-spread, spread)))


def build_pilot(
    exp: ExperimentConfig,
    G: float,
    realization: int,
    rate_hz: float,
    seed: int,
    display: str = "compensatory",
    participant: str = "",
) -> SimulatedPilot:
    """The simulated participant of one run (docs/methods/pilot.md; :mod:`app.pilot.participant`).

    The configured parameter set (``experiment`` by default, or ``var``) with the
    participant's own traits (drawn from its number), the remnant of Eq. C.8 (``var``) or of
    the identified VAF (``experiment``), the pursuit feedforward, and a press that comes
    from the participant's perception (``detection: perceived``) or at ``M + dM``
    (``scheduled``, the seed's simulations).
    """
    pc = exp.pilot
    fc = exp.forcing
    # K_n depends on the forcing function's amplitudes and frequencies only
    forcing = ForcingFunction(
        n=fc.n_t,
        amp_deg=tuple(math.degrees(a) for a in fc.A_t_rad),
        phase_rad=fc.realizations[realization],
        base_period_s=fc.base_period_s,
    )
    dyn1 = (exp.dyn1.Kc, exp.dyn1.wb)
    dyn2 = (exp.dyn2.Kc, exp.dyn2.wb)
    traits = participant_traits(
        participant,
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
    p1, p2, Kn1, Kn2 = pilot_pair(
        pc.parameter_set,
        display,
        dyn1,
        dyn2,
        forcing,
        Kp_mult=pc.Kp_mult * traits.Kp_mult,
        tau_e_shift=traits.tau_e_shift,
        P_n=pc.P_n,
        var1=(pc.dyn1_w_c, pc.dyn1_tau_e),
        var2=(pc.dyn2_w_c, pc.dyn2_tau_e),
        tau_n=pc.tau_n,
        w_nm=pc.w_nm,
        z_nm=pc.z_nm,
    )
    transition = G > 0
    perceived = pc.detection == "perceived"
    pilot = SimulatedParticipant(
        p1,
        p2,
        Kn1,
        Kn2,
        pc.G_pilot if pc.G_pilot > 0 else (G if transition else 1.0),
        1.0 / rate_hz,
        seed,
        traits=traits,
        detection=DetectionSettings(
            perceived=perceived,
            perception_tau_s=pc.perception_tau_s,
            spread_memory_s=pc.spread_memory_s,
            reaction_time_cv=pc.reaction_time_cv,
            adapt_delay_s=pc.adapt_delay_s,
            dwell_s=pc.dwell_s,
            learn_s=pc.learn_s,
            learn_skip_s=pc.learn_skip_s,
            proprioception=pc.proprioception,
            proprio_tau_s=pc.proprio_tau_s,
            implicit_tau_s=pc.implicit_tau_s,
            implicit_rate_per_s=pc.implicit_rate_per_s,
            rms_window_s=pc.rms_window_s,
            k_e_pursuit=pc.detect_k_e_pursuit,
            k_y_compensatory=pc.detect_k_y_compensatory,
        ),
        feedforward=FeedforwardSettings(
            pc.feedforward_gain, pc.feedforward_delay_s, pc.feedforward_filter_s
        ),
        display=display,
        ce_model1=dyn1,
        ce_model2=dyn2,
        ce_transition=(G, exp.M_s) if transition else None,
        tau_n=pc.tau_n,
        max_deflection_deg=exp.max_deflection_deg,
        press_duration_s=pc.press_duration_s,
    )
    if not perceived and transition:
        pilot.schedule(exp.M_s + _run_dM(pc.dM_s, pc.dM_spread_s, seed))
    return pilot


class SimulatedStick(InputDevice):
    """An :class:`~hardware.device.InputDevice` driven by a :class:`SimulatedPilot`.

    The pilot is stepped in :meth:`observe` with what the display shows; the
    stick angle it produces becomes the newest sample, stamped with the
    observation time, so the loop reads it on its next tick. The device
    samples at ``device_rate_hz``: between two device samples the stick
    reports its previous value, as a real stick on a slower bus would.
    """

    def __init__(self, pilot: SimulatedPilot, device_rate_hz: float) -> None:
        self.pilot = pilot
        self.period_s = 1.0 / device_rate_hz
        self._period_ns = round(1e9 / device_rate_hz)
        self._sample: StickSample = NO_SAMPLE
        self._edges: list[ButtonEdge] = []
        self._pressed = False
        self._next_sample_ns = -1
        self._seq = 0

    def drain_stale(self) -> None:
        self._edges.clear()

    def latest(self, now_ns: int) -> StickSample:
        return self._sample

    def run_report(self) -> dict[str, float | str]:
        pilot = self.pilot
        if not isinstance(pilot, SimulatedParticipant):
            return {}
        # why the simulated participant pressed: the analysis sees only the press
        detected = pilot.detected_at
        return {
            "sim_detected_s": math.nan if detected is None else float(detected),
            "sim_detect_cues": ",".join(pilot.detected_cues),
            "sim_reaction_time_s": pilot.reaction_time_s,
            "sim_detection": "perceived" if pilot.detection.perceived else "scheduled",
        }

    def drain_edges(self) -> list[ButtonEdge]:
        edges, self._edges = self._edges, []
        return edges

    def observe(self, t: float, ft_deg: float, y_deg: float, now_ns: int) -> None:
        # the pilot sees what the display shows: e (and, in pursuit, f_t for its
        # feedforward); a SimulatedParticipant also watches it for the change
        u = self.pilot.observe(t, ft_deg, y_deg)
        if now_ns >= self._next_sample_ns:
            self._seq += 1
            self._sample = StickSample(u, True, t, now_ns, self._seq)
            self._next_sample_ns = (
                now_ns + self._period_ns
                if self._next_sample_ns < 0
                else self._next_sample_ns + self._period_ns
            )
        pressed = self.pilot.button(t)
        if pressed != self._pressed:
            self._pressed = pressed
            self._edges.append(ButtonEdge(pressed, now_ns, t))


class CodecQuantizedStick(InputDevice):
    """The simulated stick seen through the CAN profile's signal coding, without a bus.

    ``--fast`` runs faster than real time, where a bus and its receiver thread
    cannot keep step. Each sample is still turned into the profile's raw
    signal values and decoded back (the DBC's scale, resolution, limits and,
    for J1939, the direction bits); only the packing into frame bytes, which
    the tests and real-time runs cover, is left out (it cost 80 % of the tick).
    """

    def __init__(self, inner: SimulatedStick, profile: Any) -> None:
        self.inner = inner
        self.binding = profile.stick
        self.clip = profile.clip
        self.period_s = inner.period_s
        self._seq = 0
        self._sample: StickSample = NO_SAMPLE

    def latest(self, now_ns: int) -> StickSample:
        s = self.inner.latest(now_ns)
        if s.seq != self._seq:
            self._seq = s.seq
            reading = self.binding.decode(self.binding.encode_values(self.clip(s.angle_deg), True))
            self._sample = StickSample(reading.angle_deg, s.valid, s.device_ts, s.recv_ns, s.seq)
        return self._sample

    def drain_edges(self) -> list[ButtonEdge]:
        return self.inner.drain_edges()

    def drain_stale(self) -> None:
        self.inner.drain_stale()

    def observe(self, t: float, ft_deg: float, y_deg: float, now_ns: int) -> None:
        self.inner.observe(t, ft_deg, y_deg, now_ns)

    def run_report(self) -> dict[str, float | str]:
        return self.inner.run_report()


def simulated_device(
    exp: ExperimentConfig,
    lab: LabConfig,
    *,
    G: float,
    realization: int,
    display: str,
    rate_hz: int,
    seed: int,
    fast: bool = False,
    participant: str = "",
) -> InputDevice:
    """Factory registered as ``--stick sim``.

    With ``stick.sim_via_can`` (the default) the pilot's stick travels the CAN
    path of the configured profile: in real time over a virtual bus (sender
    thread, receiver thread, decode, staleness, edges), in ``--fast`` through
    the codec alone.
    """
    pilot = build_pilot(exp, G, realization, rate_hz, seed, display, participant)
    stick = SimulatedStick(pilot, lab.stick.device_rate_hz)
    if not lab.stick.sim_via_can:
        return stick
    from app.stick.can import can_options

    opts = can_options(exp, lab)
    if fast:
        from hardware.profiles import load_profile

        profile = load_profile(
            opts["profile"],
            stick_sa=opts["stick_sa"],
            button_sa=opts["button_sa"],
            max_deflection_deg=opts["max_deflection_deg"],
        )
        return CodecQuantizedStick(stick, profile)
    from hardware.can_device import CanRoutedDevice

    return CanRoutedDevice(stick, interface="virtual", sender=lab.stick.sim_sender, **opts)
