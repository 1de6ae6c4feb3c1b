"""What a single run is: condition, realization, run-in and where it belongs."""

from __future__ import annotations

from dataclasses import dataclass

from app.seed_tables import case_name

__all__ = ["RunPlan", "case_name", "record_stem"]


def record_stem(
    display: str,
    index: int,
    case: str,
    realization: int,
    *,
    attempt: int = 1,
    training: bool = False,
    participant: str = "",
) -> str:
    """The one file-naming scheme of records (no suffix).

    ``comp_007_C12S1_r3`` for a measurement run, ``..._try2`` for a repeat,
    ``comp_train_003_C1_r6`` for training, prefixed ``P<participant>_`` outside a
    session folder (a session folder is the participant's already). Records named
    by the older ``comp_run_007_...`` scheme stay readable: nothing reads a name,
    the analysis groups by the record's attributes.
    """
    who = f"P{participant}_" if participant else ""
    kind = "train_" if training else ""
    idx = f"{index:03d}_" if index else ""
    try_ = f"_try{attempt}" if attempt > 1 else ""
    return f"{who}{display[:4]}_{kind}{idx}{case}_r{realization}{try_}"


@dataclass(frozen=True)
class RunPlan:
    """One run to do.

    Attributes
    ----------
    display : {"compensatory", "pursuit"}
    G : float
        Transition rate of the sigmoid; 0 is DYN1 (no transition).
    realization : int
        Forcing function realization (Table 6; 6 is training).
    run_in_s : float
        Run-in before the measurement window.
    participant : str
    seed : int
        Seeds the simulated pilot (and nothing else in a real run).
    run_index : int
        1-based position in the participant's run table for the display; 0 outside a session.
    session : str
        Session id, empty outside a session.
    training : bool
    case : str
        The case's name as whoever made the plan calls it (a run table's own names
        reach the record's ``case`` attribute); empty gives the seed's name for
        (display, G), see :func:`case_name`.
    """

    display: str
    G: float
    realization: int
    run_in_s: float
    participant: str = ""
    seed: int = 0
    run_index: int = 0
    session: str = ""
    training: bool = False
    case: str = ""

    def __post_init__(self) -> None:
        if not self.case:
            object.__setattr__(self, "case", case_name(self.display, self.G))

    def file_stem(self) -> str:
        """The record's name (no suffix) by :func:`record_stem`."""
        return record_stem(
            self.display,
            self.run_index,
            self.case,
            self.realization,
            training=self.training,
            participant=self.participant,
        )
