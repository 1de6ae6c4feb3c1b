"""Run tables: which condition each participant does in which run (SPEC section 2.6).

A run-table folder holds ``experiment.yaml`` (the cases of Table 7 and the timing),
``participants.csv`` (each participant's first display) and one ``<display>.csv`` per display
with the columns ``participant,run,G,realization``, one row per run. The format is described
in ``runtables/patel2024/README.md``. Everything here is read once, validated, and returned
as frozen values; every mistake becomes a :class:`~app.errors.ConfigError` that names the
file, the line and what was expected.
"""

from __future__ import annotations

import csv
import hashlib
import io
import math
from collections import Counter, defaultdict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from app.config.loader import read_yaml_mapping
from app.errors import ConfigError
from app.seed_tables import format_G
from app.seed_tables import seed_case_name as case_name

__all__ = [
    "DEFINITION_FILE",
    "FORMAT",
    "PARTICIPANTS_FILE",
    "PARTICIPANT_COLUMNS",
    "RUN_COLUMNS",
    "CaseSpec",
    "Experiment",
    "ExperimentDefinition",
    "ParticipantPlan",
    "RunSpec",
    "balance_problems",
    "case_name",
    "default_experiment_dir",
    "file_hashes",
    "format_G",
    "load_definition",
    "load_experiment",
    "longest_transition_run",
    "plan_for",
    "table_hash",
]

FORMAT = "trackexp-experiment/1"
DEFINITION_FILE = "experiment.yaml"
PARTICIPANTS_FILE = "participants.csv"
RUN_COLUMNS: tuple[str, ...] = ("participant", "run", "G", "realization")
PARTICIPANT_COLUMNS: tuple[str, ...] = ("participant", "first_display")


_CASE_KEYS = (
    "display",
    "case",
    "condition",
    "K_c1",
    "w_b1",
    "K_c2",
    "w_b2",
    "G",
    "T_tr_s",
    "M_s",
    "repetitions",
)
_TOP_KEYS = (
    "format",
    "name",
    "source",
    "displays",
    "first_display",
    "realizations",
    "timing",
    "cases",
)


@dataclass(frozen=True)
class CaseSpec:
    """One case of Table 7 on one display.

    ``G == 0`` is DYN1 (no transition); then ``K_c2``, ``w_b2`` and ``M_s`` are ``None``.
    ``repetitions`` is how often each measurement realization appears per participant.
    """

    display: str
    case: str
    condition: str
    K_c1: float
    w_b1: float
    K_c2: float | None
    w_b2: float | None
    G: float
    M_s: float | None
    T_tr_s: float | None
    repetitions: int

    @property
    def transition(self) -> bool:
        """Whether the dynamics change during the run (DYN12)."""
        return self.G > 0


@dataclass(frozen=True)
class ExperimentDefinition:
    """The content of ``experiment.yaml``."""

    name: str
    source: str
    displays: tuple[str, ...]
    first_display_odd: str
    first_display_even: str
    measurement_realizations: tuple[int, ...]
    training_realization: int
    run_in_choices_s: tuple[float, ...]
    measurement_s: float
    cases: tuple[CaseSpec, ...]

    def cases_for(self, display: str) -> tuple[CaseSpec, ...]:
        """The cases of ``display``, in the file's order."""
        return tuple(c for c in self.cases if c.display == display)

    def case_for(self, display: str, G: float) -> CaseSpec | None:
        """The case of ``display`` with transition rate ``G``, or ``None``."""
        for c in self.cases_for(display):
            if _same_G(c.G, G):
                return c
        return None

    def runs_per_display(self, display: str) -> int:
        """Number of runs a balanced table has per participant on ``display``."""
        n_real = len(self.measurement_realizations)
        return sum(c.repetitions * n_real for c in self.cases_for(display))

    def default_display_order(self, participant: int) -> tuple[str, ...]:
        """Display order by parity (Appendix H: odd participants start with pursuit)."""
        first = self.first_display_odd if participant % 2 else self.first_display_even
        return _order_from(first, self.displays)


@dataclass(frozen=True)
class RunSpec:
    """One measurement run of a participant's table.

    ``index`` is 1-based within the display's table.
    """

    index: int
    display: str
    case: str
    G: float
    realization: int

    @property
    def transition(self) -> bool:
        """Whether the dynamics change during the run (DYN12)."""
        return self.G > 0


@dataclass(frozen=True)
class ParticipantPlan:
    """One participant's measurement runs: per display, in run order."""

    participant: int
    display_order: tuple[str, ...]
    runs: dict[str, tuple[RunSpec, ...]]

    def in_order(self) -> tuple[RunSpec, ...]:
        """All runs of the session: the first display's table, then the second's."""
        return tuple(r for d in self.display_order for r in self.runs[d])


@dataclass(frozen=True)
class Experiment:
    """A validated run-table folder.

    ``file_hashes`` maps each file name that defines the experiment to the sha256 of its
    content; ``hash`` is :func:`table_hash` of the folder (what a session records).
    """

    directory: Path
    definition: ExperimentDefinition
    plans: tuple[ParticipantPlan, ...]
    file_hashes: dict[str, str]
    hash: str

    @property
    def name(self) -> str:
        """The experiment's name from ``experiment.yaml``."""
        return self.definition.name

    @property
    def participants(self) -> tuple[int, ...]:
        """Participant numbers, ascending."""
        return tuple(p.participant for p in self.plans)


def default_experiment_dir() -> Path:
    """The shipped seed experiment, ``runtables/patel2024`` beside the ``app`` package."""
    return Path(__file__).resolve().parents[2] / "runtables" / "patel2024"


def longest_transition_run(runs: Sequence[RunSpec]) -> int:
    """Length of the longest streak of consecutive transition runs."""
    best = current = 0
    for r in runs:
        current = current + 1 if r.transition else 0
        best = max(best, current)
    return best


# --------------------------------------------------------------------------- definition


def load_definition(directory: str | Path) -> ExperimentDefinition:
    """Read and validate ``experiment.yaml`` of a run-table folder.

    Raises
    ------
    ConfigError
        Naming the file, the key and what was expected.
    """
    path = Path(directory) / DEFINITION_FILE
    src = str(path)
    data = _read_yaml(path)
    _no_unknown(src, "", data, _TOP_KEYS)
    fmt = _require(src, data, "format")
    if fmt != FORMAT:
        raise ConfigError(src, "format", f"expected {FORMAT!r}, got {fmt!r}")
    name = _string(src, "name", _require(src, data, "name"))
    source = _string(src, "source", data.get("source", ""), allow_empty=True)

    displays_raw = _require(src, data, "displays")
    if not isinstance(displays_raw, list) or not displays_raw:
        raise ConfigError(src, "displays", "expected a non-empty list of display names")
    displays = tuple(_display_name(src, f"displays[{i}]", d) for i, d in enumerate(displays_raw))
    if len(set(displays)) != len(displays):
        raise ConfigError(src, "displays", f"expected distinct names, got {list(displays)}")

    first = _mapping(src, "first_display", _require(src, data, "first_display"))
    _no_unknown(src, "first_display", first, ("odd", "even"))
    firsts = {}
    for parity in ("odd", "even"):
        value = _require(src, first, parity, "first_display")
        if value not in displays:
            raise ConfigError(
                src, f"first_display.{parity}", f"expected one of {list(displays)}, got {value!r}"
            )
        firsts[parity] = value

    real = _mapping(src, "realizations", _require(src, data, "realizations"))
    _no_unknown(src, "realizations", real, ("measurement", "training"))
    measurement_raw = _require(src, real, "measurement", "realizations")
    if not isinstance(measurement_raw, list) or not measurement_raw:
        raise ConfigError(src, "realizations.measurement", "expected a non-empty list of integers")
    measurement = tuple(
        _positive_int(src, f"realizations.measurement[{i}]", r)
        for i, r in enumerate(measurement_raw)
    )
    if len(set(measurement)) != len(measurement):
        raise ConfigError(src, "realizations.measurement", "expected distinct realizations")
    training = _positive_int(
        src, "realizations.training", _require(src, real, "training", "realizations")
    )
    if training in measurement:
        raise ConfigError(
            src, "realizations.training", "expected a realization not used for measurement"
        )

    timing = _mapping(src, "timing", _require(src, data, "timing"))
    _no_unknown(src, "timing", timing, ("run_in_choices_s", "measurement_s"))
    run_in_raw = _require(src, timing, "run_in_choices_s", "timing")
    if not isinstance(run_in_raw, list) or not run_in_raw:
        raise ConfigError(src, "timing.run_in_choices_s", "expected a non-empty list of seconds")
    run_in = tuple(
        _number(src, f"timing.run_in_choices_s[{i}]", v, minimum=0.0)
        for i, v in enumerate(run_in_raw)
    )
    measurement_s = _number(
        src, "timing.measurement_s", _require(src, timing, "measurement_s", "timing"), positive=True
    )

    cases_raw = _require(src, data, "cases")
    if not isinstance(cases_raw, list) or not cases_raw:
        raise ConfigError(src, "cases", "expected a non-empty list of cases")
    cases = tuple(
        _case(src, f"cases[{i}]", c, displays, measurement_s) for i, c in enumerate(cases_raw)
    )
    names = Counter(c.case for c in cases)
    for c in cases:
        if names[c.case] > 1:
            raise ConfigError(src, "cases", f"case name {c.case!r} appears {names[c.case]} times")
    for d in displays:
        on_display = [c for c in cases if c.display == d]
        if not on_display:
            raise ConfigError(src, "cases", f"expected at least one case on display {d!r}")
        Gs = [c.G for c in on_display]
        for i, g in enumerate(Gs):
            if any(_same_G(g, h) for h in Gs[:i]):
                raise ConfigError(
                    src, "cases", f"display {d!r} has two cases with G = {format_G(g)}"
                )
    return ExperimentDefinition(
        name=name,
        source=source,
        displays=displays,
        first_display_odd=firsts["odd"],
        first_display_even=firsts["even"],
        measurement_realizations=measurement,
        training_realization=training,
        run_in_choices_s=run_in,
        measurement_s=measurement_s,
        cases=cases,
    )


def _case(
    src: str, key: str, raw: Any, displays: tuple[str, ...], measurement_s: float
) -> CaseSpec:
    item = _mapping(src, key, raw)
    _no_unknown(src, key, item, _CASE_KEYS)
    for k in _CASE_KEYS:
        _require(src, item, k, key)
    display = item["display"]
    if display not in displays:
        raise ConfigError(
            src, f"{key}.display", f"expected one of {list(displays)}, got {display!r}"
        )
    name = _string(src, f"{key}.case", item["case"])
    condition = item["condition"]
    if condition not in ("DYN1", "DYN12"):
        raise ConfigError(src, f"{key}.condition", f"expected DYN1 or DYN12, got {condition!r}")
    G = _number(src, f"{key}.G", item["G"], minimum=0.0)
    if (condition == "DYN1") != (G == 0):
        raise ConfigError(src, f"{key}.G", "expected G = 0 for DYN1 and G > 0 for DYN12")
    K_c1 = _number(src, f"{key}.K_c1", item["K_c1"], positive=True)
    w_b1 = _number(src, f"{key}.w_b1", item["w_b1"], minimum=0.0)
    optional: dict[str, float | None] = {}
    for k in ("K_c2", "w_b2", "M_s", "T_tr_s"):
        value = item[k]
        if condition == "DYN1":
            if value is not None:
                raise ConfigError(src, f"{key}.{k}", "expected null for a DYN1 case")
            optional[k] = None
        elif k == "T_tr_s" and value is None:
            optional[k] = None
        else:
            optional[k] = _number(src, f"{key}.{k}", value, minimum=0.0, positive=k == "K_c2")
    M = optional["M_s"]
    if M is not None and not 0 < M < measurement_s:
        raise ConfigError(
            src, f"{key}.M_s", f"expected inside the measurement window (0, {measurement_s:g}) s"
        )
    repetitions = _positive_int(src, f"{key}.repetitions", item["repetitions"])
    return CaseSpec(
        display=display,
        case=name,
        condition=condition,
        K_c1=K_c1,
        w_b1=w_b1,
        K_c2=optional["K_c2"],
        w_b2=optional["w_b2"],
        G=G,
        M_s=M,
        T_tr_s=optional["T_tr_s"],
        repetitions=repetitions,
    )


# --------------------------------------------------------------------------- tables


def load_experiment(directory: str | Path, *, require_balance: bool = True) -> Experiment:
    """Read and validate a run-table folder.

    Parameters
    ----------
    directory : path-like
        Folder with ``experiment.yaml``, ``participants.csv`` and one ``<display>.csv`` per
        display.
    require_balance : bool
        Refuse a table in which a participant does not do each case x realization exactly
        ``repetitions`` times on a display (default). ``False`` accepts any order of known
        conditions, e.g. a shortened pilot study.

    Raises
    ------
    ConfigError
        Naming the file, the line (or participant) and what was expected.
    """
    folder = Path(directory)
    if not folder.is_dir():
        raise ConfigError(str(folder), "", "no such run-table folder")
    definition = load_definition(folder)
    orders = _read_participants(folder / PARTICIPANTS_FILE, definition)
    per_display: dict[str, dict[int, tuple[RunSpec, ...]]] = {}
    for display in definition.displays:
        path = folder / f"{display}.csv"
        runs = _read_runs(path, display, definition, tuple(orders))
        if require_balance:
            for participant, specs in runs.items():
                problems = balance_problems(definition, display, specs)
                if problems:
                    more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
                    raise ConfigError(
                        str(path),
                        f"participant {participant}",
                        f"unbalanced: {problems[0]}{more}",
                    )
        per_display[display] = runs
    plans = tuple(
        ParticipantPlan(
            participant=p,
            display_order=orders[p],
            runs={d: per_display[d][p] for d in definition.displays},
        )
        for p in sorted(orders)
    )
    hashes = file_hashes(folder, definition)
    return Experiment(
        directory=folder,
        definition=definition,
        plans=plans,
        file_hashes=hashes,
        hash=_combine(hashes),
    )


def plan_for(experiment: Experiment, participant: int) -> ParticipantPlan:
    """The run plan of one participant.

    Raises
    ------
    ConfigError
        If the participant is not in the table.
    """
    for plan in experiment.plans:
        if plan.participant == participant:
            return plan
    have = experiment.participants
    span = f"{have[0]}..{have[-1]}" if have else "none"
    raise ConfigError(
        str(experiment.directory / PARTICIPANTS_FILE),
        f"participant {participant}",
        f"not in this run table (participants: {span})",
    )


def balance_problems(
    definition: ExperimentDefinition, display: str, runs: Sequence[RunSpec]
) -> list[str]:
    """What keeps one participant's table of ``display`` from being balanced.

    Balanced: each case x measurement realization appears exactly ``repetitions`` times
    (so 20 DYN1 runs with each realization four times and each G x realization once in the
    seed's experiment). Returns an empty list for a balanced table.
    """
    counts = Counter((r.case, r.realization) for r in runs)
    where: dict[tuple[str, int], list[int]] = defaultdict(list)
    for r in runs:
        where[(r.case, r.realization)].append(r.index)
    problems = []
    for c in definition.cases_for(display):
        for z in definition.measurement_realizations:
            n = counts.get((c.case, z), 0)
            if n != c.repetitions:
                at = where.get((c.case, z))
                runs_text = f" (runs {', '.join(map(str, at))})" if at else ""
                problems.append(
                    f"{c.case} (G {format_G(c.G)}) realization {z} appears {n} "
                    f"time{'s' if n != 1 else ''}{runs_text}; expected {c.repetitions}"
                )
    return problems


def file_hashes(
    directory: str | Path, definition: ExperimentDefinition | None = None
) -> dict[str, str]:
    """sha256 (hex) of each file that defines the experiment, by file name.

    The files are ``experiment.yaml``, ``participants.csv`` and ``<display>.csv`` for each
    display. Line endings are normalised to LF first, so that a checkout with CRLF endings
    hashes the same.
    """
    folder = Path(directory)
    if definition is None:
        definition = load_definition(folder)
    names = [DEFINITION_FILE, PARTICIPANTS_FILE, *(f"{d}.csv" for d in definition.displays)]
    out = {}
    for name in sorted(names):
        try:
            content = (folder / name).read_bytes()
        except OSError as exc:
            raise ConfigError(str(folder / name), "", f"cannot be read ({exc.strerror})") from None
        out[name] = hashlib.sha256(content.replace(b"\r\n", b"\n")).hexdigest()
    return out


def table_hash(directory: str | Path) -> str:
    """One sha256 (hex) over a run-table folder's files (see :func:`file_hashes`).

    It is the sha256 of the text ``"<file hash>  <file name>\\n"`` per file in name order
    (the output of ``sha256sum`` on LF-normalised files).
    """
    return _combine(file_hashes(directory))


def _combine(hashes: Mapping[str, str]) -> str:
    text = "".join(f"{h}  {name}\n" for name, h in sorted(hashes.items()))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _read_participants(path: Path, definition: ExperimentDefinition) -> dict[int, tuple[str, ...]]:
    src = str(path)
    orders: dict[int, tuple[str, ...]] = {}
    first_line: dict[int, int] = {}
    for line, row in _csv_rows(path, PARTICIPANT_COLUMNS):
        participant = _cell_int(src, line, "participant", row[0], minimum=1)
        first = row[1]
        if first not in definition.displays:
            raise ConfigError(
                src,
                f"line {line}",
                f"first_display {first!r}: expected one of {', '.join(definition.displays)}",
            )
        if participant in orders:
            raise ConfigError(
                src,
                f"line {line}",
                f"participant {participant} already listed on line {first_line[participant]}",
            )
        orders[participant] = _order_from(first, definition.displays)
        first_line[participant] = line
    if not orders:
        raise ConfigError(src, "", "expected at least one participant")
    return orders


def _read_runs(
    path: Path, display: str, definition: ExperimentDefinition, participants: tuple[int, ...]
) -> dict[int, tuple[RunSpec, ...]]:
    src = str(path)
    known = set(participants)
    Gs = ", ".join(format_G(c.G) for c in definition.cases_for(display))
    realizations = ", ".join(map(str, definition.measurement_realizations))
    seen: dict[tuple[int, int], int] = {}
    runs: dict[int, list[RunSpec]] = defaultdict(list)
    for line, row in _csv_rows(path, RUN_COLUMNS):
        participant = _cell_int(src, line, "participant", row[0], minimum=1)
        if participant not in known:
            raise ConfigError(
                src, f"line {line}", f"participant {participant} is not in {PARTICIPANTS_FILE}"
            )
        index = _cell_int(src, line, "run", row[1], minimum=1)
        try:
            G = float(row[2])
        except ValueError:
            G = math.nan
        case = definition.case_for(display, G) if math.isfinite(G) else None
        if case is None:
            raise ConfigError(
                src,
                f"line {line}",
                f"G {row[2]!r} is not a case of display {display} in {DEFINITION_FILE}; "
                f"expected one of {Gs}",
            )
        realization = _cell_int(src, line, "realization", row[3], minimum=1)
        if realization not in definition.measurement_realizations:
            extra = (
                " (it is the training realization)"
                if realization == definition.training_realization
                else ""
            )
            raise ConfigError(
                src,
                f"line {line}",
                f"realization {realization}{extra}: expected a measurement realization, "
                f"one of {realizations}",
            )
        key = (participant, index)
        if key in seen:
            raise ConfigError(
                src,
                f"line {line}",
                f"participant {participant} run {index} already given on line {seen[key]}",
            )
        seen[key] = line
        runs[participant].append(
            RunSpec(index=index, display=display, case=case.case, G=case.G, realization=realization)
        )
    out: dict[int, tuple[RunSpec, ...]] = {}
    for participant in participants:
        specs = sorted(runs.get(participant, ()), key=lambda r: r.index)
        if not specs:
            raise ConfigError(
                src,
                f"participant {participant}",
                f"has no runs; every participant of {PARTICIPANTS_FILE} needs a table",
            )
        indices = [r.index for r in specs]
        if indices != list(range(1, len(specs) + 1)):
            missing = sorted(set(range(1, max(indices) + 1)) - set(indices))
            raise ConfigError(
                src,
                f"participant {participant}",
                f"runs must be numbered 1..{len(specs)} without gaps; missing run "
                f"{', '.join(map(str, missing))}",
            )
        out[participant] = tuple(specs)
    return out


def _csv_rows(path: Path, columns: tuple[str, ...]) -> Iterable[tuple[int, list[str]]]:
    src = str(path)
    try:
        # utf-8-sig: a table saved from a spreadsheet may start with a byte-order mark
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise ConfigError(
            src, "", f"no such file; expected a CSV with columns {','.join(columns)}"
        ) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(src, "", f"cannot be read ({exc})") from None
    reader = csv.reader(io.StringIO(text))
    header: list[str] | None = None
    for row in reader:
        cells = [c.strip() for c in row]
        if not any(cells):
            continue
        if header is None:
            header = cells
            if tuple(header) != columns:
                raise ConfigError(
                    src,
                    f"line {reader.line_num}",
                    f"header {','.join(header)!r}: expected the columns {','.join(columns)}",
                )
            continue
        if len(cells) != len(columns):
            raise ConfigError(
                src,
                f"line {reader.line_num}",
                f"{len(cells)} fields: expected {len(columns)} ({','.join(columns)})",
            )
        yield reader.line_num, cells
    if header is None:
        raise ConfigError(src, "", f"empty; expected a CSV with columns {','.join(columns)}")


# --------------------------------------------------------------------------- small helpers


def _same_G(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)


def _order_from(first: str, displays: tuple[str, ...]) -> tuple[str, ...]:
    return (first, *(d for d in displays if d != first))


def _read_yaml(path: Path) -> dict[str, Any]:
    return read_yaml_mapping(path, "the experiment definition")


def _require(src: str, data: Mapping[str, Any], key: str, parent: str = "") -> Any:
    if key not in data:
        raise ConfigError(src, f"{parent}.{key}" if parent else key, "missing")
    return data[key]


def _no_unknown(src: str, parent: str, data: Mapping[str, Any], allowed: tuple[str, ...]) -> None:
    for key in data:
        if key not in allowed:
            where = f"{parent}.{key}" if parent else str(key)
            raise ConfigError(src, where, f"unknown key; expected one of {', '.join(allowed)}")


def _mapping(src: str, key: str, value: Any) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ConfigError(src, key, f"expected a mapping, got {type(value).__name__}")
    return value


def _string(src: str, key: str, value: Any, *, allow_empty: bool = False) -> str:
    if not isinstance(value, str) or (not allow_empty and not value.strip()):
        raise ConfigError(src, key, f"expected a non-empty string, got {value!r}")
    return value


def _display_name(src: str, key: str, value: Any) -> str:
    # the name becomes a file name (<display>.csv), so keep it to plain characters
    if not isinstance(value, str) or not value or not all(c.isalnum() or c in "_-" for c in value):
        raise ConfigError(
            src, key, f"expected a name of letters, digits, '_' or '-', got {value!r}"
        )
    return value


def _number(
    src: str, key: str, value: Any, *, minimum: float | None = None, positive: bool = False
) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(src, key, f"expected a number, got {value!r}")
    if positive and value <= 0:
        raise ConfigError(src, key, f"expected a number > 0, got {value!r}")
    if minimum is not None and value < minimum:
        raise ConfigError(src, key, f"expected a number >= {minimum:g}, got {value!r}")
    return float(value)


def _positive_int(src: str, key: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfigError(src, key, f"expected an integer >= 1, got {value!r}")
    return value


def _cell_int(src: str, line: int, column: str, text: str, *, minimum: int) -> int:
    try:
        value = int(text)
    except ValueError:
        value = minimum - 1
    if value < minimum:
        raise ConfigError(
            src, f"line {line}", f"{column} {text!r}: expected an integer >= {minimum}"
        )
    return value
