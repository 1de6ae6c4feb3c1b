"""The seeds of a session's runs: every random draw a session makes, in one place.

The run-ins of all runs are drawn when the session is created, by one numpy Generator
seeded from ``(seed, participant)``; a repeat draws its own from
``(seed, participant, order, attempt)``. The simulated pilot's seed of every attempt comes
from ``SeedSequence((seed, participant, order, attempt))``. All are in the manifest and in the
records (``run_in_s``, ``seed``). Creating a session (:mod:`app.session.opening`) and
repeating a run (:mod:`app.session.runner`) both draw here, so the rules cannot drift apart.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["attempt_seed", "repeat_run_in", "session_run_ins"]


def attempt_seed(seed: int, participant: int, order: int, attempt: int) -> int:
    """Seed of the simulated pilot for one attempt of one run (a 32-bit integer)."""
    return int(np.random.SeedSequence([seed, participant, order, attempt]).generate_state(1)[0])


def session_run_ins(seed: int, participant: int, choices: Sequence[float], n: int) -> np.ndarray:
    """The run-ins of a new session's ``n`` runs, in session order."""
    rng = np.random.default_rng([seed, participant])
    return rng.choice(np.asarray(choices, dtype=float), size=n)


def repeat_run_in(
    seed: int, participant: int, order: int, attempt: int, choices: Sequence[float]
) -> float:
    """The run-in of a repeat: attempt ``attempt`` (2, 3 ...) of the run at ``order``."""
    rng = np.random.default_rng([seed, participant, order, attempt])
    return float(rng.choice(np.asarray(choices, dtype=float)))
