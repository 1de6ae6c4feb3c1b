"""``simstick --script pilot``: the simulated pilot flying its own copy of a run."""

from __future__ import annotations

import numpy as np
import pytest

from app.config import ExperimentConfig, load_config
from app.run.pilot_script import PilotScript

SCHEDULED = {"pilot.detection": "scheduled"}


def _script(seed: int, G: float = 2.94, overrides: dict | None = None) -> PilotScript:
    exp = load_config(ExperimentConfig, None, SCHEDULED if overrides is None else overrides)
    return PilotScript(
        exp, display="compensatory", G=G, realization=2, run_in_s=5.0, rate_hz=100.0, seed=seed
    )


def test_press_at_m_pilot_and_stick_limits() -> None:
    s = _script(1)
    exp = load_config(ExperimentConfig, None, SCHEDULED)
    first = int(np.argmax(s.pressed))
    # M_pilot = M + dM on the measurement clock; the script's clock starts at the run-in
    assert first / 100.0 == pytest.approx(5.0 + exp.M_s + exp.pilot.dM_s, abs=0.011)
    assert np.abs(s.angles).max() <= exp.max_deflection_deg
    assert s.value(-1.0) == (0.0, False) and s.value(1e6) == (0.0, False)
    assert s.value(first / 100.0)[1] is True


def test_deterministic_per_seed_and_no_press_without_transition() -> None:
    np.testing.assert_array_equal(_script(3).angles, _script(3).angles)
    assert not np.array_equal(_script(3).angles, _script(4).angles)
    assert not _script(3, G=0.0).pressed.any()


def test_dm_spread_moves_the_press_per_seed_within_bounds() -> None:
    exp = load_config(
        ExperimentConfig, None, {"pilot.dM_s": 3.0, "pilot.dM_spread_s": 2.0, **SCHEDULED}
    )
    presses = []
    for seed in range(12):
        s = PilotScript(
            exp,
            display="compensatory",
            G=5.88,
            realization=1,
            run_in_s=5.0,
            rate_hz=100.0,
            seed=seed,
        )
        presses.append(int(np.argmax(s.pressed)) / 100.0 - 5.0 - exp.M_s)
    assert all(1.0 - 0.011 <= d <= 5.0 + 0.011 for d in presses)
    assert len({round(d, 2) for d in presses}) > 6  # really spread


def test_perceived_press_comes_after_the_change_and_varies() -> None:
    # default detection: the participant notices the change itself, some time after M
    presses = []
    for seed in range(4):
        s = _script(seed, G=100.0, overrides={})
        assert s.pressed.any()
        presses.append(int(np.argmax(s.pressed)) / 100.0 - 5.0 - 35.0)
    assert all(0.3 < d < 10.0 for d in presses), presses
    assert len(set(presses)) == 4
