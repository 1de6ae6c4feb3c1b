"""``trackexp simstick``: send stick and button frames as a stand-in for the CAN hardware.

A separate process (or machine) that plays a scripted stick - constant, sine, step, or a
CSV file - with button presses at given times, encoded with the same profile that
``trackexp run --stick can`` decodes. Also a quick check of a real setup: run it on one
end and ``python -m can.viewer`` / ``candump`` on the other.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

from app.errors import UserError


def _int_auto(text: str) -> int:
    try:
        return int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected an integer (e.g. 51 or 0x33), got {text!r}"
        ) from None


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "simstick",
        help="send simulated stick/button CAN frames (a stand-in for the hardware)",
        description=(
            "Send stick and button frames on a CAN bus at the device's rate, encoded with a "
            "trackexp CAN profile: the simulated pilot (--script pilot) or a scripted stick "
            "(constant, sine, step or CSV file) with button presses at given times."
        ),
    )
    parser.add_argument(
        "--can-profile",
        default="j1939-bjm1",
        help="j1939-bjm1, lab, or a YAML mapping file (default: %(default)s)",
    )
    parser.add_argument(
        "--can-interface", required=True, help="python-can interface (socketcan, pcan, ...)"
    )
    parser.add_argument("--can-channel", required=True, help="python-can channel (can0, ...)")
    parser.add_argument("--can-bitrate", type=int, default=None, help="bit rate in bit/s")
    parser.add_argument(
        "--stick-sa", type=_int_auto, default=0x33, help="J1939 stick source address"
    )
    parser.add_argument(
        "--button-sa", type=_int_auto, default=0x34, help="J1939 button source address"
    )
    parser.add_argument(
        "--max-deflection",
        type=float,
        default=15.0,
        help="full stick deflection in deg (default: %(default)s)",
    )
    parser.add_argument(
        "--script",
        default="constant:0",
        help="pilot | constant:A | sine:A,F | step:T,A | FILE.csv (t, angle[, button]) "
        "(default: %(default)s)",
    )
    parser.add_argument(
        "--press",
        type=float,
        action="append",
        default=[],
        metavar="T",
        help="press the button at T s after start (repeatable)",
    )
    parser.add_argument(
        "--press-duration",
        type=float,
        default=0.3,
        help="how long each press is held, s (default: %(default)s)",
    )
    parser.add_argument(
        "--duration", type=float, default=None, help="stop after S seconds (default: Ctrl-C)"
    )
    parser.add_argument(
        "--rate", type=float, default=100.0, help="frames per second (default: %(default)s)"
    )
    pilot = parser.add_argument_group(
        "--script pilot", "the seed's simulated pilot flying its own copy of one run"
    )
    pilot.add_argument(
        "--display",
        choices=("compensatory", "pursuit"),
        default="compensatory",
        help="display the pilot flies (default: %(default)s)",
    )
    pilot.add_argument("--G", type=float, default=2.94, help="transition rate, 0 = DYN1")
    pilot.add_argument("--realization", type=int, default=1, help="forcing function realization")
    pilot.add_argument("--run-in", type=float, default=5.0, help="run-in before the window, s")
    pilot.add_argument("--seed", type=int, default=0, help="seed of the pilot's remnant")
    parser.set_defaults(func=run)


def _pilot_source(args: argparse.Namespace) -> Any:
    from app.config import ExperimentConfig, load_config
    from app.run.pilot_script import PilotScript

    exp = load_config(ExperimentConfig)
    return PilotScript(
        exp,
        display=args.display,
        G=args.G,
        realization=args.realization,
        run_in_s=args.run_in,
        rate_hz=args.rate,
        seed=args.seed,
    ).value


def run(args: argparse.Namespace) -> int:
    from app.cli.common import check_finite, check_seed
    from hardware.bus import open_bus
    from hardware.device import DeviceError
    from hardware.profiles import load_profile
    from hardware.scripted import Presses, Script, parse_waveform
    from hardware.sender import StickSender

    if not 0 < args.rate <= 10_000:
        raise UserError(f"--rate {args.rate:g}: expected a rate from 0 to 10000 Hz (not 0)")
    if args.duration is not None and not 0 < args.duration <= 1e7:
        raise UserError(f"--duration {args.duration:g}: expected a positive number of seconds")
    for t in args.press:
        check_finite(t, "--press", 0.0, 1e7, " s after the start")
    if not 0 < args.press_duration <= 3600:  # also False for NaN
        raise UserError(
            f"--press-duration {args.press_duration:g}: expected a positive number of seconds"
        )
    for flag, sa in (("--stick-sa", args.stick_sa), ("--button-sa", args.button_sa)):
        if not 0 <= sa <= 0xFD:
            raise UserError(f"{flag} {sa}: expected a J1939 source address 0..253 (0x00..0xFD)")
    check_finite(args.max_deflection, "--max-deflection", 0.1, 90.0, " deg")
    check_seed(args.seed)
    try:
        profile = load_profile(
            args.can_profile,
            stick_sa=args.stick_sa,
            button_sa=args.button_sa,
            max_deflection_deg=args.max_deflection,
        )
        if args.script.strip().lower() == "pilot":
            source = _pilot_source(args)
        else:
            source = Script(
                parse_waveform(args.script),
                Presses(tuple(args.press), max(args.press_duration, 1.0 / args.rate)),
            ).value
    except (DeviceError, ValueError) as exc:
        raise UserError(str(exc)) from None
    try:
        bus = open_bus(args.can_interface, args.can_channel, args.can_bitrate)
    except DeviceError as exc:
        raise UserError(str(exc)) from None

    sender = StickSender(bus, profile, 1.0 / args.rate, source=source)
    print(
        f"simstick: profile {profile.name} on {args.can_interface} {args.can_channel} "
        f"at {args.rate:g} Hz, script {args.script}"
        + (f", presses at {', '.join(f'{t:g}' for t in args.press)} s" if args.press else ""),
        flush=True,
    )
    for line in profile.describe().splitlines():
        print(f"  {line}", flush=True)
    start = time.monotonic()
    try:
        sender.start()
        while args.duration is None or time.monotonic() - start < args.duration:
            time.sleep(0.05 if args.duration is None else min(0.05, args.duration))
    except KeyboardInterrupt:
        pass
    finally:
        sender.stop()
        bus.shutdown()
    print(
        f"simstick: sent {sender.frames_sent} frames in {time.monotonic() - start:.1f} s, "
        f"{sender.send_errors} send errors, {sender.overruns} missed deadlines",
        flush=True,
    )
    if sender.send_errors:
        print(f"simstick: last send error: {sender.last_error}", file=sys.stderr)
    return 1 if sender.send_errors and not sender.frames_sent else 0
