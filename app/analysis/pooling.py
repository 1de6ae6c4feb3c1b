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
from app.record.hdf5 import read_record

__all__ = ["PoolGroup", "common_root", "config_fingerprint", "pool_groups", "pooling_problems"]


def config_fingerprint(config_yaml: str) -> str:
    """A short hash of the ``experiment`` section of a record's configuration text."""
    try:
        data = yaml.safe_load(config_yaml) if config_yaml else {}
    except yaml.YAMLError:
        data = {"unparsed": config_yaml}
    exp = data.get("experiment", data) if isinstance(data, dict) else data
    text = yaml.safe_dump(exp, sort_keys=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:10]


@dataclass
class PoolGroup:
    """Records that can be analysed together."""

    label: str
    fingerprint: str
    session_rank: int
    records: list[Path] = field(default_factory=list)


def _attrs(path: Path) -> dict[str, Any]:
    return read_record(path, datasets=()).attrs


def pool_groups(records: Sequence[Path]) -> tuple[list[PoolGroup], list[str]]:
    """Split records into poolable groups; the problems found (empty: one group).

    A group is one experiment configuration and, for every participant, their first,
    second ... session (by the session's first start time); records outside a session
    (``session`` empty) count as one session of their own.
    """
    info = []
    for p in records:
        try:
            a = _attrs(p)
        except RecordError:
            continue  # not a record: the analysis skips it (or refuses it with --strict)
        info.append(
            (
                p,
                config_fingerprint(str(a.get("config_yaml", ""))),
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
            f"the records differ in experiment configuration ({len(prints)} configurations: "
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


def pooling_problems(records: Sequence[Path]) -> list[str]:
    """What makes the records unfit to pool (empty: fine)."""
    return pool_groups(records)[1]


def common_root(paths: Sequence[str | os.PathLike[str]]) -> Path | None:
    """The folder that record paths in the tables are relative to: the common folder of the
    directories given (None when only files were given)."""
    dirs = [Path(p).resolve() for p in paths if Path(p).is_dir()]
    if not dirs:
        return None
    return Path(os.path.commonpath([str(d) for d in dirs]))
