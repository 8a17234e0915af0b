"""What every command of :mod:`smofinder.cli` shares: the options defined once (``--shards``,
``--jobs``, the BVH reading options, frame ranges, image sizes), and the library's input errors
turned into one-line click errors (click only: nothing heavy is imported here)."""
from __future__ import annotations

from pathlib import Path

import click

from smofinder.core.constants import TPOSE_CHOICES
from smofinder.core.errors import (BackendError, FormatError, LockBusy, ManifestError, QueryError, RenderError,
                                   ServerError, SettingsMismatch, ShardError, SkeletonMismatch, WriteError)


USER_ERRORS = (FormatError, SkeletonMismatch, QueryError, ManifestError, ShardError, FileNotFoundError, RenderError,
               BackendError, SettingsMismatch, WriteError, ServerError)


SHARDS_HELP = "Folder of the index (manifest.json and shard files)."


UP_CHOICES = ("auto", "y", "z", "x", "-y", "-z", "-x")


TPOSE_HELP = "BVH row 1: drop the T-pose that cgspeed conversions add (auto: when it is detected), keep it, or drop it."


UP_HELP = "Up axis of BVH files (auto: from the motion, feet to neck); Z-up files are turned Y-up for the features."


MAPPING_HELP = "Skeleton mapping (JSON or TOML: canonical bone = joint name) for BVH skeletons no shipped mapping fits."


EXIT_BUSY = 75  # EX_TEMPFAIL: another writer holds the lock and --no-wait was given


class MotionPath(click.Path):
    """A motion file, or a take of one (``FILE:TAKE``, docs/rigs.md): the file must exist."""

    name = "motion"

    def __init__(self):
        super().__init__(exists=True, dir_okay=False, path_type=Path)

    def convert(self, value, param, ctx):
        from smofinder.formats.library import split_take

        file, take = split_take(value)
        checked = super().convert(file, param, ctx)
        return checked if take is None else Path(f"{checked}:{take}")


def shards_option(default: str = "shards"):
    return click.option("--shards", type=click.Path(file_okay=False, path_type=Path), default=default,
                        show_default=True, help=SHARDS_HELP)


def jobs_option(help: str = "Worker processes."):
    return click.option("--jobs", "-j", type=click.IntRange(min=1), default=2, show_default=True, help=help)


def bvh_options(as_indexed: bool) -> list:
    """``--tpose``, ``--up`` and ``--mapping``: how BVH files are read (``as_indexed``:
    no defaults, a clip's file is read as it was indexed unless told otherwise)."""
    note = "  [default: as indexed, else auto]" if as_indexed else ""
    default = {} if as_indexed else {"default": "auto", "show_default": True}
    return [
        click.option("--tpose", type=click.Choice(TPOSE_CHOICES), help=TPOSE_HELP + note, **default),
        click.option("--up", type=click.Choice(UP_CHOICES), help=UP_HELP + note, **default),
        click.option("--mapping", type=click.Path(exists=True, dir_okay=False, path_type=Path),
                     help=MAPPING_HELP + ("  [default: as indexed]" if as_indexed else "")),
    ]


def apply_options(options: list):
    """A decorator applying ``options`` in the order listed (as --help shows them)."""
    def decorate(fn):
        for option in reversed(options):
            fn = option(fn)
        return fn
    return decorate


def bvh_reading(tpose: str | None, up: str | None, mapping: Path | None):
    """The :class:`~smofinder.formats.bvh.BVHOptions` of the ``bvh_options`` given (``None``: none given)."""
    from smofinder.formats.bvh import BVHOptions

    if (tpose, up, mapping) == (None, None, None):
        return None
    return BVHOptions(None, tpose or "auto", up or "auto", str(mapping) if mapping else None)


class Busy(click.ClickException):
    exit_code = EXIT_BUSY


def fail_cleanly(fn):
    """Turn the library's input errors into click errors (message, exit status 1)."""
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except LockBusy as e:
            raise Busy(str(e)) from None
        except USER_ERRORS as e:
            raise click.ClickException(str(e)) from None
    return wrapper


def frame_range(ctx, param, value: str) -> tuple[int, int]:
    try:
        start, end = (int(v) for v in value.split(":"))
    except ValueError:
        raise click.BadParameter(f"{value!r} is not START:END (two frame numbers, e.g. 100:340)") from None
    if start > end:
        raise click.BadParameter(f"{value}: START is after END")
    return start, end


def image_size(ctx, param, value: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in value.lower().split("x"))
    except ValueError:
        raise click.BadParameter(f"{value!r} is not WIDTHxHEIGHT (e.g. 320x320)") from None
    if not (64 <= w <= 4096 and 64 <= h <= 4096):
        raise click.BadParameter(f"{value}: width and height must be within 64..4096 pixels")
    return w, h
