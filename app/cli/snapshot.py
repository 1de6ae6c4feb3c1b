"""``trackexp snapshot``: one tick of a run record rendered as the participant saw it.

Uses the run's own renderer and the display geometry stored in the record's attributes
(``px_per_deg``, ``screen_w``, ``screen_h``, square sizes, colours, sign), so the image is
pixel for pixel the frame that showed that tick. Below the frame a caption strip says
what the image is (record, condition, tick, time, signals) and carries a scale bar in
degrees; ``--bare`` leaves it off (the image is then the frame alone).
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
    p.add_argument(
        "--bare",
        action="store_true",
        help="the frame alone, without the caption strip and scale bar below it",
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


#: height of the caption strip below the frame, px
CAPTION_PX = 96
_CAPTION_BG = (255, 255, 255)
_CAPTION_FG = (0, 0, 0)


def scale_bar_deg(px_per_deg: float, frame_w: int) -> float:
    """A round number of degrees whose bar is at most a quarter of the frame's width."""
    for deg in (10.0, 5.0, 2.0, 1.0, 0.5, 0.2, 0.1):
        if deg * px_per_deg <= frame_w / 4:
            return deg
    return 0.1


def add_caption(frame: Any, lines: list[str], px_per_deg: float) -> tuple[Any, tuple[int, int]]:
    """The frame with a caption strip below it: text lines and a scale bar.

    Returns the new surface and the bar's pixel span ``(x0, x1)`` on its last row of text.
    The frame itself is copied unchanged into the top of the image.
    """
    import pygame

    w, h = frame.get_size()
    out = pygame.Surface((w, h + CAPTION_PX))
    out.fill(_CAPTION_BG)
    out.blit(frame, (0, 0))
    if not pygame.font.get_init():
        pygame.font.init()
    font = pygame.font.Font(None, 22)
    y = h + 6
    for line in lines:
        out.blit(font.render(line, True, _CAPTION_FG), (8, y))
        y += 20
    deg = scale_bar_deg(px_per_deg, w)
    length = round(deg * px_per_deg)
    x0, x1 = 8, 8 + length
    bar_y = h + CAPTION_PX - 14
    pygame.draw.rect(out, _CAPTION_FG, pygame.Rect(x0, bar_y, length, 4))
    for x in (x0, x1 - 1):
        pygame.draw.rect(out, _CAPTION_FG, pygame.Rect(x, bar_y - 4, 1, 12))
    label = font.render(f"{deg:g} deg = {length} px on the participant's screen", True, _CAPTION_FG)
    out.blit(label, (x1 + 10, bar_y - 8))
    return out, (x0, x1)


def caption_lines(path: Path, attrs: dict[str, Any], tick: int, row: dict[str, float]) -> list[str]:
    """What the caption says: the record, the condition, the tick and its signals."""
    who = f"participant {attrs.get('participant')}, " if attrs.get("participant") else ""
    return [
        f"{path.name}: {who}{attrs.get('display')} {attrs.get('case')} "
        f"(G = {float(attrs.get('G', 0.0)):g} 1/s), realization {attrs.get('realization')}",
        f"tick {tick}, t = {row['t']:.3f} s: f_t = {row['ft']:.3f} deg, y = {row['y']:.3f} deg, "
        f"e = {row['ft'] - row['y']:.3f} deg (white: target, green: "
        + ("system output y)" if attrs.get("display") == "pursuit" else "-e = y - f_t)"),
    ]


def render_tick(record_path: str | os.PathLike[str], tick: int, caption: bool = False) -> Any:
    """Render tick ``tick`` of a record onto a new surface.

    Parameters
    ----------
    record_path : str or path-like
    tick : int
    caption : bool
        Add the caption strip with the scale bar below the frame.

    Returns
    -------
    pygame.Surface
        ``screen_w`` x ``screen_h`` of the record's geometry (plus `CAPTION_PX` rows
        with ``caption``).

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
    if caption:
        t = rec.data.get("t")
        row = {"t": float(t[i]) if t is not None and len(t) > i else float("nan"),
               "ft": ft_i, "y": y_i}  # fmt: skip
        surface, _bar = add_caption(
            surface, caption_lines(path, rec.attrs, tick, row), geom.px_per_deg
        )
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
    surface = render_tick(args.record, args.tick, caption=not args.bare)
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
