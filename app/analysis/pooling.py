"""Which records may be pooled in one analysis: one experiment configuration, and per
participant one session.

Records that differ in the experiment configuration (the ``experiment`` part of the
``config_yaml`` attribute: dynamics, forcing, timing, pilot) measure different things;
two sessions of one participant are two samples of the same person. Pooling either
silently biases every table, so `analyze` refuses it unless told to split.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from app.errors import RecordError
from app.record.hdf5 import RunRecord, read_record

__all__ = [
    "PoolGroup",
    "common_root",
    "config_fingerprint",
    "differing_keys",
    "experiment_text",
    "pool_groups",
    "pooling_problems",
]


#: PyYAML's C loader when libyaml is there (why: the pure-Python one takes ~50 ms a record)
_LOADER: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
#: at most this many differing keys are named in a refusal
_MAX_KEYS_NAMED = 6


def experiment_text(config_yaml: str) -> str:
    """The text of the top-level ``experiment`` block of a configuration (all of it when
    there is none).

    The recorder writes the configuration with one dumper, so two records made with the same
    experiment configuration carry the same text: comparing texts is comparing
    configurations, without parsing every record (the parse is what `pool_groups` saves).
    Different texts are parsed once each and compared as data (`config_fingerprint`).
    """
    lines = config_yaml.splitlines()
    for i, line in enumerate(lines):
        if line.startswith("experiment:"):
            end = i + 1
            while end < len(lines) and (
                not lines[end].strip() or lines[end][0] in " \t#" or lines[end].startswith("- ")
            ):
                end += 1
            return "\n".join(lines[i:end])
    return config_yaml


def _experiment(config_yaml: str) -> Any:
    """The parsed ``experiment`` section (the whole document when it has none)."""
    try:
        data = yaml.load(config_yaml, Loader=_LOADER) if config_yaml else {}
    except yaml.YAMLError:
        data = {"unparsed": config_yaml}
    return data.get("experiment", data) if isinstance(data, dict) else data


def config_fingerprint(config_yaml: str) -> str:
    """A short hash of the ``experiment`` section of a record's configuration, as data (key
    order and formatting do not count)."""
    text = yaml.safe_dump(_experiment(config_yaml), sort_keys=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:10]


def _flatten(value: Any, prefix: str = "") -> dict[str, Any]:
    """Dotted key -> leaf value of nested mappings (lists are leaves)."""
    if isinstance(value, dict) and value:
        out: dict[str, Any] = {}
        for k, v in value.items():
            out.update(_flatten(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix or "(whole)": value}


def differing_keys(configs: Sequence[str]) -> list[str]:
    """The dotted keys of the ``experiment`` section whose values differ between
    configuration texts (missing in some counts as differing), sorted."""
    flat = [_flatten(_experiment(c)) for c in configs]
    keys = sorted({k for f in flat for k in f})
    return [k for k in keys if len({repr(f.get(k, _MISSING)) for f in flat}) > 1]


#: a key one configuration lacks
_MISSING = object()


def _short(value: Any) -> str:
    text = "(missing)" if value is _MISSING else repr(value)
    return text if len(text) <= 24 else text[:21] + "..."


def _describe_difference(configs: Sequence[str]) -> str:
    """``M_s (35.0 / 30.0), pilot.G_pilot (...)``: the differing keys with their values."""
    keys = differing_keys(configs)
    flat = [_flatten(_experiment(c)) for c in configs]
    named = [
        f"{k} ({' / '.join(_short(f.get(k, _MISSING)) for f in flat)})"
        for k in keys[:_MAX_KEYS_NAMED]
    ]
    more = len(keys) - len(named)
    return ", ".join(named) + (f" and {more} more" if more > 0 else "")


@dataclass
class PoolGroup:
    """Records that can be analysed together."""

    label: str
    fingerprint: str
    session_rank: int
    records: list[Path] = field(default_factory=list)


def _attrs(record: Path | RunRecord) -> tuple[Path, dict[str, Any]]:
    if isinstance(record, RunRecord):
        return record.path, record.attrs
    return record, read_record(record, datasets=()).attrs


def pool_groups(records: Sequence[Path | RunRecord]) -> tuple[list[PoolGroup], list[str]]:
    """Split records into poolable groups; the problems found (empty: one group).

    A group is one experiment configuration and, for every participant, their first,
    second ... session (by the session's first start time); records outside a session
    (``session`` empty) count as one session of their own. Records already read
    (`RunRecord`) are not read again.
    """
    info = []
    by_text: dict[str, str] = {}  # experiment text -> fingerprint (one parse per text)
    by_config: dict[str, str] = {}  # whole configuration text -> fingerprint
    config_of: dict[str, str] = {}  # fingerprint -> one configuration text with it
    for item in records:
        try:
            p, a = _attrs(item)
        except RecordError:
            continue  # not a record: the analysis skips it (or refuses it with --strict)
        config = str(a.get("config_yaml", ""))
        # why: a session's records mostly carry one text; hashing it is cheaper than
        # cutting the experiment block out of it again for every record
        fp = by_config.get(config)
        if fp is None:
            text = experiment_text(config)
            fp = by_text.get(text)
            if fp is None:
                fp = by_text[text] = config_fingerprint(config)
                config_of.setdefault(fp, config)
            by_config[config] = fp
        info.append(
            (
                p,
                fp,
                str(a.get("participant", "")),
                str(a.get("session", "")),
                str(a.get("start_time_utc", "")),
            )
        )
    starts: dict[tuple[str, str], str] = {}
    for _p, _fp, who, sess, start in info:
        key = (who, sess)
        starts[key] = min(starts.get(key, start), start)
    rank: dict[tuple[str, str], int] = {}
    for who in {k[0] for k in starts}:
        mine = sorted((s, k) for k, s in starts.items() if k[0] == who)
        for i, (_s, k) in enumerate(mine, start=1):
            rank[k] = i
    prints = sorted({fp for _p, fp, *_ in info})
    groups: dict[tuple[str, int], PoolGroup] = {}
    for p, fp, who, sess, _start in info:
        r = rank[(who, sess)]
        gkey = (fp, r)
        if gkey not in groups:
            label = f"config-{fp}" if len(prints) > 1 else ""
            if max(rank.values()) > 1:
                label = f"{label}_session{r}" if label else f"session{r}"
            groups[gkey] = PoolGroup(label or "all", fp, r)
        groups[gkey].records.append(p)
    problems: list[str] = []
    if len(prints) > 1:
        counts = {fp: sum(1 for x in info if x[1] == fp) for fp in prints}
        example = {fp: next(x[0] for x in info if x[1] == fp) for fp in prints}
        problems.append(
            f"the records differ in experiment configuration ({len(prints)} configurations, "
            f"differing in {_describe_difference([config_of[fp] for fp in prints])}: "
            + "; ".join(f"{counts[fp]} records like {example[fp]}" for fp in prints)
            + ")"
        )
    for who in sorted({k[0] for k in starts}):
        sessions = sorted(k[1] for k in starts if k[0] == who)
        if len(sessions) > 1:
            names = ", ".join(s or "(no session)" for s in sessions)
            problems.append(f"participant {who or '(none)'} has records of {len(sessions)} "
                            f"sessions ({names})")  # fmt: skip
    return sorted(groups.values(), key=lambda g: (g.fingerprint, g.session_rank)), problems


def pooling_problems(records: Sequence[Path | RunRecord]) -> list[str]:
    """What makes the records unfit to pool (empty: fine)."""
    return pool_groups(records)[1]


def common_root(paths: Sequence[str | os.PathLike[str]]) -> Path | None:
    """The folder that record paths in the tables are relative to: the common folder of the
    directories given (None when only files were given)."""
    dirs = [Path(p).resolve() for p in paths if Path(p).is_dir()]
    if not dirs:
        return None
    return Path(os.path.commonpath([str(d) for d in dirs]))
