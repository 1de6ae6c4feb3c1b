"""A participant's session: the run table in order, waits between runs, resume after a crash.

The session folder (``<out>/P03``, or ``<out>`` itself when it already holds a
``session.json``) holds one record per attempt and the manifest
(:mod:`app.session.manifest`). The manifest is written before every run (the attempt marked
``running`` with its file name) and after it, so that after a crash resume knows which file
belonged to which run: a ``.h5.partial`` is recovered (kept, marked incomplete) and the run
is done again under a new name. Nothing recorded is overwritten: every attempt has its own
file (``comp_007_C12S1_r3.h5``, then ``comp_007_C12S1_r3_try2.h5`` ...).

Seeds: the run-ins of all runs are drawn when the session is created, by one numpy
Generator seeded from ``(seed, participant)``; a repeat draws its own from
``(seed, participant, order, attempt)``. The simulated pilot's seed of every attempt comes
from ``SeedSequence((seed, participant, order, attempt))``. All are in the manifest and in the
records (``run_in_s``, ``seed``).
"""

from __future__ import annotations

import functools
import hashlib
import math
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from app import __version__
from app.config import ExperimentConfig, LabConfig, dump_yaml
from app.errors import RecordError, UserError
from app.record.hdf5 import RESERVE_SUFFIX, partial_name, read_record, recover_partial
from app.record.layout import FINAL_SUFFIX, PARTIAL_SUFFIX
from app.record.lock import RecordBusy, locked_by
from app.run.execute import RunOptions, RunResult, StopWord, execute_run, record_path
from app.run.plan import RunPlan, record_stem
from app.session import manifest as mf
from app.session.manifest import Attempt, Manifest, RunEntry, TrainingEntry
from app.session.progress import ProgressInfo, SessionProgress, format_progress
from app.session.runtable import Experiment, ExperimentDefinition, file_hashes, plan_for
from app.session.training import Stability, StableCriterion, assess, lsq_slope, training_draw

__all__ = [
    "READY_TEXT",
    "REST_TEXT",
    "WORDS",
    "Decide",
    "Prompt",
    "SessionOutcome",
    "attempt_seed",
    "auto_decide",
    "config_hash",
    "experiment_values",
    "open_session",
    "reconcile",
    "run_session",
    "run_stem",
    "run_training",
    "screen_decide",
    "session_folder",
    "terminal_decide",
    "training_stem",
]

#: what the experimenter can answer between runs
WORDS = ("start", "repeat", "skip", "quit")
#: in --auto a run that ends incomplete this often in a row stops the session
_MAX_AUTO_FAILURES = 3
#: stop words of execute_run that mean "the whole session stops", not only this run
_SESSION_STOPS = frozenset({StopWord.QUIT, StopWord.SIGINT, StopWord.SIGTERM, StopWord.SIGHUP})


# --------------------------------------------------------------------------- names, seeds


def run_stem(display: str, index: int, case: str, realization: int, attempt: int = 1) -> str:
    """File name (no suffix) of a measurement run: ``comp_007_C12S1_r3``, ``..._try2``."""
    return record_stem(display, index, case, realization, attempt=attempt)


def training_stem(display: str, number: int, case: str, realization: int) -> str:
    """File name (no suffix) of a training run: ``comp_train_003_C1_r6``."""
    return record_stem(display, number, case, realization, training=True)


def attempt_seed(seed: int, participant: int, order: int, attempt: int) -> int:
    """Seed of the simulated pilot for one attempt of one run (a 32-bit integer)."""
    return int(np.random.SeedSequence([seed, participant, order, attempt]).generate_state(1)[0])


def _repeat_run_in(
    seed: int, participant: int, order: int, attempt: int, choices: Sequence[float]
) -> float:
    rng = np.random.default_rng([seed, participant, order, attempt])
    return float(rng.choice(np.asarray(choices, dtype=float)))


def config_hash(exp: ExperimentConfig) -> str:
    """sha256 of the resolved experiment configuration (what makes runs comparable)."""
    return hashlib.sha256(dump_yaml(exp).encode("utf-8")).hexdigest()


def session_folder(out: Path, participant: int) -> Path:
    """``out`` itself if it holds a session manifest, else ``out/P<participant, 2 digits>``."""
    out = Path(out)
    if mf.manifest_path(out).is_file():
        return out
    return out / f"P{participant:02d}"


# --------------------------------------------------------------------------- configuration


def experiment_values(definition: ExperimentDefinition) -> dict[str, Any]:
    """The configuration values a run-table folder defines, as dotted keys (a layer of values).

    The run-table folder says which conditions exist (Table 7); the configuration runs one
    DYN1 -> DYN2 pair and one sigmoid centre, so every case must agree on them. The values
    go into the configuration as they are (floats, lists), not as ``--set`` text that is
    rendered and parsed back.

    Raises
    ------
    UserError
        When the cases disagree (a definition this version cannot run).
    """
    cases = definition.cases
    src = "experiment.yaml"
    start = {(c.K_c1, c.w_b1) for c in cases}
    trans = [c for c in cases if c.transition]
    final = {(c.K_c2, c.w_b2) for c in trans}
    centres = {c.M_s for c in trans}
    if len(start) > 1 or len(final) > 1 or len(centres) > 1:
        raise UserError(
            f"{src} of {definition.name}: expected every case to share K_c1, w_b1 and every "
            f"transition case K_c2, w_b2, M_s (one DYN1 -> DYN2 pair per experiment); got "
            f"initial {sorted(start)}, final {sorted(final)}, M {sorted(centres, key=lambda m: math.inf if m is None else m)}"
        )
    kc1, wb1 = next(iter(start))
    values: dict[str, Any] = {
        "dyn1.Kc": kc1,
        "dyn1.wb": wb1,
        "measurement_s": definition.measurement_s,
        "run_in_choices_s": list(definition.run_in_choices_s),
        "forcing.training_realization": definition.training_realization,
    }
    if trans:
        kc2, wb2 = next(iter(final))
        values.update(
            {
                "dyn2.Kc": kc2,
                "dyn2.wb": wb2,
                "M_s": next(iter(centres)),
                "G_values": sorted({c.G for c in trans}),
            }
        )
    return values


# --------------------------------------------------------------------------- create / resume


def _new_manifest(
    experiment: Experiment,
    participant: int,
    seed: int,
    exp: ExperimentConfig,
    overrides: Sequence[str],
) -> Manifest:
    plan = plan_for(experiment, participant)
    specs = plan.in_order()
    rng = np.random.default_rng([seed, participant])
    run_ins = rng.choice(np.asarray(exp.run_in_choices_s, dtype=float), size=len(specs))
    runs = [
        RunEntry(
            order=i,
            index=s.index,
            display=s.display,
            case=s.case,
            G=float(s.G),
            realization=int(s.realization),
            run_in_s=float(run_ins[i - 1]),
            seed=attempt_seed(seed, participant, i, 1),
        )
        for i, s in enumerate(specs, start=1)
    ]
    created = mf.now_utc()
    stamp = created.replace("-", "").replace(":", "").replace("+0000", "Z")
    return Manifest(
        session_id=f"{experiment.name}-P{participant:02d}-{stamp}",
        participant=participant,
        experiment_dir=str(Path(experiment.directory).resolve()),
        experiment_name=experiment.name,
        file_hashes=dict(experiment.file_hashes),
        table_hash=experiment.hash,
        config_hash=config_hash(exp),
        config_overrides=list(overrides),
        seed=seed,
        display_order=list(plan.display_order),
        software_version=__version__,
        created_utc=created,
        updated_utc=created,
        runs=runs,
    )


def _check_same(
    folder: Path,
    m: Manifest,
    experiment: Experiment,
    participant: int,
    seed: int | None,
    exp: ExperimentConfig,
) -> None:
    where = mf.manifest_path(folder)
    if m.participant != participant:
        raise UserError(
            f"{where}: this is the session of participant {m.participant}, not {participant}; "
            "give another --out for a new participant"
        )
    now = file_hashes(experiment.directory)
    changed = [
        name
        for name in sorted(set(now) | set(m.file_hashes))
        if now.get(name) != m.file_hashes.get(name)
    ]
    if changed:
        what = ", ".join(
            f"{Path(experiment.directory) / n}"
            + (" (added)" if n not in m.file_hashes else " (removed)" if n not in now else "")
            for n in changed
        )
        raise UserError(
            f"{where}: the experiment changed since the session began ({m.created_utc}): "
            f"{what} differs from the version the session was started with; restore it, or "
            "start a new session in another folder"
        )
    if seed is not None and seed != m.seed:
        raise UserError(f"{where}: the session was started with --seed {m.seed}, not {seed}")
    if config_hash(exp) != m.config_hash:
        sets = " ".join(f"--set {s}" for s in m.config_overrides) or "no --set flags"
        raise UserError(
            f"{where}: the experiment configuration (--config / --set) differs from the one "
            f"the session was started with ({sets}); use the same flags to resume"
        )


def open_session(
    out: Path,
    experiment: Experiment,
    participant: int,
    exp: ExperimentConfig,
    *,
    seed: int | None = None,
    overrides: Sequence[str] = (),
    require_existing: bool = False,
    echo: Callable[[str], None] = print,
) -> tuple[Path, Manifest, bool]:
    """Create a session folder, or open an existing one for resuming.

    Parameters
    ----------
    out : pathlib.Path
        ``--out``; see :func:`session_folder`.
    experiment : Experiment
        The run-table folder, loaded.
    participant : int
    exp : ExperimentConfig
        The resolved configuration runs use (its hash is kept).
    seed : int, optional
        Seed of a new session (default 0); for an existing one it must match.
    overrides : sequence of str
        The ``--set`` flags, kept in the manifest for people.
    require_existing : bool
        ``--resume``: refuse when there is no session yet.

    Returns
    -------
    folder, manifest, created
        ``created`` is True for a new session. An existing one has been reconciled
        with the folder (:func:`reconcile`).

    Raises
    ------
    UserError
        Unknown participant; a different participant, seed, configuration or a changed
        experiment file for an existing session (the message names the file).
    """
    folder = session_folder(out, participant)
    if mf.manifest_path(folder).is_file():
        m = mf.read_manifest(folder)
        _check_same(folder, m, experiment, participant, seed, exp)
        for line in reconcile(folder, m):
            echo(line)
        mf.write_manifest(folder, m)
        return folder, m, False
    if require_existing:
        raise UserError(f"{folder}: no session to resume (no {mf.MANIFEST_NAME})")
    if folder.exists() and any(folder.glob(f"*{FINAL_SUFFIX}*")):
        raise UserError(
            f"{folder}: holds records but no {mf.MANIFEST_NAME}; refusing to start a session "
            "among foreign records"
        )
    try:
        m = _new_manifest(experiment, participant, 0 if seed is None else seed, exp, overrides)
    except (KeyError, ValueError) as exc:
        raise UserError(f"{experiment.directory}: {exc}") from None
    mf.write_manifest(folder, m)
    return folder, m, True


def _settle_from_disk(folder: Path, att: Attempt) -> str:
    """Settle an attempt left ``running`` by a crash, from what is on disk."""
    final = folder / att.file
    partial = partial_name(final)
    busy = locked_by(final)
    if busy is not None:  # a live writer: neither its partial nor its reserve is ours
        return f"{att.file}: recording in progress by pid {busy}; left as it is"
    # the writer's disk-space reserve holds no data; after a crash it is only in the way
    final.with_name(final.name + RESERVE_SUFFIX).unlink(missing_ok=True)
    if partial.exists():
        try:
            rec_path = recover_partial(partial, "recovered by session resume after a crash")
        except RecordError as exc:
            att.settle(mf.INCOMPLETE, note=f"crashed; partial record not recoverable ({exc})")
            return f"{partial.name}: could not be recovered ({exc}); left as it is"
        rec = read_record(rec_path)
        n = len(rec.data.get("t", ()))
        att.settle(mf.INCOMPLETE, note=f"crashed; recovered from the partial record ({n} ticks)")
        return f"{att.file}: recovered after a crash ({n} ticks), marked incomplete"
    if final.exists():
        a = read_record(final).attrs
        status = (
            (mf.COMPLETE if a.get("valid") else mf.INVALID) if a.get("complete") else mf.INCOMPLETE
        )
        rmse = a.get("rmse_deg")
        rmse_ss = a.get("rmse_ss_deg")
        att.settle(
            status,
            rmse if isinstance(rmse, float) else None,
            rmse_ss if isinstance(rmse_ss, float) else None,
            int(a.get("n_faults", 0)),
            "finished before a crash; outcome read from the record",
        )
        return f"{att.file}: finished before the crash, {status}"
    att.settle(mf.INCOMPLETE, note="stopped before anything was recorded")
    return f"{att.file}: never written (stopped before the run began)"


def _attempts(m: Manifest) -> Iterator[Attempt]:
    for r in m.runs:
        yield from r.attempts
    for t in m.training:
        yield t.attempt


def reconcile(folder: Path, m: Manifest) -> list[str]:
    """Bring the manifest in line with the folder after a crash.

    Attempts left ``running`` are settled from their files (a partial is recovered with
    :func:`~app.record.hdf5.recover_partial` and marked incomplete); partial records that
    no attempt names are recovered too and noted. Returns one line per change.
    """
    lines = []
    for att in _attempts(m):
        if att.status == mf.RUNNING:
            line = _settle_from_disk(folder, att)
            m.note(line)
            lines.append(line)
    # an attempt's own partial that is still here could not be recovered: already noted
    known = {partial_name(folder / a.file).name for a in _attempts(m)}
    for partial in sorted(folder.glob(f"*{PARTIAL_SUFFIX}")):
        if partial.name in known:
            continue
        try:
            out = recover_partial(partial, "recovered by session resume (not in the manifest)")
            line = f"{out.name}: partial record not in the manifest, recovered (incomplete)"
        except RecordBusy as exc:  # another live process writes it: nothing is wrong with it
            who = f"pid {exc.pid}" if exc.pid else "another process"
            line = f"{partial.name}: partial record not in the manifest, recording in progress by {who}; left as it is"
        except RecordError as exc:
            line = f"{partial.name}: partial record not in the manifest, not recoverable ({exc})"
        m.note(line)
        lines.append(line)
    for r in m.runs:
        r.refresh()
    return lines


# --------------------------------------------------------------------------- deciding


#: what the participant sees between runs: nothing about the design (condition, run count,
#: keys, faults); the previous run's score stays top left on the ready screen
READY_TEXT = "Ready"
#: between two display blocks, and at the end of the session
REST_TEXT = "Rest"


@dataclass(frozen=True)
class Prompt:
    """What the experimenter decides on between runs.

    Everything here is for the experimenter's terminal; the participant's screen shows only
    :meth:`participant_text`.

    Attributes
    ----------
    next_run : RunEntry or None
        The run "start" would do (None at the end of a display's table).
    last_run : RunEntry or None
        The run "repeat" would do again (None before the first run of a block).
    n_display : int
        Runs in the display's table.
    note : str
        Outcome of the last run, when worth saying (incomplete, invalid ...).
    training : bool
        A training run is next (``note`` says which); skip and quit both end training.
    invalid_runs : tuple of RunEntry
        At the end of a display's table: its runs whose record is invalid ("repeat" does
        them again).
    progress : SessionProgress, optional
        Counters and ETA for the experimenter's progress bar.
    last_result : str
        One line on the last run: status, RMSE, presses, faults.
    trend : str
        The steady-state RMSE trend of the last run's condition.
    """

    next_run: RunEntry | None
    last_run: RunEntry | None
    n_display: int
    note: str = ""
    training: bool = False
    invalid_runs: tuple[RunEntry, ...] = ()
    progress: SessionProgress | None = None
    last_result: str = ""
    trend: str = ""

    @property
    def end_of_block(self) -> bool:
        """No next run: the display's table is through."""
        return self.next_run is None and not self.training

    def participant_text(self) -> str:
        """The participant's screen: a neutral "Ready", or "Rest" at the end of a block."""
        return REST_TEXT if self.end_of_block else READY_TEXT

    def keys(self) -> list[str]:
        """The keys the experimenter has now, one item each."""
        if self.training:
            return ["space / Enter: start", "q: end training"]
        out = ["space / Enter: start" if self.next_run is not None else "space / Enter: go on"]
        if self.next_run is None and self.invalid_runs:
            runs = ", ".join(str(r.index) for r in self.invalid_runs)
            out.append(f"r: repeat the invalid runs ({runs})")
        elif self.last_run is not None:
            out.append(f"r: repeat run {self.last_run.index} ({self.last_run.case})")
        if self.next_run is not None:
            out.append(f"s: skip run {self.next_run.index}")
        out.append("q: quit (resume later)")
        return out

    def lines(self) -> list[str]:
        """The terminal's text, one item per line: note, next run, keys."""
        out = []
        if self.note:
            out.append(self.note)
        if self.training:
            return [*out, *self.keys()]
        if self.next_run is not None:
            r = self.next_run
            out.append(
                f"next: run {r.index} of {self.n_display}, {r.display} {r.case} r{r.realization}"
            )
        else:
            out.append("end of this display's runs")
            if self.invalid_runs:
                out.append(
                    "invalid: " + ", ".join(f"run {r.index} ({r.case})" for r in self.invalid_runs)
                )
        return [*out, *self.keys()]


#: ``decide(prompt, presenter) -> one of WORDS`` (anything else asks again)
Decide = Callable[[Prompt, Any], str]


class _AutoDecide:
    """``--auto``: always start. ``unattended``: nobody is there to answer, so a run that
    keeps failing stops the session instead of being tried forever."""

    unattended = True

    def __call__(self, _prompt: Prompt, _presenter: Any) -> str:
        return "start"


auto_decide: Decide = _AutoDecide()


def screen_decide(prompt: Prompt, presenter: Any) -> str:
    """Keys on the ready screen: space / Enter start, r repeat, s skip, q / Esc quit.

    The participant sees only :meth:`Prompt.participant_text` (and the last score); the
    prompt's lines are for the experimenter's terminal (:mod:`app.session.view`).
    """
    if presenter is None:
        raise UserError("no screen to wait on; use --auto or the terminal")
    word = presenter.wait_ready(
        False,
        prompt.participant_text(),
        accept=("start", "repeat", "skip", "quit", "abort"),
        show_last_score=not prompt.end_of_block,
    )
    return "quit" if word == "abort" else word


def terminal_decide(stdin: TextIO | None = None, stdout: TextIO | None = None) -> Decide:
    """Ask on the terminal: Enter start, r repeat, s skip, q quit; end of input quits."""
    keys = {"": "start", "start": "start", "r": "repeat", "repeat": "repeat", "s": "skip",
            "skip": "skip", "q": "quit", "quit": "quit"}  # fmt: skip

    def decide(prompt: Prompt, _presenter: Any) -> str:
        src = stdin if stdin is not None else sys.stdin
        dst = stdout if stdout is not None else sys.stdout
        while True:
            dst.write(" | ".join(prompt.lines()) + " > ")
            dst.flush()
            line = src.readline()
            if not line:
                dst.write("(end of input: quit)\n")
                return "quit"
            word = keys.get(line.strip().lower())
            if word is not None:
                return word
            dst.write(f"unknown answer {line.strip()!r}\n")

    return decide


# --------------------------------------------------------------------------- running


@dataclass
class SessionOutcome:
    """How :func:`run_session` ended.

    ``state``: ``finished`` (nothing left in the displays asked for), ``quit`` (the
    experimenter), ``stopped`` (Ctrl-C / SIGTERM during a run), ``limit`` (``max_runs``).
    """

    state: str
    attempts: int = 0
    elapsed_s: float = 0.0
    lines: list[str] = field(default_factory=list)


def _status_of(result: RunResult) -> str:
    if not result.complete:
        return mf.INCOMPLETE
    return mf.COMPLETE if result.valid else mf.INVALID


def _note_of(result: RunResult) -> str:
    if not result.complete:
        return f"stopped early ({result.stop_word or 'stopped'})"
    return result.invalid_reason


def _execute(
    folder: Path,
    m: Manifest,
    att: Attempt,
    plan: RunPlan,
    exp: ExperimentConfig,
    lab: LabConfig,
    opts: RunOptions,
    presenter: Any,
    extra: dict[str, Any],
    discard: Callable[[], None],
) -> RunResult | None:
    """Run one attempt already listed in the manifest and settle it.

    Returns None, after ``discard()`` took the attempt out of the manifest, when nothing
    was recorded (stopped at the ready screen, or refused before it began).
    """
    final = folder / att.file
    try:
        result = execute_run(
            plan, exp, lab, folder, opts, presenter,
            stem=att.file[: -len(FINAL_SUFFIX)], extra_attrs=extra,
        )  # fmt: skip
    except BaseException:
        if final.exists() or partial_name(final).exists():
            _settle_from_disk(folder, att)
        else:
            discard()
        mf.write_manifest(folder, m)
        raise
    if result.path is None:
        discard()
        mf.write_manifest(folder, m)
        return None
    att.file = result.path.name
    att.settle(
        _status_of(result), result.rmse_deg, result.rmse_ss_deg, len(result.faults),
        _note_of(result),
    )  # fmt: skip
    return result


def _new_attempt(folder: Path, stem: str, run_in_s: float, seed: int) -> Attempt:
    final = record_path(folder, stem)
    return Attempt(
        file=final.name, status=mf.RUNNING, run_in_s=run_in_s, seed=seed, started_utc=mf.now_utc()
    )


def _do_run(
    folder: Path,
    m: Manifest,
    entry: RunEntry,
    exp: ExperimentConfig,
    lab: LabConfig,
    opts: RunOptions,
    presenter: Any,
) -> RunResult | None:
    n = len(entry.attempts) + 1
    if n == 1:
        run_in, seed = entry.run_in_s, entry.seed
    else:
        run_in = _repeat_run_in(m.seed, m.participant, entry.order, n, exp.run_in_choices_s)
        seed = attempt_seed(m.seed, m.participant, entry.order, n)
    att = _new_attempt(
        folder, run_stem(entry.display, entry.index, entry.case, entry.realization, n), run_in, seed
    )
    entry.attempts.append(att)
    mf.write_manifest(folder, m)
    plan = RunPlan(
        display=entry.display,
        G=entry.G,
        realization=entry.realization,
        run_in_s=run_in,
        participant=str(m.participant),
        seed=seed,
        run_index=entry.index,
        session=m.session_id,
        case=entry.case,
    )
    extra = {"session_order": entry.order, "attempt": n, "table_hash": m.table_hash}
    result = _execute(
        folder, m, att, plan, exp, lab, opts, presenter, extra, lambda: entry.attempts.remove(att)
    )
    mf.write_manifest(folder, m)
    return result


def _rmse_ss(entry: RunEntry) -> float:
    for a in reversed(entry.attempts):
        if a.status in (mf.COMPLETE, mf.INVALID) and a.rmse_ss_deg is not None:
            return a.rmse_ss_deg
    return math.nan


def _trend(entries: Sequence[RunEntry], case: str) -> float:
    """Slope of the steady-state RMSE over the runs of one condition, in table order.

    Steady state (``0 <= t < steady_state_s``, before any change) and per condition: the
    whole-window RMSE of a transition run is larger by the change itself, so a trend over
    all runs mixes practice with the order of the conditions.
    """
    done = [r for r in entries if r.case == case and r.done and not r.skipped]
    return lsq_slope([_rmse_ss(r) for r in sorted(done, key=lambda r: r.index)])


def _trained(m: Manifest, display: str) -> bool:
    return any(t.display == display and t.attempt.status == mf.COMPLETE for t in m.training)


def _result_line(entry: RunEntry, result: RunResult) -> str:
    att = entry.attempts[-1]
    ss = f"{result.rmse_ss_deg:.3f}" if math.isfinite(result.rmse_ss_deg) else "-"
    rmse = f"{result.rmse_deg:.3f}" if math.isfinite(result.rmse_deg) else "-"
    presses = ", ".join(f"{t:.2f}" for t in result.presses[:3])
    presses = f"at t = {presses} s" if presses else "none"
    if len(result.presses) > 3:
        presses += f" (+{len(result.presses) - 3})"
    faults = "; ".join(f"t={t:.3f} s {k}: {d}" for t, k, d in result.faults[:2]) or "none"
    if len(result.faults) > 2:
        faults += f" (+{len(result.faults) - 2} more)"
    return (
        f"run {entry.index} {entry.display} {entry.case} r{entry.realization}: {att.status}, "
        f"RMSE {rmse} deg (steady state {ss}), presses {presses}, faults: {faults}"
    )


def run_session(
    folder: Path,
    m: Manifest,
    exp: ExperimentConfig,
    lab: LabConfig,
    opts: RunOptions,
    decide: Decide,
    presenters: Callable[[str], AbstractContextManager[Any]],
    displays: Sequence[str] | None = None,
    max_runs: int | None = None,
    echo: Callable[[str], None] = print,
    clock: Callable[[], float] = time.monotonic,
) -> SessionOutcome:
    """Do the session's pending runs, display by display, asking ``decide`` between runs.

    Parameters
    ----------
    folder, m : the session folder and its manifest (from :func:`open_session`)
    exp, lab : configuration
    opts : RunOptions
        How each run is executed; the waiting is done here, so ``opts.auto`` should be True.
    decide : Decide
        Asked before every run (and at the end of a display's table) for one of
        :data:`WORDS`: ``start`` the next run, ``repeat`` the last one (its record stays,
        marked repeated), ``skip`` the next one, ``quit``.
    presenters : callable
        ``presenters(display)`` is a context manager giving the display's Presenter or None.
    displays : sequence of str, optional
        Which displays, in which order (default: the manifest's counterbalanced order).
    max_runs : int, optional
        Stop after this many runs in this call (state ``limit``).
    echo : callable
        Where progress lines go.

    Returns
    -------
    SessionOutcome
    """
    order = list(displays) if displays else list(m.display_order)
    t0 = clock()
    out = SessionOutcome("finished")
    busy_s = 0.0

    def say(line: str) -> None:
        out.lines.append(line)
        echo(line)

    total = len(m.runs)

    def progress(display: str, entry: RunEntry | None, n_display: int) -> SessionProgress:
        return SessionProgress(
            display=display,
            k_display=entry.index if entry is not None else n_display,
            n_display=n_display,
            k_overall=entry.order if entry is not None else 0,
            n_overall=total,
            done_overall=sum(1 for r in m.runs if r.done),
            busy_s=busy_s,
            runs_timed=out.attempts,
            pending=sum(1 for d in order for r in m.runs if r.display == d and not r.done),
        )

    for display in order:
        entries = [r for r in m.runs if r.display == display]
        if all(r.done for r in entries):
            continue
        if not _trained(m, display):
            say(f"warning: no training on the {display} display in this session")
        tried = [r for r in entries if r.attempts]
        last: RunEntry | None = max(tried, key=lambda r: r.order) if tried else None
        note = ""
        result_line = ""
        trend_line = ""
        failures = 0
        with presenters(display) as presenter:
            while True:
                nxt = next((r for r in entries if not r.done), None)
                if nxt is None and last is None:
                    break
                if max_runs is not None and out.attempts >= max_runs:
                    out.state = "limit"
                    break
                invalid = tuple(r for r in entries if r.status == mf.INVALID) if nxt is None else ()
                prompt = Prompt(
                    nxt, last, len(entries), note, invalid_runs=invalid,
                    progress=progress(display, nxt, len(entries)), last_result=result_line,
                    trend=trend_line,
                )  # fmt: skip
                word = decide(prompt, presenter)
                if word == "quit":
                    out.state = "quit"
                    break
                if word == "skip":
                    if nxt is None:
                        break
                    nxt.skipped = True
                    nxt.refresh()
                    m.note(f"run {nxt.order} ({display} {nxt.index}) skipped")
                    mf.write_manifest(folder, m)
                    say(
                        f"run {nxt.index} of {len(entries)} {display} {nxt.case} r{nxt.realization}: skipped"
                    )
                    note = ""
                    continue
                if word == "repeat" and invalid:
                    # the end of the block: every invalid run is done again, in table order
                    for r in invalid:
                        r.attempts[-1].status = mf.REPEATED
                        r.refresh()
                    m.note(
                        f"{display}: invalid runs {', '.join(str(r.index) for r in invalid)} "
                        "repeated at the end of the block"
                    )
                    mf.write_manifest(folder, m)
                    note = ""
                    continue
                if word == "repeat" and last is not None:
                    target = last
                    prev = target.attempts[-1] if target.attempts else None
                    if prev is not None and prev.status in (mf.COMPLETE, mf.INVALID):
                        prev.status = mf.REPEATED
                        target.refresh()
                elif word in ("start", "repeat"):
                    if nxt is None:
                        break
                    target = nxt
                else:
                    continue
                result = _do_run(folder, m, target, exp, lab, opts, presenter)
                if result is None:
                    note = "run not started"
                    continue
                out.attempts += 1
                busy_s += result.wall_s
                last = target
                status = target.attempts[-1].status
                elapsed = clock() - t0
                now = progress(display, target, len(entries))
                trend = _trend(entries, target.case)
                info = ProgressInfo(
                    k=target.index,
                    n=len(entries),
                    display=display,
                    case=target.case,
                    realization=target.realization,
                    status=status,
                    rmse_deg=result.rmse_deg,
                    trend_deg_per_run=trend,
                    elapsed_s=elapsed,
                    remaining_s=now.eta_s,
                    fault_kinds=tuple(f[1] for f in result.faults),
                    attempt=len(target.attempts),
                    overall_k=target.order,
                    overall_n=total,
                )
                say(format_progress(info))
                result_line = _result_line(target, result)
                trend_line = (
                    f"steady-state RMSE trend of {target.case}: {trend:+.3f} deg/run"
                    if math.isfinite(trend)
                    else f"steady-state RMSE trend of {target.case}: - (fewer than 2 runs)"
                )
                note = (
                    ""
                    if status == mf.COMPLETE
                    else f"last run {status}: {target.attempts[-1].note}"
                )
                if _SESSION_STOPS.intersection(result.stops):
                    out.state = "stopped"
                    break
                failures = failures + 1 if status == mf.INCOMPLETE else 0
                if failures >= _MAX_AUTO_FAILURES and getattr(decide, "unattended", False):
                    raise UserError(
                        f"run {target.index} ({display} {target.case}) ended incomplete "
                        f"{failures} times in a row ({target.attempts[-1].note}); stopping"
                    )
        if out.state != "finished":
            break
    out.elapsed_s = clock() - t0
    return out


# --------------------------------------------------------------------------- training


def run_training(
    folder: Path,
    m: Manifest,
    exp: ExperimentConfig,
    lab: LabConfig,
    opts: RunOptions,
    display: str,
    displays: Sequence[str],
    *,
    runs: int | None,
    max_runs: int,
    until_stable: bool,
    criterion: StableCriterion,
    decide: Decide,
    presenter: Any,
    echo: Callable[[str], None] = print,
) -> tuple[int, Stability]:
    """Training runs on one display, on the training realization, DYN1 and transitions mixed.

    Parameters
    ----------
    folder, m : the session folder and its manifest
    display : str
    displays : sequence of str
        The experiment's displays (the display's position keeps the seeds apart).
    runs : int, optional
        Do exactly this many (unless quit); None with ``until_stable``.
    max_runs : int
        Upper bound with ``until_stable``.
    until_stable : bool
        Stop as soon as ``criterion`` holds on this display's training so far.
    criterion : StableCriterion
    decide : Decide
        Asked before each run (``start`` / ``repeat``: another run; ``skip`` / ``quit``: stop).

    Returns
    -------
    int, Stability
        Runs done in this call, and the criterion after the last one.
    """
    code = list(displays).index(display)
    transition_Gs = tuple(exp.G_values)
    real = exp.forcing.training_realization
    done = 0
    limit = runs if runs is not None else max_runs

    def scores() -> list[float]:
        return [
            t.attempt.rmse_ss_deg if t.attempt.rmse_ss_deg is not None else math.nan
            for t in m.training
            if t.display == display and t.attempt.status == mf.COMPLETE
        ]

    stability = assess(scores(), criterion)
    while done < limit:
        if until_stable and stability.stable:
            break
        number = 1 + sum(1 for t in m.training if t.display == display)
        draw = training_draw(
            number, transition_Gs, exp.run_in_choices_s, m.seed, m.participant, code
        )
        plan = RunPlan(
            display=display,
            G=draw.G,
            realization=real,
            run_in_s=draw.run_in_s,
            participant=str(m.participant),
            seed=draw.seed,
            run_index=0,
            session=m.session_id,
            training=True,
        )
        word = decide(
            Prompt(None, None, 0, f"training run {number} on {display}: {plan.case}", True),
            presenter,
        )
        if word in ("quit", "skip"):
            break
        att = _new_attempt(
            folder, training_stem(display, number, plan.case, real), draw.run_in_s, draw.seed
        )
        entry = TrainingEntry(number, display, plan.case, float(draw.G), real, att)
        m.training.append(entry)
        mf.write_manifest(folder, m)
        extra = {"training_number": number, "table_hash": m.table_hash}
        result = _execute(
            folder, m, att, plan, exp, lab, opts, presenter, extra,
            functools.partial(m.training.remove, entry),
        )  # fmt: skip
        if result is None:
            continue
        mf.write_manifest(folder, m)
        done += 1
        stability = assess(scores(), criterion)
        ss = f"{result.rmse_ss_deg:.3f}" if math.isfinite(result.rmse_ss_deg) else "-"
        echo(
            f"training {number} {display} {plan.case} r{real}: {att.status}, RMSE "
            f"{result.rmse_deg:.3f} deg (steady state {ss}) | {stability.summary(criterion)}"
        )
        if _SESSION_STOPS.intersection(result.stops):
            break
    return done, stability
