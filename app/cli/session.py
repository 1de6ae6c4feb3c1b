"""``trackexp session``: one participant's measurement runs, in the run table's order."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from app.cli.common import add_config_args, add_screen_args, add_stick_args
from app.markers.options import add_lsl_args


def add_session_args(p: argparse.ArgumentParser) -> None:
    """Flags shared by ``session`` and ``train``: experiment, participant, folder, seed."""
    p.add_argument(
        "--experiment",
        type=Path,
        metavar="DIR",
        help="run-table folder (default: the shipped runtables/patel2024)",
    )
    p.add_argument(
        "--participant",
        type=int,
        required=True,
        metavar="N",
        help="participant number of the run tables",
    )
    p.add_argument(
        "--out",
        type=Path,
        required=True,
        metavar="DIR",
        help="sessions folder: the session goes to DIR/P<NN> (or DIR itself if it holds a session.json)",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=None,
        metavar="N",
        help="seed of run-ins and simulated pilot (new session: default 0; resume: must match)",
    )
    p.add_argument("--resume", action="store_true", help="refuse unless the session folder exists")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "session",
        help="a participant's measurement runs in table order (resumes an existing session)",
        description="Run a participant's run tables in order, display by display (counterbalanced "
        "order of the tables), one record per run and a session.json manifest in the session "
        "folder. Between runs: space / Enter start the next run, r repeats the last one, s skips "
        "the next one, q quits (keys on the ready screen; with --screen none or offscreen, a line "
        "on the terminal). The same command on an existing session continues at the first run "
        "without a complete record, after recovering a run interrupted by a crash.",
    )
    add_session_args(p)
    p.add_argument(
        "--displays",
        metavar="D1,D2",
        help="which displays, in which order (default: the participant's counterbalanced order)",
    )
    p.add_argument("--max-runs", type=int, metavar="N", help="stop after N runs (resume later)")
    add_stick_args(p)
    add_screen_args(p)
    add_config_args(p)
    add_lsl_args(p)
    p.set_defaults(func=run)


def load_session_configs(args: argparse.Namespace) -> tuple[Any, Any, Any, list[str]]:
    """The run-table folder and the configuration it defines, plus the user's ``--set`` flags.

    The run-table folder's values (CE parameters, G, M, timing) come first; ``--config`` and
    ``--set`` of the command line still win (why: tests and pilots shorten the runs).
    """
    from app.cli.common import load_configs
    from app.errors import UserError
    from app.session.manifest import manifest_path, read_manifest
    from app.session.runner import experiment_overrides, session_folder
    from app.session.runtable import default_experiment_dir, load_experiment

    if args.participant < 1:
        raise UserError(f"--participant {args.participant}: expected a number >= 1")
    if args.seed is not None and args.seed < 0:
        raise UserError(f"--seed {args.seed}: expected an integer >= 0")
    directory = args.experiment
    if directory is None:
        # resuming without --experiment: the folder the session was started with
        folder = session_folder(args.out, args.participant)
        if manifest_path(folder).is_file():
            directory = Path(read_manifest(folder).experiment_dir)
    experiment = load_experiment(directory or default_experiment_dir())
    if args.participant not in experiment.participants:
        raise UserError(
            f"--participant {args.participant}: {experiment.directory} has tables for "
            f"participants {', '.join(map(str, experiment.participants))}"
        )
    user_sets = list(args.set or [])
    args.set = experiment_overrides(experiment.definition) + user_sets
    exp, lab = load_configs(args)
    args.set = user_sets
    return experiment, exp, lab, user_sets


def choose_decide(args: argparse.Namespace, lab: Any) -> Any:
    """``--auto``: never wait; a window: keys on the ready screen; else the terminal."""
    from app.session.runner import auto_decide, screen_decide, terminal_decide

    if args.auto:
        return auto_decide
    if lab.screen.mode in ("window", "fullscreen"):
        return screen_decide
    return terminal_decide()


def run(args: argparse.Namespace) -> int:
    from functools import partial

    from app.cli.common import open_presenter
    from app.errors import UserError
    from app.markers.options import session_start, sink_from_args
    from app.run.execute import RunOptions
    from app.session.runner import open_session, run_session

    experiment, exp, lab, user_sets = load_session_configs(args)
    displays = None
    if args.displays:
        displays = [d.strip() for d in args.displays.split(",") if d.strip()]
        unknown = [d for d in displays if d not in experiment.definition.displays]
        if unknown or len(set(displays)) != len(displays):
            raise UserError(
                f"--displays {args.displays}: expected distinct names out of "
                f"{', '.join(experiment.definition.displays)}"
            )
    if args.max_runs is not None and args.max_runs < 1:
        raise UserError(f"--max-runs {args.max_runs}: expected >= 1")
    folder, manifest, created = open_session(
        args.out, experiment, args.participant, exp, seed=args.seed, overrides=user_sets,
        require_existing=args.resume,
    )  # fmt: skip
    todo = [r for r in manifest.runs if not r.done]
    print(
        f"{'new session' if created else 'resuming session'} {manifest.session_id} in {folder}: "
        f"participant {manifest.participant}, display order {', '.join(manifest.display_order)}, "
        f"{len(manifest.runs) - len(todo)} of {len(manifest.runs)} runs done"
    )
    if displays and displays != manifest.display_order[: len(displays)]:
        print(
            f"note: display order {', '.join(displays)} is not the participant's counterbalanced order"
        )
    sink = sink_from_args(args, lab.loop.rate_hz)
    session_start(
        sink, session=manifest.session_id, participant=manifest.participant, kind="session"
    )
    opts = RunOptions(stick=lab.stick.source, fast=args.fast, auto=True, markers=sink)
    outcome = run_session(
        folder, manifest, exp, lab, opts, choose_decide(args, lab), partial(open_presenter, lab),
        displays=displays, max_runs=args.max_runs,
    )  # fmt: skip
    counts: dict[str, int] = {}
    for r in manifest.runs:
        r.refresh()
        counts[r.status] = counts.get(r.status, 0) + 1
    summary = ", ".join(f"{v} {k}" for k, v in sorted(counts.items()))
    print(
        f"session {outcome.state} after {outcome.attempts} runs in {outcome.elapsed_s:.1f} s: {summary}"
    )
    print(folder)
    return 0 if outcome.state in ("finished", "quit", "limit") else 1
