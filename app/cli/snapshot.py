"""``trackexp snapshot``: one tick of a run record rendered as the participant saw it.

Uses the run's own renderer and the display geometry stored in the record's attributes
(``px_per_deg``, ``screen_w``, ``screen_h``, square sizes, colours, sign), so the image is
pixel for pixel the frame that showed that tick.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

from app.errors import UserError

__all__ = ["register", "render_tick", "run"]

_IMAGE_SUFFIXES = (".png", ".bmp", ".tga", ".jpg", ".jpeg")


def register(subparsers: Any) -> None:
    """Add the ``snapshot`` subcommand."""
    p = subparsers.add_parser(
        "snapshot",
        help="render one tick of a run record as an image",
        description=(
            "Render the display state of tick K of a run record exactly as the participant "
            "saw it (same renderer, geometry from the record's attributes) and save it as "
            "an image (PNG recommended)."
        ),
    )
    p.add_argument("--record", required=True, type=Path, metavar="FILE", help="run record (.h5)")
    p.add_argument(
        "--tick",
        required=True,
        type=int,
        metavar="K",
        help="tick index (0-based, as in the record's timing/tick)",
    )
    p.add_argument(
        "--out",
        required=True,
        type=Path,
        metavar="PNG",
        help="output image; format from the suffix (.png, .bmp, .tga, .jpg)",
    )
    p.set_defaults(func=run)


def _tick_index(path: Path, data: dict[str, Any], tick: int, n: int) -> int:
    import numpy as np

    ticks = data.get("timing/tick")
    if ticks is not None and len(ticks) == n and n > 0:
        hits = np.flatnonzero(np.asarray(ticks) == tick)
        if hits.size == 0:
            raise UserError(
                f"{path}: tick {tick} is not in this record (ticks {int(ticks[0])}..{int(ticks[-1])})"
            )
        return int(hits[0])
    if not 0 <= tick < n:
        raise UserError(f"{path}: tick {tick} out of range (record has ticks 0..{n - 1})")
    return tick


def render_tick(record_path: str | os.PathLike[str], tick: int) -> Any:
    """Render tick ``tick`` of a record onto a new surface.

    Parameters
    ----------
    record_path : str or path-like
    tick : int

    Returns
    -------
    pygame.Surface
        ``screen_w`` x ``screen_h`` of the record's geometry.

    Raises
    ------
    UserError
        Not a record, no display geometry, unknown display, tick out of range.
    """
    from app.record.hdf5 import read_record

    path = Path(record_path)
    rec = read_record(path)  # RecordError (a UserError) names the file
    display = rec.attrs.get("display")
    from app.display.geometry import DISPLAYS, DisplayGeometry

    if display not in DISPLAYS:
        raise UserError(f"{path}: display attribute {display!r}: expected one of {DISPLAYS}")
    try:
        geom = DisplayGeometry.from_attrs(rec.attrs)
    except ValueError as exc:
        raise UserError(f"{path}: {exc}") from None
    for name in ("ft", "y"):
        if name not in rec.data:
            raise UserError(f"{path}: dataset {name!r} missing")
    ft, y = rec.data["ft"], rec.data["y"]
    n = min(len(ft), len(y))
    if n == 0:
        raise UserError(f"{path}: the record has no ticks")
    i = _tick_index(path, rec.data, tick, n)
    ft_i, y_i = float(ft[i]), float(y[i])
    import pygame

    from app.display.renderer import Renderer

    surface = pygame.Surface((geom.screen_w, geom.screen_h))
    try:
        Renderer(geom).draw_run(surface, display, ft_i, y_i)
    except ValueError as exc:
        raise UserError(f"{path}: tick {tick}: {exc}") from None
    return surface


def run(args: argparse.Namespace) -> int:
    """Render and save; prints the image path."""
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    out: Path = args.out
    if out.suffix.lower() not in _IMAGE_SUFFIXES:
        raise UserError(f"{out}: expected an image name ending in {', '.join(_IMAGE_SUFFIXES)}")
    if not out.parent.is_dir():
        raise UserError(f"{out}: folder {out.parent} does not exist")
    if out.exists() or out.is_symlink():
        raise UserError(f"{out}: exists; a snapshot never overwrites a file (choose another name)")
    surface = render_tick(args.record, args.tick)
    import pygame

    # saved under a temporary name, then linked to the final one: a link fails rather than
    # replace a file that appeared meanwhile, and a failed save leaves nothing
    tmp = out.with_name(f".{out.stem}.{os.getpid()}.tmp{out.suffix}")
    try:
        pygame.image.save(surface, str(tmp))
        os.link(tmp, out)
    except FileExistsError:
        raise UserError(
            f"{out}: exists; a snapshot never overwrites a file (choose another name)"
        ) from None
    except (pygame.error, OSError) as exc:
        raise UserError(f"{out}: cannot write the image ({exc})") from None
    finally:
        tmp.unlink(missing_ok=True)
    print(out)
    return 0
