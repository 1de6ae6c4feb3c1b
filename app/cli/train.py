"""``trackexp train``: training runs on the training realization, until performance levels off."""

from __future__ import annotations

import argparse

from app.cli.common import add_config_args, add_screen_args, add_stick_args
from app.cli.session import add_session_args
from app.markers.options import add_lsl_args


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "train",
        help="training runs (realization T, DYN1 and transitions mixed) in the session folder",
        description="Training runs on the training realization of the experiment (6, 'T'), DYN1 "
        "and transition runs mixed in a seeded order. After each run: its RMSE, the trend of the "
        "steady-state RMSE over the training so far and whether it is stable (the last "
        "--stable-window runs within --stable-pct % of their mean and no downward trend beyond "
        "--max-drop-pct % per run). Records go to the session folder, marked training = true.",
    )
    add_session_args(p)
    p.add_argument(
        "--display", choices=("compensatory", "pursuit"), required=True, help="display to train on"
    )
    p.add_argument(
        "--runs",
        type=int,
        metavar="N",
        help="exactly N training runs (default 5 without --until-stable)",
    )
    p.add_argument(
        "--until-stable", action="store_true", help="stop as soon as the criterion holds"
    )
    p.add_argument(
        "--max-runs",
        type=int,
        default=20,
        metavar="M",
        help="at most M runs with --until-stable (default 20)",
    )
    p.add_argument(
        "--stable-window", type=int, default=3, metavar="K", help="last K runs judged (default 3)"
    )
    p.add_argument(
        "--stable-pct",
        type=float,
        default=10.0,
        metavar="X",
        help="within X %% of their mean (default 10)",
    )
    p.add_argument(
        "--trend-window",
        type=int,
        default=5,
        metavar="K",
        help="trend over the last K runs (default 5)",
    )
    p.add_argument(
        "--max-drop-pct",
        type=float,
        default=2.0,
        metavar="X",
        help="a slope below -X %% of the mean per run is still improving (default 2)",
    )
    add_stick_args(p)
    add_screen_args(p)
    add_config_args(p)
    add_lsl_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from app.cli.common import open_presenter
    from app.cli.session import (
        experimenter_view,
        load_session_configs,
        parse_info,
        store_info_and_notes,
    )
    from app.errors import UserError
    from app.markers.options import check_lsl_args, session_start, sink_from_args
    from app.run.execute import RunOptions
    from app.session.opening import open_session
    from app.session.runner import run_training
    from app.session.training import StableCriterion

    experiment, exp, lab, user_sets = load_session_configs(args)
    parse_info(args.info)  # a bad --info is refused before anything is created
    check_lsl_args(args)  # and --lsl with --fast
    if args.display not in experiment.definition.displays:
        raise UserError(f"--display {args.display}: not a display of {experiment.directory}")
    try:
        crit = StableCriterion(
            args.stable_window, args.stable_pct, args.trend_window, args.max_drop_pct
        )
    except ValueError as exc:
        raise UserError(f"stable criterion: {exc}") from None
    runs = args.runs
    if runs is None and not args.until_stable:
        runs = 5
    if (runs is not None and runs < 1) or args.max_runs < 1:
        raise UserError("--runs and --max-runs: expected >= 1")
    from app.session.lock import hold_session
    from app.session.opening import session_folder

    # one session per participant folder: a second one refuses, naming the holder
    with (
        hold_session(session_folder(args.out, args.participant)),
        experimenter_view(args, lab) as view,
    ):
        folder, manifest, created = open_session(
            args.out, experiment, args.participant, exp, seed=args.seed, overrides=user_sets,
            require_existing=args.resume, echo=view.say,
        )  # fmt: skip
        store_info_and_notes(args, folder, manifest, view, ask=not args.auto)
        before = sum(1 for t in manifest.training if t.display == args.display)
        view.say(
            f"training {args.display} in {'new session' if created else 'session'} "
            f"{manifest.session_id} ({folder}): {before} training runs so far on this display"
        )
        window = lab.screen.mode in ("window", "fullscreen")
        sink = sink_from_args(args, lab.loop.rate_hz)
        session_start(
            sink, session=manifest.session_id, participant=manifest.participant, kind="train"
        )
        opts = RunOptions(
            stick=lab.stick.source, fast=args.fast, auto=True, watch=view.watch, markers=sink
        )
        with open_presenter(lab, args.display) as presenter:
            done, stability = run_training(
                folder, manifest, exp, lab, opts, args.display, experiment.definition.displays,
                runs=runs, max_runs=args.max_runs, until_stable=args.until_stable,
                criterion=crit, decide=view.decide(args.auto, window), presenter=presenter,
                echo=view.say,
            )  # fmt: skip
        view.say(f"{done} training runs; {stability.summary(crit)}")
        view.say(str(folder))
    return 0
