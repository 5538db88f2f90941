"""The ``tapvla`` command line: thin wrappers that parse, call the library and report.

Exit codes: 0 success; 1 other tapvla error; 2 bad config or usage; 3 bad recording;
4 workspace problem; 5 export problem; 130 interrupted. User errors print one message,
never a traceback.
"""

from __future__ import annotations

import sys
from pathlib import Path

import click

from tapvla_convert import __version__
from tapvla_convert.errors import ExportError, RecordingError, TapvlaError, WorkspaceError


class _Group(click.Group):
    """Turns the project's errors into a clean message and its exit code."""

    def invoke(self, ctx: click.Context) -> object:
        try:
            return super().invoke(ctx)
        except TapvlaError as exc:
            click.secho(f"error: {exc}", fg="red", err=True)
            sys.exit(exc.exit_code)
        except KeyboardInterrupt:
            click.echo("interrupted", err=True)
            sys.exit(130)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="tapvla")
def main() -> None:
    """tapvla-convert: robot recordings with visuo-tactile fingers -> TAP-VLA annotated LeRobot datasets."""


def _parse_intrinsics(values: tuple[str, ...]) -> dict[str, Path]:
    out = {}
    for v in values:
        name, sep, file = v.partition("=")
        if not sep or not name or not file:
            raise click.BadParameter(f"expected CAMERA=FILE, got {v!r}", param_hint="--intrinsics")
        out[name] = Path(file)
    return out


def _executor_options(fn):  # type: ignore[no-untyped-def]
    """``--executor``, ``--address`` and ``--threads``: where the per-episode units run (``run.make_executor``)."""
    fn = click.option("--threads", type=int, metavar="N",
                      help="Threads each worker's OpenCV, torch and AV1 encoder may use (default: cores / --workers "
                           "for a pool, 1 per Ray task, all for one worker). Changes speed, never the output.")(fn)
    fn = click.option("--address", metavar="ADDRESS",
                      help="With --executor ray: the cluster to join (auto, HOST:PORT or ray://HOST:10001; "
                           "default: RAY_ADDRESS, else a local Ray). See docs/scaling.md.")(fn)
    return click.option("--executor", "executor_kind", type=click.Choice(["local", "ray"]), default="local",
                        show_default=True, help="local: a process pool of --workers; ray: Ray tasks "
                                                "(pip install 'tapvla-convert[ray]').")(fn)


@main.command()
@click.option("--out", "-o", type=click.Path(path_type=Path), required=True,
              help="A folder for the recordings, or one .mcap/.bag file for a single episode.")
@click.option("--task", "tasks", multiple=True, help="medicine, balance, gear or plug (repeatable; default: all four).")
@click.option("--variant", "variants", multiple=True,
              help="medicine: full/empty; balance: left/centre/right; gear, plug: default (default: all in turn).")
@click.option("--episodes", "-n", type=int, default=1, show_default=True, help="How many recordings.")
@click.option("--format", "fmt", type=click.Choice(["mcap", "bag"]), default="mcap", show_default=True,
              help="ROS 2 MCAP (as ros2 bag record writes it) or ROS 1 bag.")
@click.option("--seed", type=int, default=0, show_default=True, help="Episode i uses seed + i; same seed, same bytes.")
@click.option("--config", "-c", "rig_path", type=click.Path(path_type=Path, exists=True, dir_okay=False),
              help="Rig config to record (default: the paper rig, examples/paper_rig.yaml).")
@click.option("--time-scale", type=float, default=1.0, show_default=True,
              help="Stretch (>1) or compress (<1) every phase of the demonstration.")
@click.option("--rounds", type=int, default=1, show_default=True,
              help="Do the demonstration this many times in one episode, the arm going home between rounds "
                   "(a long episode: 47 rounds are about 10 minutes).")
@click.option("--franka-state", is_flag=True, help="Also publish franka_msgs/FrankaState (ROS 1 field names).")
@click.option("--intrinsics", multiple=True, metavar="CAMERA=FILE",
              help="camera_info YAML for a camera whose config reads a CameraInfo topic.")
@click.option("--sheet", type=click.Path(path_type=Path, dir_okay=False),
              help="Also write a PNG contact sheet: every view with the ground-truth sensor grid, both gels.")
def synth(out: Path, tasks: tuple[str, ...], variants: tuple[str, ...], episodes: int, fmt: str, seed: int,
          rig_path: Path | None, time_scale: float, rounds: int, franka_state: bool, intrinsics: tuple[str, ...],
          sheet: Path | None) -> None:
    """Record synthetic demonstrations of the paper's tasks, with ground truth beside each file."""
    from tapvla_convert.synth import TASKS, synthesize
    from tapvla_convert.synth.sheet import contact_sheet

    def report(s) -> None:  # type: ignore[no-untyped-def]
        n = sum(s.messages.values())
        click.echo(f"  {s.path}  {s.task}/{s.variant}  {s.duration_s:5.1f} s  {n} messages  {s.path.stat().st_size / 1e6:.1f} MB")

    click.echo(f"recording {episodes} episode(s) to {out}")
    summaries = synthesize(out, rig_path=rig_path, tasks=tasks or tuple(TASKS), variants=variants or None, episodes=episodes,
                           fmt=fmt, seed=seed, time_scale=time_scale, rounds=rounds, franka_state=franka_state,
                           camera_info=_parse_intrinsics(intrinsics), snapshot=sheet is not None, progress=report)
    topics: dict[str, int] = {}
    for s in summaries:
        for topic, n in s.messages.items():
            topics[topic] = topics.get(topic, 0) + n
    total_s = sum(s.duration_s for s in summaries)
    click.echo(f"wrote {len(summaries)} recording(s), {total_s:.1f} s in all; ground truth beside each as *.truth.npz")
    for topic in sorted(topics):
        click.echo(f"  {topic:45s} {topics[topic]:7d} messages")
    if sheet is not None:
        click.echo(f"contact sheet: {contact_sheet(summaries, sheet)}")


@main.command()
@click.argument("recordings", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--scaffold", type=click.Path(path_type=Path, dir_okay=False),
              help="Write a draft rig config mapping the topics found (blanks marked FILL ME).")
@click.option("--strict", is_flag=True, help="Fail on a damaged recording instead of reporting what can be recovered.")
def inspect(recordings: tuple[Path, ...], scaffold: Path | None, strict: bool) -> None:
    """Topics, types, counts, rates, stamp offsets and gaps of recordings (.mcap, .bag, .db3, rosbag2 folders)."""
    from tapvla_convert.ingest import iter_recordings
    from tapvla_convert.inspect import format_report, inspect_recording, scaffold_config, write_scaffold

    reports = []
    for path in iter_recordings(list(recordings)):
        report = inspect_recording(path, strict=strict)
        reports.append(report)
        click.echo(format_report(report))
    if scaffold is not None:
        write_scaffold(scaffold, scaffold_config(reports))
        click.echo(f"draft rig config: {scaffold} (fill in every 'FILL ME', then check it with `tapvla ingest`)")


@main.command()
@click.argument("recordings", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--config", "-c", "rig_path", type=click.Path(path_type=Path, dir_okay=False), required=True,
              help="The rig config (YAML).")
@click.option("--workspace", "-w", "ws_root", type=click.Path(path_type=Path, file_okay=False), required=True,
              help="Workspace folder (made if needed).")
@click.option("--workers", type=int, default=1, show_default=True, help="Recordings processed in parallel.")
@_executor_options
@click.option("--force", is_flag=True, help="Redo recordings already ingested (and accept a changed rig config).")
@click.option("--strict", is_flag=True, help="Fail a damaged recording (no MCAP summary, no bag index) instead of "
                                             "reading it up to the damage with a warning.")
def ingest(recordings: tuple[Path, ...], rig_path: Path, ws_root: Path, workers: int, executor_kind: str,
           address: str | None, threads: int | None, force: bool, strict: bool) -> None:
    """Recordings -> synchronised episodes with tactile shear fields, in the workspace."""
    from tqdm import tqdm

    from tapvla_convert.config import load_rig
    from tapvla_convert.ingest import ingest_job, iter_recordings, preflight, recording_ids
    from tapvla_convert.run import make_executor, run_units
    from tapvla_convert.workspace import Workspace

    executor = make_executor(executor_kind, workers, address, threads)
    cfg = load_rig(rig_path)
    paths = list(iter_recordings(list(recordings)))
    failures = preflight(paths, cfg, strict)
    for p, msg in failures.items():
        click.secho(f"error: {msg}", fg="red", err=True)
    if len(failures) == len(paths):
        raise RecordingError(f"none of the {len(paths)} recording(s) can be ingested with {rig_path} (see above)")
    Workspace(ws_root).check_creatable(cfg, force)  # a foreign folder is refused before the lock marks it
    todo = [p for p in paths if p not in failures]
    ids = dict(zip(paths, recording_ids(paths)))
    with Workspace(ws_root).lock("ingest"):  # before create: a concurrent --force must not rewrite rig.yaml
        ws = Workspace.create(ws_root, cfg, force=force)
        jobs = [(p, ws.rig_path(), ws.root, ids[p], force, strict) for p in todo]
        results = [None] * len(jobs)
        with tqdm(total=len(jobs), unit="rec", desc="ingest", disable=None) as bar:
            for i, res in run_units(ingest_job, jobs, executor, [f"recording {p}" for p in todo]):
                results[i] = res
                bar.update(1)
    rows = [r for r in results if r is not None]
    _ingest_summary(rows, failures)
    if failures or any(r.status == "failed" for r in rows):
        sys.exit(RecordingError.exit_code)


@main.command()
@click.option("--workspace", "-w", "ws_root", type=click.Path(path_type=Path, file_okay=False), required=True)
@click.option("--exclude", multiple=True, metavar="EPISODE", help="Leave an episode out of the statistics (repeatable).")
@click.option("--holdout-fraction", type=float, default=0.0, show_default=True,
              help="Hold out this fraction of each task's episodes (chosen by a hash of the id: stable).")
@click.option("--percentile", type=float, help="Override annotation.percentile (default from the rig config: 95).")
@click.option("--clip-factor", type=float, help="Override annotation.clip_factor (default 2).")
def stats(ws_root: Path, exclude: tuple[str, ...], holdout_fraction: float, percentile: float | None,
          clip_factor: float | None) -> None:
    """Per task: the 95th percentile of pooled shear magnitudes, alpha and clip -> stats.json, histograms."""
    from tapvla_convert.stats import format_table, run_stats

    result, paths = run_stats(ws_root, exclude=exclude, holdout_fraction=holdout_fraction, percentile=percentile,
                              clip_factor=clip_factor)
    click.echo(format_table(result))  # ends with the warnings, if any
    for p in paths:
        click.echo(f"  wrote {p}")


@main.command()
@click.option("--workspace", "-w", "ws_root", type=click.Path(path_type=Path, file_okay=False), required=True)
@click.option("--workers", type=int, default=1, show_default=True, help="Episodes processed in parallel.")
@_executor_options
@click.option("--force", is_flag=True, help="Redo episodes already annotated.")
@click.option("--no-preview", is_flag=True, help="Skip the preview contact sheets.")
@click.option("--mp4", is_flag=True, help="Also write a preview MP4 per episode (all views side by side).")
@click.option("--arrows", is_flag=True, help="Draw arrowheads in the previews.")
def annotate(ws_root: Path, workers: int, executor_kind: str, address: str | None, threads: int | None, force: bool, no_preview: bool, mp4: bool, arrows: bool) -> None:
    """Project every frame's shear vectors into every camera; store the segments; preview sheets."""
    from tqdm import tqdm

    from tapvla_convert.annotate import annotate_job
    from tapvla_convert.run import make_executor, run_units
    from tapvla_convert.workspace import Workspace

    executor = make_executor(executor_kind, workers, address, threads)
    ws = Workspace.open(ws_root)
    episodes = ws.episodes()
    if not episodes:
        raise WorkspaceError(f"workspace {ws.root} has no episodes; run `tapvla ingest` first")
    if not (ws.root / "stats.json").is_file():
        raise WorkspaceError(f"workspace {ws.root} has no stats.json; run `tapvla stats -w {ws.root}` first")
    with ws.lock("annotate"):
        jobs = [(ws.root, e, force, not no_preview, mp4, arrows) for e in episodes]
        results = [None] * len(jobs)
        with tqdm(total=len(jobs), unit="episode", desc="annotate", disable=None) as bar:
            for i, res in run_units(annotate_job, jobs, executor, [f"episode {e}" for e in episodes]):
                results[i] = res
                bar.update(1)
    failed = 0
    click.echo(f"{'episode':40s} {'status':8s} {'frames':>7s} {'segments':>9s}")
    for r in results:
        click.echo(f"{r.episode:40s} {r.status:8s} {r.frames:7d} {r.segments:9d}")
        if r.error:
            failed += 1
            click.secho(f"    {r.error}", fg="red")
    if not no_preview:
        click.echo(f"previews in {ws.root / 'previews'}")
    if failed:
        sys.exit(WorkspaceError.exit_code)


def _parse_size(value: str | None) -> tuple[int, int] | None:
    if value is None:
        return None
    h, sep, w = value.lower().partition("x")
    if not sep or not h.isdigit() or not w.isdigit() or int(h) < 2 or int(w) < 2:
        raise click.BadParameter(f"expected HxW such as 224x224, got {value!r}", param_hint="--resize")
    return int(h), int(w)


@main.command()
@click.option("--workspace", "-w", "ws_roots", type=click.Path(path_type=Path, file_okay=False), required=True,
              multiple=True, help="Workspace to export; repeat to merge several (or shards of one) into one dataset.")
@click.option("--output", "-o", "out", type=click.Path(path_type=Path, file_okay=False), required=True,
              help="The dataset folder to write (LeRobot root).")
@click.option("--format", "fmt", type=click.Choice(["lerobot-v3", "lerobot-v2.1"]), default="lerobot-v3", show_default=True,
              help="v3.0 for LeRobot 0.4 (lerobot-train); v2.1 for LeRobot 0.3 (openpi).")
@click.option("--variant", type=click.Choice(["tap", "vision", "tap+clean", "tactile-views", "tactile-features"]),
              default="tap", show_default=True, help="Which of the paper's conditions the images carry.")
@click.option("--resize", metavar="HxW", help="Resize every camera view, drawing the annotation at that size (e.g. 224x224).")
@click.option("--camera-name", "camera_names", multiple=True, metavar="CAMERA=KEY",
              help="Feature name of a camera: observation.images.KEY (repeatable).")
@click.option("--codec", type=click.Choice(["av1", "h264"]), default="av1", show_default=True)
@click.option("--crf", type=int, default=30, show_default=True)
@click.option("--overwrite", is_flag=True, help="Replace an existing dataset at --output.")
@click.option("--workers", type=int, default=1, show_default=True, help="Episodes encoded in parallel.")
@_executor_options
def export(ws_roots: tuple[Path, ...], out: Path, fmt: str, variant: str, resize: str | None, camera_names: tuple[str, ...],
           codec: str, crf: int, overwrite: bool, workers: int, executor_kind: str, address: str | None,
           threads: int | None) -> None:
    """Workspace -> LeRobot dataset (v3.0 or v2.1), the annotated views encoded once."""
    from tapvla_convert.export import export_dataset
    from tapvla_convert.export.video import VideoSettings
    from tapvla_convert.run import make_executor

    executor = make_executor(executor_kind, workers, address, threads)
    names = {}
    for item in camera_names:
        cam, sep, key = item.partition("=")
        if not sep or not cam or not key:
            raise click.BadParameter(f"expected CAMERA=KEY, got {item!r}", param_hint="--camera-name")
        names[cam] = key
    summary = export_dataset(list(ws_roots), out, fmt=fmt, variant=variant, resize=_parse_size(resize), camera_names=names,
                             # SVT-AV1 preset as each LeRobot release encodes: 12 for v3.0 (0.4), the default for v2.1 (0.3)
                             video=VideoSettings(codec=codec, crf=crf, preset=12 if fmt == "lerobot-v3" else None),
                             overwrite=overwrite, executor=executor,
                             progress=lambda e: click.echo(f"  exported {e}"))
    click.echo(f"wrote {summary.root}: {summary.episodes} episode(s), {summary.frames} frame(s), {summary.tasks} task(s); "
               f"image features: {', '.join(summary.features)}")


@main.command()
@click.argument("dataset", type=click.Path(path_type=Path, file_okay=False, exists=True))
def validate(dataset: Path) -> None:
    """Check a LeRobot dataset without torch: schema, counts, timestamps, every video, stats."""
    from tapvla_convert.export.validate import validate as check

    report = check(dataset)
    click.echo(report.text())
    if not report.ok:
        sys.exit(ExportError.exit_code)


def _ingest_summary(results: list, failures: dict) -> None:  # type: ignore[type-arg]
    click.echo(f"{'recording':40s} {'status':8s} {'episodes':>8s} {'frames':>7s}  dropped frames")
    for r in results:
        dropped = ", ".join(f"{k}: {v}" for k, v in sorted(r.dropped.items())) or "-"
        click.echo(f"{r.recording_id:40s} {r.status:8s} {len(r.episodes):8d} {r.frames:7d}  {dropped}")
        for reason, count in sorted(getattr(r, "issues", {}).items()):  # flawed streams dealt with (docs/sync.md)
            click.secho(f"    note: {reason}: {count}", fg="yellow")
        for w in getattr(r, "warnings", []):  # a damaged recording read up to its damage
            click.secho(f"    warning: {w}", fg="yellow")
        if r.error:
            click.secho(f"    {r.error}", fg="red")
    for p in failures:
        click.echo(f"{Path(p).name:40s} {'failed':8s} {0:8d} {0:7d}  (preflight, see the error above)")
    done = [r for r in results if r.status != "failed"]
    click.echo(f"{len(done)} of {len(results) + len(failures)} recording(s) ingested: "
               f"{sum(len(r.episodes) for r in done)} episode(s), {sum(r.frames for r in done)} frame(s)")


if __name__ == "__main__":
    main()
