"""``--stick can``: the lab's side-stick and button over CAN (``hardware.can_device``)."""

from __future__ import annotations

from app.config import ExperimentConfig, LabConfig
from hardware.device import InputDevice


def can_options(exp: ExperimentConfig, lab: LabConfig) -> dict[str, object]:
    """The CAN device's options from the lab file (stick section)."""
    st = lab.stick
    return {
        "profile": st.can.profile,
        "stick_sa": st.can.stick_sa,
        "button_sa": st.can.button_sa,
        "max_deflection_deg": exp.max_deflection_deg,
        "device_period_s": 1.0 / st.device_rate_hz,
        "stale_periods": st.stale_periods,
        "stale_value": st.stale_value,
    }


def can_device(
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
    """Factory registered as ``--stick can``: reads the bus named in the lab file."""
    from app.errors import UserError
    from hardware.can_device import CanInputDevice

    if fast:
        raise UserError("--stick can reads real hardware in real time; drop --fast")
    c = lab.stick.can
    return CanInputDevice(
        interface=c.interface, channel=c.channel, bitrate=c.bitrate, **can_options(exp, lab)
    )
