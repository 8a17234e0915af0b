"""Command-line interface: a thin layer over the library API.

``smofinder index | query | stats | demo`` and ``smofinder-query`` (the same
as ``smofinder query``).  Every command builds the library objects and calls
them; bad input ends in a one-line ``Error: …`` and a non-zero exit status,
never a traceback.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from . import demo as demo_mod
from .errors import FormatError, SkeletonMismatch
from .index import DEFAULT_DELTA, DEFAULT_FEATURE, DEFAULT_FPS, QueryError, build_index, open_index
from .features import FEATURE_KINDS
from .manifest import ManifestError
from .query import DEFAULTS, Match
from .shard import ShardError

USER_ERRORS = (FormatError, SkeletonMismatch, QueryError, ManifestError, ShardError, FileNotFoundError)
SHARDS_HELP = "Folder of the index (manifest.json and shard files)."


def _fail_cleanly(fn):
    """Turn the library's input errors into click errors (message, exit status 1)."""
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except USER_ERRORS as e:
            raise click.ClickException(str(e)) from None
    return wrapper


def _frames(ctx, param, value: str) -> tuple[int, int]:
    try:
        start, end = (int(v) for v in value.split(":"))
    except ValueError:
        raise click.BadParameter(f"{value!r} is not START:END (two frame numbers, e.g. 100:340)") from None
    if start > end:
        raise click.BadParameter(f"{value}: START is after END")
    return start, end


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="smofinder")
def main() -> None:
    """SMoFinder: find passages that move like a clip in a motion-capture library.

    Build an index of a folder of ASF/AMC files with 'smofinder index', then
    ask it with 'smofinder query' (or 'smofinder-query')."""


@main.command("index")
@click.argument("data_dir", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--shards", type=click.Path(file_okay=False, path_type=Path), default="shards", show_default=True, help=SHARDS_HELP)
@click.option("--delta", type=click.FloatRange(min=0, min_open=True), default=DEFAULT_DELTA, show_default=True,
              help="Segmentation threshold δ: a frame closer than δ to its landmark is represented by it.")
@click.option("--feature", type=click.Choice(FEATURE_KINDS), default=DEFAULT_FEATURE, show_default=True, help="Per-frame feature.")
@click.option("--jobs", "-j", type=click.IntRange(min=1), default=2, show_default=True, help="Worker processes.")
@click.option("--fps", type=click.FloatRange(min=0, min_open=True), default=DEFAULT_FPS, show_default=True,
              help="Frame rate of the AMC files (not stored in them).")
@click.option("--asf-dir", type=click.Path(exists=True, file_okay=False, path_type=Path),
              help="Folder of skeletons for AMC files with no .asf beside them.")
@click.option("--quiet", "-q", is_flag=True, help="No progress bar.")
@_fail_cleanly
def index_cmd(data_dir, shards, delta, feature, jobs, fps, asf_dir, quiet):
    """Index every .amc file below DATA_DIR.

    Each AMC file is paired with the .asf in its folder whose name begins the
    AMC's name (16.asf for 16_01.amc), else with one in --asf-dir, else with
    one anywhere below DATA_DIR.  Bad files are reported as file:line: reason
    and skipped; the exit status is 1 if any was skipped.  The new index
    replaces what --shards held, in one atomic step."""
    bar = None

    def progress(done, total):
        nonlocal bar
        if quiet:
            return
        if bar is None:
            bar = click.progressbar(length=total, label="indexing", file=sys.stderr)
            bar.__enter__()
        bar.update(1)

    try:
        report = build_index(data_dir, shards, delta=delta, feature=feature, fps=fps, jobs=jobs,
                             asf_dir=asf_dir, progress=progress)
    finally:
        if bar is not None:
            bar.__exit__(None, None, None)
    for failure in report.failures:
        click.echo(f"skipped: {failure}", err=True)
    ratio = report.frames / report.landmarks if report.landmarks else 0
    click.echo(f"indexed {report.motions} motions, {report.frames} frames -> {report.landmarks} landmarks "
               f"({ratio:.1f}x), {report.shards} shard(s), {report.bytes / 1e6:.2f} MB in {shards} "
               f"in {report.seconds:.1f} s" + (f"; {len(report.failures)} file(s) skipped" if report.failures else ""))
    if report.failures:
        sys.exit(1)


def _query_options(fn):
    options = [
        click.option("--shards", type=click.Path(file_okay=False, path_type=Path), default="shards", show_default=True, help=SHARDS_HELP),
        click.argument("motion", type=click.Path(exists=True, dir_okay=False, path_type=Path)),
        click.option("--asf", type=click.Path(exists=True, dir_okay=False, path_type=Path),
                     help="Skeleton of MOTION (default: the one it was indexed with, or the .asf beside it)."),
        click.option("--frames", "frames", required=True, callback=_frames, metavar="START:END",
                     help="Clip of MOTION: the AMC file's own frame numbers, 1-based, inclusive."),
        click.option("-k", type=click.IntRange(min=1), default=DEFAULTS.k, show_default=True, help="Number of passages to return."),
        click.option("--epsilon", type=click.FloatRange(min=0), default=DEFAULTS.epsilon, show_default=True,
                     help="How far (beyond δ) a landmark may be from the clip's first/last landmark to start/end a candidate."),
        click.option("--dtw", type=click.Choice(["exact", "fastdtw"]), default=DEFAULTS.dtw, show_default=True,
                     help="Scoring: exact banded DTW or FastDTW."),
        click.option("--json", "as_json", is_flag=True, help="Print the matches as a JSON list."),
    ]
    for option in reversed(options):
        fn = option(fn)
    return fn


def _print_matches(matches: list[Match], as_json: bool) -> None:
    if as_json:
        click.echo(json.dumps([m.to_dict() for m in matches], indent=2))
        return
    if not matches:
        click.echo("no similar passage found (try a larger --epsilon)")
        return
    click.echo(f"{'rank':>4}  {'motion':<24} {'frames':>13} {'seconds':>15}  {'distance':>8}")
    for m in matches:
        t0, t1 = m.seconds
        click.echo(f"{m.rank:>4}  {m.motion:<24} {f'{m.start}-{m.end}':>13} {f'{t0:.2f}-{t1:.2f}':>15}  {m.distance:8.4f}")


def _run_query(shards, motion, asf, frames, k, epsilon, dtw, as_json):
    index = open_index(shards)
    matches = index.query(motion, frames[0], frames[1], k=k, asf=asf, epsilon=epsilon, dtw=dtw)
    _print_matches(matches, as_json)


@main.command("query")
@_query_options
@_fail_cleanly
def query_cmd(shards, motion, asf, frames, k, epsilon, dtw, as_json):
    """Find the passages of the index that move like frames START:END of MOTION (an .amc file)."""
    _run_query(shards, motion, asf, frames, k, epsilon, dtw, as_json)


@click.command("smofinder-query", context_settings={"help_option_names": ["-h", "--help"]})
@_query_options
@_fail_cleanly
def query_main(shards, motion, asf, frames, k, epsilon, dtw, as_json):
    """Find the passages of the index that move like frames START:END of MOTION (an .amc file).

    Example: smofinder-query --shards shards data/cmu/16/16_15.amc --frames 100:340"""
    _run_query(shards, motion, asf, frames, k, epsilon, dtw, as_json)


@main.command("stats")
@click.option("--shards", type=click.Path(file_okay=False, path_type=Path), default="shards", show_default=True, help=SHARDS_HELP)
@click.option("--json", "as_json", is_flag=True, help="Print the figures as a JSON object.")
@_fail_cleanly
def stats_cmd(shards, as_json):
    """Counts and sizes of an index."""
    stats = open_index(shards).stats()
    if as_json:
        click.echo(json.dumps(stats, indent=2))
    else:
        for key, value in stats.items():
            click.echo(f"{key:>10}: {value}")


@main.command("demo")
@click.argument("data_dir", required=False, type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--shards", type=click.Path(file_okay=False, path_type=Path), default="shards/demo", show_default=True, help=SHARDS_HELP)
@click.option("--jobs", "-j", type=click.IntRange(min=1), default=2, show_default=True, help="Worker processes.")
@_fail_cleanly
def demo_cmd(data_dir, shards, jobs):
    """Index a small library and run one query on it.

    Without DATA_DIR: the dozen CMU trials that ship with SMoFinder (walk,
    run, jump, cartwheel, box, dance), with a two-second cartwheel as the
    clip.  With DATA_DIR: that folder, with the first two seconds of its
    first motion as the clip."""
    result = demo_mod.run_demo(data_dir, shards, jobs=jobs)
    click.echo(f"library: {result.library} ({result.report.motions} motions, {result.report.landmarks} landmarks)")
    for failure in result.report.failures:
        click.echo(f"skipped: {failure}", err=True)
    click.echo(f"query: {result.clip} frames {result.start}:{result.end}\n")
    _print_matches(result.matches, as_json=False)
