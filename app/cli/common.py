"""Flags and set-up shared by the subcommands that run the experiment."""

from __future__ import annotations

import argparse
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

from app.config import ExperimentConfig, LabConfig, load_config
from app.config.loader import parse_override
from app.errors import ConfigError, UserError

if TYPE_CHECKING:  # pygame is imported only when a screen is opened
    from app.display.presenter import Presenter

SCREENS = ("offscreen", "none", "window", "fullscreen")
#: seeds are stored as 64-bit integers in records and manifests
SEED_MAX = 2**63 - 1


def check_seed(seed: int | None, flag: str = "--seed") -> None:
    """Refuse a seed that a record's 64-bit attribute cannot hold."""
    if seed is not None and not 0 <= seed <= SEED_MAX:
        raise UserError(f"{flag} {seed}: expected an integer from 0 to 2**63 - 1")


def check_finite(value: float | None, flag: str, low: float, high: float, unit: str = "") -> None:
    """Refuse a flag's number that is NaN, infinite or outside ``[low, high]``."""
    if value is None:
        return
    if not low <= value <= high:  # also False for NaN
        raise UserError(f"{flag} {value:g}: expected a number from {low:g} to {high:g}{unit}")


def add_config_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("configuration")
    g.add_argument(
        "--config",
        type=Path,
        metavar="FILE",
        help="experiment definition (YAML); default: the seed's experiment",
    )
    g.add_argument(
        "--lab",
        type=Path,
        metavar="FILE",
        help="lab file (YAML): loop rate, screen, stick, real-time settings",
    )
    g.add_argument(
        "--rate", type=int, metavar="HZ", help="loop rate (overrides loop.rate_hz of the lab file)"
    )
    g.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one value: experiment.M_s=30, lab.loop.spin_margin_us=500 (repeatable)",
    )


def add_stick_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("input")
    g.add_argument(
        "--stick",
        choices=("sim", "can"),
        default=None,
        help="simulated pilot and stick, or the CAN side-stick (default: lab file, sim)",
    )
    g.add_argument(
        "--can-profile",
        metavar="NAME|FILE.yaml",
        help="j1939-bjm1, lab, or a YAML mapping for a user DBC",
    )
    g.add_argument(
        "--can-interface",
        metavar="IF",
        help="python-can interface: socketcan, pcan, kvaser, vector, udp_multicast, virtual ...",
    )
    g.add_argument(
        "--can-channel",
        metavar="CH",
        help="python-can channel, e.g. can0, PCAN_USBBUS1, 239.74.163.2",
    )
    g.add_argument("--can-bitrate", type=int, metavar="BPS", help="bus bit rate, e.g. 250000")


def add_screen_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("display")
    g.add_argument(
        "--screen",
        choices=SCREENS,
        default=None,
        help="offscreen (SDL dummy), none, window, fullscreen (default: lab file, offscreen)",
    )
    g.add_argument(
        "--monitor",
        type=int,
        default=None,
        metavar="N",
        help="monitor index for window / fullscreen",
    )
    g.add_argument(
        "--fast",
        action="store_true",
        help="run the same loop without waiting, faster than real time",
    )
    g.add_argument(
        "--auto", action="store_true", help="do not wait for the experimenter (headless, CI)"
    )


def load_configs(
    args: argparse.Namespace, experiment_layer: Mapping[str, Any] | None = None
) -> tuple[ExperimentConfig, LabConfig]:
    """Experiment and lab configuration from files plus flags (flags win).

    ``experiment_layer`` (dotted keys to values, e.g. what a run-table folder defines) lies
    over ``--config`` and under ``--set``.
    """
    exp_over: dict[str, Any] = dict(experiment_layer or {})
    lab_over: dict[str, Any] = {}
    for item in getattr(args, "set", []) or []:
        key, value = parse_override(item)
        head, _, rest = key.partition(".")
        if head == "experiment" and rest:
            exp_over[rest] = value
        elif head == "lab" and rest:
            lab_over[rest] = value
        else:
            raise ConfigError("--set", key, "expected a key starting with experiment. or lab.")
    if getattr(args, "rate", None) is not None:
        lab_over["loop.rate_hz"] = args.rate
    if getattr(args, "stick", None):
        lab_over["stick.source"] = args.stick
    for flag, key in (
        ("can_profile", "stick.can.profile"),
        ("can_interface", "stick.can.interface"),
        ("can_channel", "stick.can.channel"),
        ("can_bitrate", "stick.can.bitrate"),
    ):
        if getattr(args, flag, None) is not None:
            lab_over[key] = getattr(args, flag)
    if getattr(args, "screen", None):
        lab_over["screen.mode"] = args.screen
    if getattr(args, "monitor", None) is not None:
        lab_over["screen.monitor"] = args.monitor
    exp = load_config(ExperimentConfig, args.config, exp_over, source="command line")
    lab = load_config(LabConfig, args.lab, lab_over, source="command line")
    from app.run.build import geometry_from_lab

    try:
        geometry_from_lab(lab)
    except ValueError as exc:
        raise ConfigError(str(args.lab or "lab defaults"), "screen", str(exc)) from None
    return exp, lab


@contextmanager
def open_presenter(lab: LabConfig, display: str) -> Iterator[Presenter | None]:
    """A Presenter on the lab's screen, or None for ``--screen none``."""
    if lab.screen.mode == "none":
        yield None
        return
    from app.display.presenter import Presenter
    from app.display.renderer import Renderer
    from app.display.screen import Screen
    from app.run.build import geometry_from_lab

    geom = geometry_from_lab(lab)
    screen = Screen.open(
        lab.screen.mode,
        geom,
        monitor=lab.screen.monitor,
        vsync=lab.screen.vsync,
        nominal_hz=lab.screen.refresh_hz,
    )
    try:
        yield Presenter(screen, Renderer(geom), display)
    finally:
        screen.close()
