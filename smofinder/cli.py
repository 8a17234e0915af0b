"""Command-line interface: a thin layer over the library API.

``smofinder index | ingest | reindex | verify | query | stats | demo | render | export | mapping | serve`` and
``smofinder-query`` (the same as ``smofinder query``).  Every command builds the library objects and calls
them; bad input ends in a one-line ``Error: …`` and a non-zero exit status,
never a traceback.  The options shared by several commands are defined once
(in :mod:`smofinder.cli_options`: ``shards_option``, ``jobs_option``, ``bvh_options`` …); the library is
imported inside each command, so ``--help`` imports nothing heavy.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from smofinder.cli_options import (EXIT_BUSY, MotionPath, apply_options, bvh_options, bvh_reading, fail_cleanly,
                                   frame_range, image_size, jobs_option, shards_option)
from smofinder.core.constants import (ALIGNMENTS, BACKENDS, DEFAULT_FEATURE, DEFAULT_FPS, DEFAULT_GRACE,
                                      DEFAULT_SHARD_LANDMARKS, DTW_KINDS, ENV_BACKEND, ENV_SCHEDULER, FEATURE_DELTAS,
                                      FEATURE_KINDS)
from smofinder.query.settings import DEFAULTS

DELTA_DEFAULTS = ', '.join(f"{d} for {f}" for f, d in FEATURE_DELTAS.items())


#: Commands that run for long (they load numba's JIT, whose kernels run faster); the
#: others start from the ahead-of-time kernels (smofinder/core/compiled.py).
LONG_COMMANDS = ("serve", "index", "ingest", "reindex", "demo")


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="smofinder")
@click.pass_context
def main(ctx: click.Context) -> None:
    """SMoFinder: find passages that move like a clip in a motion-capture library.

    Build an index of a folder of ASF/AMC files with 'smofinder index', then
    ask it with 'smofinder query' (or 'smofinder-query')."""
    from smofinder.core.compiled import prefer_ahead_of_time
    from smofinder.core.errors import plain_warnings

    plain_warnings()
    if ctx.invoked_subcommand not in LONG_COMMANDS:
        prefer_ahead_of_time()


def _backend_options(default: str):
    """``--backend`` and ``--scheduler`` (also from the environment); the command gets ``backend`` and ``scheduler``."""
    def decorate(fn):
        fn = click.option("--scheduler", envvar=ENV_SCHEDULER, metavar="ADDRESS",
                          help=f"Dask scheduler (tcp://host:8786); implies --backend dask.  [env: {ENV_SCHEDULER}]")(fn)
        return click.option("--backend", type=click.Choice(BACKENDS), envvar=ENV_BACKEND,
                            help=f"Where the parallel work runs (default: {default}; dask without --scheduler "
                                 f"starts a local cluster of --jobs workers).  [env: {ENV_BACKEND}]")(fn)
    return decorate


def _backend(name: str | None, scheduler: str | None, jobs: int, default: str):
    """The backend the options ask for, closed when the command ends."""
    ctx = click.get_current_context()
    if scheduler and name not in (None, "dask") and \
            ctx.get_parameter_source("scheduler") == click.core.ParameterSource.ENVIRONMENT:
        scheduler = None  # a cluster named in the environment, not asked for by this command
    from smofinder.core.backend import Backend

    backend = Backend(name or ("dask" if scheduler else default), jobs=jobs, scheduler=scheduler)
    ctx.call_on_close(backend.close)
    return backend


def _writer_options(fn):
    """The options of every command that writes an index."""
    options = [
        shards_option(),
        jobs_option(),
        _backend_options("loky"),
        click.option("--fps", type=click.FloatRange(min=0, min_open=True), default=DEFAULT_FPS, show_default=True,
                     help="Frame rate of the AMC files (not stored in them)."),
        click.option("--asf-dir", type=click.Path(exists=True, file_okay=False, path_type=Path),
                     help="Folder of skeletons for AMC files with no .asf beside them."),
        click.option("--bvh-fps", type=click.FloatRange(min=0, min_open=True),
                     help="Frame rate of the BVH files, replacing their Frame Time header, and the rate glTF and FBX "
                          "takes are sampled at (default: the header; a glTF's keyframe rate, 30 Hz or more for "
                          "sparse keys; an FBX file's own)."),
        *bvh_options(as_indexed=False),
        click.option("--shard-landmarks", type=click.IntRange(min=1), default=DEFAULT_SHARD_LANDMARKS, show_default=True,
                     help="Landmarks per shard at most."),
        click.option("--wait/--no-wait", default=True, show_default=True,
                     help=f"If another writer works on the index: wait for it, or exit at once (status {EXIT_BUSY})."),
        click.option("--grace", type=click.FloatRange(min=0), default=DEFAULT_GRACE, show_default=True,
                     help="Seconds a shard file that left the index is kept for readers still opening it."),
        click.option("--quiet", "-q", is_flag=True, help="No progress bar (there is none when stderr is not a terminal)."),
    ]
    return apply_options(options)(fn)


def _write_index(verb: str, *args, jobs, backend, scheduler, wait, quiet, label, bvh_fps, tpose, up, mapping,
                 **options):
    """Run the lifecycle function ``verb`` (``build_index``, ``ingest``, ``reindex``) with a
    progress bar on stderr (a terminal only) and the backend asked for."""
    from smofinder.formats.bvh import BVHOptions
    from smofinder.pipeline import lifecycle

    run = getattr(lifecycle, verb)
    options["bvh"] = BVHOptions(bvh_fps, tpose, up, str(mapping) if mapping else None)
    bar = None

    def progress(done, total):
        nonlocal bar
        if quiet or not sys.stderr.isatty():
            return
        if bar is None:
            bar = click.progressbar(length=total, label=label, file=sys.stderr)
            bar.__enter__()
        bar.update(1)

    try:
        report = run(*args, backend=_backend(backend, scheduler, jobs, "loky"), jobs=jobs, wait=None if wait else 0,
                     progress=progress, on_wait=lambda message: click.echo(message, err=True), **options)
    finally:
        if bar is not None:
            bar.__exit__(None, None, None)
    for problem in report.damaged:
        click.echo(f"damaged: {problem}", err=True)
    for failure in report.failures:
        click.echo(f"skipped: {failure}", err=True)
    for note in report.notes:
        click.echo(f"note: {note}", err=True)
    return report


def _changes(verb: str, report, shards: Path) -> str:
    """The one-line summary of an ingest or reindex run."""
    cleaned = f", {report.cleaned} old file(s) deleted" if report.cleaned else ""
    index = (f"{report.motions} motions in {report.shards} shard(s) of {shards}, "
             f"generation {report.generation}{cleaned}; {report.seconds:.1f} s")
    if not report.changed:
        failed = f", {len(report.failures)} failed" if report.failures else ""
        return f"{verb}: no change ({report.checked} files checked, {report.unchanged} unchanged{failed}); {index}"
    parts = [f"{report.added} added", f"{report.replaced} replaced", f"{report.removed} removed",
             f"{len(report.failures)} failed", f"{report.unchanged} unchanged"]
    if report.compacted:
        parts.append(f"{report.compacted} shard(s) compacted")
    if report.upgraded:
        parts.append(f"{report.upgraded} shard(s) upgraded to the current format")
    if report.damaged:
        parts.append(f"{len(report.damaged)} damaged shard(s) " + ("rebuilt" if verb == "reindex" else "left as they are"))
    return f"{verb}: {', '.join(parts)}; {report.written} shard(s) written; {index}"


@main.command("index")
@click.argument("data_dir", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--delta", type=click.FloatRange(min=0, min_open=True),
              help="Segmentation threshold δ: a frame closer than δ to its landmark is represented by it  "
                   f"[default: {DELTA_DEFAULTS}].")
@click.option("--feature", type=click.Choice(FEATURE_KINDS), default=DEFAULT_FEATURE, show_default=True, help="Per-frame feature.")
@_writer_options
@fail_cleanly
def index_cmd(data_dir, shards, delta, feature, quiet, **options):
    """Index every .amc, .bvh, .gltf, .glb and .fbx file below DATA_DIR (every take of a glTF or FBX file).

    Each AMC file is paired with the .asf in its folder whose name begins the
    AMC's name (16.asf for 16_01.amc), else with one in --asf-dir, else with
    one anywhere below DATA_DIR; a BVH file holds its own skeleton, mapped
    onto the canonical CMU bones (see --mapping).  Bad files are reported as file:line: reason
    and skipped; the exit status is 1 if any was skipped.  The new index
    replaces what --shards held, in one atomic step."""
    report = _write_index("build_index", data_dir, shards, delta=delta, feature=feature, quiet=quiet,
                          label="indexing", **options)
    ratio = report.frames / report.landmarks if report.landmarks else 0
    click.echo(f"indexed {report.motions} motions, {report.frames} frames -> {report.landmarks} landmarks "
               f"({ratio:.1f}x), {report.shards} shard(s), {report.bytes / 1e6:.2f} MB in {shards} "
               f"in {report.seconds:.1f} s" + (f"; {len(report.failures)} file(s) skipped" if report.failures else ""))
    if report.failures:
        sys.exit(1)


_NEW_INDEX_OPTIONS = [
    click.option("--delta", type=click.FloatRange(min=0, min_open=True),
                 help=f"δ of a new index (default {DELTA_DEFAULTS}); an existing index keeps its own."),
    click.option("--feature", type=click.Choice(FEATURE_KINDS),
                 help=f"Feature of a new index (default {DEFAULT_FEATURE}); an existing index keeps its own."),
]


_new_index_options = apply_options(_NEW_INDEX_OPTIONS)


@main.command("ingest")
@click.argument("paths", nargs=-1, required=True, type=click.Path(exists=True, path_type=Path))
@_new_index_options
@_writer_options
@fail_cleanly
def ingest_cmd(paths, shards, **options):
    """Add the motion files PATHS (.amc, .bvh, .gltf, .glb, .fbx; files, or folders of them) to the index.

    New files go into a new shard; a file indexed with the same content is
    skipped; a changed file replaces its old version.  Queries see the new
    motions as soon as the command returns.  The exit status is 1 if a file
    could not be indexed."""
    report = _write_index("ingest", paths, shards, label="ingesting", **options)
    click.echo(_changes("ingest", report, shards))
    if report.failures:
        sys.exit(1)


@main.command("reindex")
@click.argument("data_dir", type=click.Path(exists=True, file_okay=False, path_type=Path))
@_new_index_options
@_writer_options
@fail_cleanly
def reindex_cmd(data_dir, shards, **options):
    """Make the index match DATA_DIR (made for cron).

    Ingests new and changed motion files, drops the motions of deleted ones,
    rebuilds damaged shards from the files and compacts small shards; a run
    with nothing to do parses nothing and writes nothing.  Prints one summary
    line on stdout and the problems on stderr; the exit status is 1 if a file
    could not be indexed, 75 if another writer holds the index and --no-wait
    was given."""
    report = _write_index("reindex", data_dir, shards, label="reindexing", **options)
    click.echo(_changes("reindex", report, shards))
    if report.failures:
        sys.exit(1)


@main.command("verify")
@shards_option()
@fail_cleanly
def verify_cmd(shards):
    """Check every shard of the index against its manifest entry: checksum, and the arrays against each other.

    Names each damaged shard (exit status 1); 'smofinder reindex' rebuilds
    them from the source files.  The other shards stay usable meanwhile."""
    from smofinder.pipeline.verify import verify_index

    result = verify_index(shards)
    for name, problem in result.problems.items():
        click.echo(f"ok       {name}" if problem is None else f"DAMAGED  {problem}")
    if result.leftovers:
        click.echo(f"{len(result.leftovers)} leftover file(s) of an interrupted writer ({', '.join(result.leftovers)}); "
                   f"the next ingest or reindex deletes them")
    bad = sum(1 for p in result.problems.values() if p)
    if bad:
        raise click.ClickException(f"{bad} of {len(result.problems)} shard(s) of {shards} damaged; queries answer from "
                                   f"the others; 'smofinder reindex DATA_DIR --shards {shards}' rebuilds them")
    click.echo(f"verified {len(result.problems)} shard(s) of {shards}, generation {result.generation}: all sound")


def _query_options(fn):
    options = [
        shards_option(),
        click.argument("motion", type=MotionPath()),
        click.option("--asf", type=click.Path(exists=True, dir_okay=False, path_type=Path),
                     help="Skeleton of MOTION (default: the one it was indexed with, or the .asf beside it)."),
        click.option("--frames", "frames", required=True, callback=frame_range, metavar="START:END",
                     help="Clip of MOTION: the file's own frame numbers (a BVH file's rows), 1-based, inclusive."),
        click.option("--fps", type=click.FloatRange(min=0, min_open=True),
                     help="Frame rate of MOTION (default: as indexed; else 120 for AMC, the Frame Time header for BVH)."),
        *bvh_options(as_indexed=True),
        click.option("-k", type=click.IntRange(min=1), default=DEFAULTS.k, show_default=True, help="Number of passages to return."),
        click.option("--epsilon", type=click.FloatRange(min=0), default=DEFAULTS.epsilon, show_default=True,
                     help="How far (beyond δ) a landmark may be from the clip's first/last landmark to anchor a passage."),
        click.option("--dtw", type=click.Choice(DTW_KINDS), default=DEFAULTS.dtw, show_default=True,
                     help="Scoring: exact DTW with an open far end (finds each passage's best length), or "
                          "passages of the clip's length by Sakoe-Chiba banded DTW or FastDTW."),
        click.option("--per-motion", type=click.IntRange(min=1), metavar="N",
                     help="At most N passages of one motion (default: no cap)."),
        click.option("--others", is_flag=True,
                     help="Leave out the clip's own motion (when MOTION is indexed): passages of other motions only."),
        click.option("--json", "as_json", is_flag=True, help="Print the matches as a JSON list."),
        click.option("--render", "render_out", type=click.Path(dir_okay=False, path_type=Path),
                     help="Also draw the clip beside its top results: .gif or .mp4 (played in step) or .png (contact sheet)."),
        click.option("--render-top", type=click.IntRange(min=1, max=20), default=4, show_default=True,
                     help="How many results --render draws."),
        click.option("--align", type=click.Choice(ALIGNMENTS), default="linear", show_default=True,
                     help="--render timing: results stretched linearly to the clip, or following the DTW path."),
        _backend_options("threading"),
        click.option("--server", metavar="URL",
                     help="Ask a running 'smofinder serve' (e.g. http://127.0.0.1:8000) instead of opening the index: "
                          "the same answer without the start-up, for many queries from a script (--shards is then the "
                          "server's; MOTION must be an indexed motion or a file in the server's --library; results name "
                          "their files relative to the library; a server that asks for a token gets $SMOFINDER_TOKEN)."),
    ]
    return apply_options(options)(fn)


def _print_matches(matches: list, as_json: bool) -> None:
    if as_json:
        click.echo(json.dumps([m.to_dict() for m in matches], indent=2))
        return
    if not matches:
        click.echo("no similar passage found (try a larger --epsilon)")
        return
    click.echo(f"{'rank':>4}  {'motion':<24} {'frames':>13} {'seconds':>15}  {'distance':>8}")
    for m in matches:
        t0, t1 = m.seconds
        name = m.motion + (" (bvh)" if m.path.lower().endswith(".bvh") else "")
        click.echo(f"{m.rank:>4}  {name:<24} {f'{m.start}-{m.end}':>13} {f'{t0:.2f}-{t1:.2f}':>15}  {m.distance:8.4f}")


def _open(shards: Path, backend=None):
    """:meth:`Index.open`, with a warning on stderr for each shard left out as damaged."""
    from smofinder.service import Index

    index = Index.open(shards, backend=backend)
    for problem in index.damaged:
        click.echo(f"warning: {problem}; its motions are left out (see 'smofinder verify')", err=True)
    return index


def _run_query(shards, motion, asf, frames, k, epsilon, dtw, as_json, render_out=None, render_top=4, align="linear",
               backend=None, scheduler=None, fps=None, tpose=None, up=None, mapping=None, server=None,
               per_motion=None, others=False):
    if server:
        if render_out:
            raise click.UsageError("--render draws on this machine: leave out --server to use it")
        from smofinder.web.client import query_file

        _print_matches(query_file(server, motion, frames[0], frames[1], k=k, epsilon=epsilon, dtw=dtw, asf=asf, fps=fps,
                                  tpose=tpose, up=up, mapping=mapping, per_motion=per_motion, exclude_motion=others),
                       as_json)
        return
    index = _open(shards, _backend(backend, scheduler, 2, "threading"))
    bvh = bvh_reading(tpose, up, mapping)  # None: as indexed
    matches = index.query(motion, frames[0], frames[1], k=k, asf=asf, epsilon=epsilon, dtw=dtw, fps=fps, bvh=bvh,
                          per_motion=per_motion, exclude_motion=others)
    _print_matches(matches, as_json)
    if render_out:
        from smofinder.render import render_matches

        info = render_matches(index, motion, frames[0], frames[1], matches[:render_top], render_out, asf=asf, align=align,
                              fps=fps, bvh=bvh)
        click.echo(f"rendered the clip and {min(len(matches), render_top)} result(s) to {info.path} "
                   f"({info.frames} frame(s), {info.size[0]}x{info.size[1]})", err=True)


@main.command("query")
@_query_options
@fail_cleanly
def query_cmd(shards, motion, asf, frames, k, epsilon, dtw, as_json, render_out, render_top, align, backend, scheduler,
              **clip):
    """Find the passages of the index that move like frames START:END of MOTION (an .amc, .bvh, .gltf, .glb or .fbx file, or a take FILE:TAKE)."""
    _run_query(shards, motion, asf, frames, k, epsilon, dtw, as_json, render_out, render_top, align, backend, scheduler,
               **clip)


@click.command("smofinder-query", context_settings={"help_option_names": ["-h", "--help"]})
@_query_options
@fail_cleanly
def query_main(shards, motion, asf, frames, k, epsilon, dtw, as_json, render_out, render_top, align, backend, scheduler,
               **clip):
    """Find the passages of the index that move like frames START:END of MOTION (an .amc, .bvh, .gltf, .glb
    or .fbx file, or a take FILE:TAKE).

    Example: smofinder-query --shards shards data/cmu/16/16_15.amc --frames 100:340"""
    from smofinder.core.compiled import prefer_ahead_of_time
    from smofinder.core.errors import plain_warnings

    plain_warnings()
    prefer_ahead_of_time()
    _run_query(shards, motion, asf, frames, k, epsilon, dtw, as_json, render_out, render_top, align, backend, scheduler,
               **clip)


@main.command("stats")
@shards_option()
@click.option("--json", "as_json", is_flag=True, help="Print the figures as a JSON object.")
@fail_cleanly
def stats_cmd(shards, as_json):
    """Counts and sizes of an index."""
    stats = _open(shards).stats()
    if as_json:
        click.echo(json.dumps(stats, indent=2))
    else:
        for key, value in stats.items():
            if isinstance(value, dict):
                value = ", ".join(f"{k} {v}" for k, v in value.items())
            click.echo(f"{key:>10}: {value}")


@main.command("demo")
@click.argument("data_dir", required=False, type=click.Path(exists=True, file_okay=False, path_type=Path))
@shards_option("shards/demo")
@jobs_option()
@fail_cleanly
def demo_cmd(data_dir, shards, jobs):
    """Index a small library and run one query on it.

    Without DATA_DIR: the dozen CMU trials that ship with SMoFinder (walk,
    run, jump, cartwheel, box, dance), with a two-second cartwheel as the
    clip.  With DATA_DIR: that folder, with the first two seconds of its
    first motion as the clip."""
    from smofinder.demo import run_demo

    result = run_demo(data_dir, shards, jobs=jobs)
    click.echo(f"library: {result.library} ({result.report.motions} motions, {result.report.landmarks} landmarks)")
    for failure in result.report.failures:
        click.echo(f"skipped: {failure}", err=True)
    click.echo(f"query: {result.clip} frames {result.start}:{result.end}\n")
    _print_matches(result.matches, as_json=False)


@main.command("render")
@click.argument("motion", type=MotionPath())
@click.option("--frames", "frames", callback=lambda c, p, v: frame_range(c, p, v) if v else None, metavar="START:END",
              help="Frames to draw: the file's own numbers (a BVH file's rows), 1-based, inclusive (default: all).")
@click.option("--asf", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="Skeleton of an AMC MOTION (default: the .asf beside it).")
@apply_options(bvh_options(as_indexed=False))
@click.option("--output", "-o", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Output file: .gif, .mp4 (needs ffmpeg) or .png (a contact sheet of --poses poses).")
@click.option("--size", default="320x320", show_default=True, callback=image_size, metavar="WxH", help="Size of the picture in pixels.")
@click.option("--fps", type=click.FloatRange(min=1, max=100), default=25, show_default=True, help="Frame rate of the animation.")
@click.option("--poses", type=click.IntRange(min=1, max=50), default=6, show_default=True, help="Poses on a contact sheet.")
@fail_cleanly
def render_cmd(motion, frames, asf, tpose, up, mapping, output, size, fps, poses):
    """Draw frames of MOTION (an .amc, .bvh, .gltf, .glb or .fbx file, or a take FILE:TAKE) as a stick figure."""
    from smofinder.formats.bvh import BVHOptions
    from smofinder.formats.library import SkeletonFinder
    from smofinder.motions.load import read_motion
    from smofinder.render import clip_of, render

    skeleton, moves = read_motion(motion, asf or SkeletonFinder(None, None)(motion),
                                  bvh=BVHOptions(None, tpose, up, str(mapping) if mapping else None))
    start, end = frames or (None, None)
    clip = clip_of(skeleton, moves, start, end)
    info = render([clip], output, fps=fps, size=size, poses=poses)
    click.echo(f"rendered {clip.label} to {info.path} ({info.frames} frame(s), {info.size[0]}x{info.size[1]})")


@main.command("export")
@click.argument("source", type=MotionPath())
@click.option("--frames", "frames", callback=lambda c, p, v: frame_range(c, p, v) if v else None, metavar="START:END",
              help="Frames to export: the file's own numbers (a BVH file's rows), 1-based, inclusive (default: all).")
@click.option("--output", "-o", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Output file: OUT.amc (its skeleton is written beside it as OUT.asf) or OUT.bvh; the suffix picks the format.")
@click.option("--asf", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="Skeleton of an AMC SOURCE (default: the .asf beside it).")
@click.option("--fps", type=click.FloatRange(min=0, min_open=True),
              help="Frame rate of SOURCE: an AMC's (default 120; a BVH export's Frame Time), or a BVH's, replacing its Frame Time.")
@apply_options(bvh_options(as_indexed=False))
@click.option("--force", is_flag=True, help="Replace OUT (and OUT.asf) if they exist; the source's own files are never replaced.")
@fail_cleanly
def export_cmd(source, frames, output, asf, fps, tpose, up, mapping, force):
    """Write frames START:END of SOURCE (an .amc, .bvh, .gltf, .glb or .fbx file, or a take) as a motion file of their own.

    The exported file holds just those frames, numbered from 1, and the
    skeleton unchanged.  Same format: the frames' lines are copied as
    written (an AMC's frame numbers renumbered, a BVH's Frames: and Frame
    Time: set), and an AMC's ASF is copied beside it as OUT.asf.  Other
    format: converted, every joint in the same place in every frame: an AMC
    becomes a BVH whose joints are the ASF bones (offsets in the ASF's
    units; it plays in Blender), a BVH an ASF skeleton (its bones renamed to
    the CMU bones when a mapping fits, turned y-up) with its AMC.  Files are
    written atomically; an existing file is kept unless --force is given."""
    from smofinder.core.errors import ExportError
    from smofinder.motions.export import export_passage
    from smofinder.formats.bvh import BVHOptions

    start, end = frames or (None, None)
    options = BVHOptions(None, tpose, up, str(mapping) if mapping else None)
    try:
        done = export_passage(source, start, end, output, asf, fps=fps, bvh=options, force=force)
    except ExportError as e:
        raise click.ClickException(str(e)) from None
    how = f"converted to {done.format.upper()}" if done.converted else "copied"
    click.echo(f"exported frames {done.start}:{done.end} of {source} ({done.n_frames} frame(s), {how}) "
               f"to {' and '.join(map(str, done.files))}")


@main.command("mapping")
@click.argument("motion", type=MotionPath())
@apply_options(bvh_options(as_indexed=False)[2:])
@fail_cleanly
def mapping_cmd(motion, mapping):
    """Print the skeleton mapping of MOTION (a .bvh, .gltf, .glb or .fbx file, or a take FILE:TAKE) as TOML.

    The mapping is the one indexing would use: --mapping's, else the first
    shipped one that fits, else the automatic one.  Edit the output and give
    it back with --mapping to change which joints carry the canonical bones."""
    from smofinder.kinematics.mapping import to_toml
    from smofinder.motions.load import is_bvh, read_motion

    skeleton, _ = read_motion(motion, motion, bvh=bvh_reading(None, None, mapping))
    if not is_bvh(skeleton):
        raise click.ClickException(f"{motion}: not a BVH, glTF or FBX file (an AMC file's skeleton is its ASF file)")
    if skeleton.mapping is None:
        raise click.ClickException(skeleton.mapping_detail or skeleton.mapping_problem)
    click.echo(to_toml(skeleton, skeleton.mapping), nl=False)


@main.command("serve")
@shards_option()
@click.option("--host", default="127.0.0.1", show_default=True, help="Address to listen on (keep it local unless you mean to share).")
@click.option("--port", type=click.IntRange(min=0, max=65535), default=8000, show_default=True, help="Port (0: any free one).")
@click.option("--library", type=click.Path(exists=True, file_okay=False, path_type=Path),
              help="The library root: the page's Index panel builds only from this folder or a folder below it, "
                   "and 'smofinder-query --server' reads only files in it (or indexed ones). "
                   "Default: the folder holding every motion of the index (the current folder when there is none).")
@click.option("--trials", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="Table of trial descriptions (columns trial, description); default: every trials.tsv "
                   "beside the indexed motions or up to three folders above them.")
@jobs_option("Worker processes of a build.")
@click.option("--max-upload-mb", type=click.FloatRange(min=0.01), default=64, show_default=True, help="Largest request body (uploads).")
@click.option("--allow-host", "allow_hosts", multiple=True, metavar="NAME",
              help="Also answer requests whose Host is NAME (the name or address clients use to reach this machine; "
                   "repeatable). Always answered: the --host address, localhost, 127.0.0.1 and ::1.")
@click.option("--token", metavar="TOKEN",
              help="Require this token (8-256 letters, digits or . _ ~ -) of every request: the page is opened "
                   "at URL/?token=TOKEN (a cookie keeps it), scripts send the X-SMoFinder-Token header. "
                   "Default with a --host other than loopback: a random one, printed at start.")
@fail_cleanly
def serve_cmd(shards, host, port, library, trials, jobs, max_upload_mb, allow_hosts, token):
    """Serve the web app: browse, play and query the index in a browser."""
    import logging
    import threading

    from smofinder.warmup import warm
    from smofinder.web import App, serve

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    # compiled kernels loaded (or compiled, the first time) before the first query asks for them
    threading.Thread(target=warm, name="warmup", daemon=True).start()
    app = App(shards, library, jobs=jobs, trials=trials)
    stats = app.index_status()["stats"]

    def ready(server) -> None:
        if not server.loopback:
            click.echo(f"warning: listening on {host}, not on loopback: anyone who can reach this machine can ask "
                       f"this server; every request needs its token, and only the Host names "
                       f"{', '.join(sorted(server.allowed_hosts))} are answered (add --allow-host NAME)", err=True)
        click.echo(f"SMoFinder on {server.page_url} — index {shards}: "
                   f"{stats['motions'] if stats else 'none yet'} motions; Ctrl-C stops")

    try:
        serve(app, host, port, max_body=int(max_upload_mb * (1 << 20)), ready=ready, allow_hosts=allow_hosts,
              token=token)
    except ValueError as e:
        raise click.UsageError(str(e)) from None
    except OSError as e:
        raise click.ClickException(f"cannot listen on {host}:{port}: {e.strerror or e}") from None
