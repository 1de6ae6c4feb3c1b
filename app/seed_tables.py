"""The seed's tables and case names: the one leaf every layer may take its numbers from.

The seed is the MSc thesis the experiment reproduces. Table 2 (forcing function
frequencies and amplitudes), Table 6 (realization phases), Table 7 (the cases
and their names) and Table 1 (neuromuscular and VAR pilot parameters) live here
and nowhere else: :mod:`app.config` takes its defaults from them,
:mod:`app.dynamics`, :mod:`app.pilot` and :mod:`app.session` import them. The
module imports nothing from the project, so no layer has to reach upwards for
a number.
"""

from __future__ import annotations

import math

__all__ = [
    "A_T_RAD",
    "BASE_PERIOD_S",
    "DISPLAY_PREFIX",
    "NMS_DAMPING",
    "NMS_FREQ_RAD_S",
    "N_T",
    "REALIZATION_PHASES",
    "SEED_CASE_SUFFIX",
    "TRAINING_REALIZATION",
    "VAR_DYN1",
    "VAR_DYN2",
    "case_name",
    "format_G",
    "seed_case_name",
]

# --------------------------------------------------------------- forcing (Table 2, Table 6)

#: Integer frequency multiples n_t of the base frequency (seed Table 2).
N_T: tuple[int, ...] = (2, 5, 9, 13, 19, 27, 39, 51, 67, 83)

#: Amplitudes A_t [rad] (seed Table 2).
A_T_RAD: tuple[float, ...] = (
    2.905e-2,
    1.916e-2,
    1.020e-2,
    6.032e-3,
    3.356e-3,
    1.983e-3,
    1.230e-3,
    9.331e-4,
    7.541e-4,
    6.674e-4,
)

#: Period T_m of the multisine [s]; w_m = 2 pi / T_m.
BASE_PERIOD_S: float = 30.0

#: Phases phi_1..phi_10 [rad] of the experiment realizations (seed Table 6).
REALIZATION_PHASES: dict[int, tuple[float, ...]] = {
    1: (2.8410, 3.3190, 0.7180, 0.7680, 2.9250, 5.1450, 2.0850, 0.3830, 0.7630, 3.2470),
    2: (0.7139, 3.2003, 1.5536, 3.7235, 1.4086, 4.6871, 1.8420, 0.8073, 0.5509, 5.1815),
    3: (4.5118, 3.4325, 5.1605, 0.8211, 2.2409, 3.7935, 2.6510, 1.3646, 2.1103, 6.2505),
    4: (5.7206, 2.9644, 0.4830, 3.4292, 0.6900, 1.6630, 4.7891, 0.1654, 1.8372, 4.4607),
    5: (0.1654, 5.9872, 2.9338, 4.2986, 2.3155, 1.5733, 0.3204, 4.2230, 4.6754, 5.7880),
    6: (5.9672, 0.1799, 3.9664, 3.8851, 6.1022, 4.5394, 2.8688, 0.5136, 0.5194, 5.4870),
}

#: Realization 6 ("T" in Table 6) is used for training runs only.
TRAINING_REALIZATION: int = 6

# ---------------------------------------------------------------------- pilot (Table 1)

#: Neuromuscular natural frequency [rad/s] and damping (seed Table 1).
NMS_FREQ_RAD_S: float = 15.0
NMS_DAMPING: float = 0.7

#: VAR crossover frequency [rad/s] and effective delay [s] per dynamics (seed Table 1).
VAR_DYN1: tuple[float, float] = (3.17, 0.183)
VAR_DYN2: tuple[float, float] = (2.80, 0.323)

# ---------------------------------------------------------------------- cases (Table 7)

#: display -> first letter of the seed's case names (Section III.C)
DISPLAY_PREFIX: dict[str, str] = {"compensatory": "C", "pursuit": "P"}
#: transition rate G [1/s] -> the rest of the case name; G = 0 is DYN1 (no transition)
SEED_CASE_SUFFIX: dict[float, str] = {
    0.0: "1",
    0.5: "12S1",
    2.94: "12S2",
    5.88: "12F1",
    100.0: "12F2",
}


def format_G(G: float) -> str:
    """``G`` as the tables write it: ``0``, ``0.5``, ``2.94``, ``100``."""
    return f"{G:g}"


def _same_G(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)


def seed_case_name(display: str, G: float) -> str:
    """The seed's name of a case: ``C1``, ``C12S1`` ... ``C12F2``, ``P1`` ... ``P12F2``.

    Parameters
    ----------
    display : str
        ``"compensatory"`` or ``"pursuit"``.
    G : float
        Transition rate in 1/s; 0 is DYN1.

    Raises
    ------
    ValueError
        If the display or ``G`` is not one of the seed's.
    """
    prefix = DISPLAY_PREFIX.get(display)
    if prefix is None:
        raise ValueError(f"display {display!r}: expected one of {', '.join(DISPLAY_PREFIX)}")
    for g, suffix in SEED_CASE_SUFFIX.items():
        if _same_G(g, G):
            return prefix + suffix
    raise ValueError(
        f"G = {G!r}: expected one of the seed's {', '.join(format_G(g) for g in SEED_CASE_SUFFIX)}"
    )


def case_name(display: str, G: float) -> str:
    """The seed's case name, or ``C12G<value>`` for a transition rate the seed does not use.

    The name a run gets when whoever planned it named no case (a single
    ``trackexp run``); a run table's own case names take precedence.
    """
    try:
        return seed_case_name(display, G)
    except ValueError:
        return f"{'C' if display == 'compensatory' else 'P'}12G{G:g}"
