"""The single pass (tapvla_convert/ingest/onepass.py) is a shortcut only: same bytes as two passes, whatever the recording.

Each recording is ingested twice in one test, with the single pass allowed and with it
off (``IngestOptions(single_pass=False)``: the guess never made), and every file the two
workspaces hold under ``episodes/`` and ``ingest/`` must be the same bytes. A clean
recording must be read once; a flawed one (docs/sync.md) is found out and read twice,
leaving nothing of the guess behind.

The flawed recordings are frame-coded (``tests/coded.py``): every camera image carries its index
and the gels are rendered with their loads, so each stored image is traced to the message its
frame table names; a wrong image choice (in either pass) changes bytes and is caught.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import pytest
import yaml
from test_flawed_streams import S, Out, _silence, rewrite, rig, set_stamp, stamp_ns

from coded import check_images_trace_to_their_messages, coded_rendering

from tapvla_convert.config import load_rig
from tapvla_convert.ingest import IngestOptions, RecordingResult, ingest_recording
from tapvla_convert.sources import open_recording
from tapvla_convert.synth import synthesize
from tapvla_convert.workspace import Workspace


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for sub in ("episodes", "ingest")
            for p in sorted((root / sub).rglob("*")) if p.is_file()}


def both_ways(recording: Path, cfg_path: Path, tmp: Path, coded: bool = True) -> tuple[RecordingResult, dict[str, bytes]]:
    """Ingest with and without the single pass; assert the same files and bytes, and (``coded``: a
    frame-coded recording) that every stored image is the message its frame table names."""
    cfg = load_rig(cfg_path)
    out = {}
    results = {}
    for one in (True, False):
        ws = Workspace.create(tmp / f"ws-{one}", cfg)
        r = ingest_recording(recording, cfg, ws, "rec", IngestOptions(single_pass=one))
        assert r.status == "done", r.error
        results[one] = r
        out[one] = _files(ws.root)
        assert not [p for p in ws.root.rglob("*") if p.name.startswith(".tmp-")], "a temporary file was left"
        assert not [p for p in (ws.root / "episodes").rglob("*") if p.is_dir() and not any(p.iterdir())], "an empty folder"
    assert results[False].passes == 2
    assert sorted(out[True]) == sorted(out[False])
    for name in out[True]:
        assert out[True][name] == out[False][name], f"{name} differs between one and two passes"
    assert [(e.id, e.frames) for e in results[True].episodes] == [(e.id, e.frames) for e in results[False].episodes]
    if coded:
        assert check_images_trace_to_their_messages(Workspace.open(tmp / "ws-True"), recording) > 0
    return results[True], out[True]


@pytest.mark.parametrize("fmt", ["mcap", pytest.param("bag", marks=pytest.mark.slow)])
def test_a_clean_recording_is_read_once_to_the_same_bytes(fmt: str, synth_recording: Any, tmp_path: Path) -> None:
    rec = synth_recording("medicine", "full", fmt=fmt).path  # rendered: real images, real shear, grasp resets
    r, files = both_ways(rec, rig(tmp_path), tmp_path, coded=False)
    assert r.passes == 1
    assert any(name.endswith("tactile/left.parquet") for name in files)


@pytest.fixture(scope="module")
def clean(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A clean, frame-coded recording (coded cameras, rendered gels) that the flaws are cut into."""
    with pytest.MonkeyPatch.context() as mp:
        coded_rendering(mp)
        (summary,) = synthesize(tmp_path_factory.mktemp("coded") / "medicine_full.mcap", tasks=("medicine",),
                                variants=("full",), seed=0, time_scale=0.35)
    path = summary.path
    with open_recording(path) as rec:
        CLEAN_END_NS[:] = [int(rec.end_ns or 0)]
    return path


def _early_stop(topic: str, seconds: float) -> Any:
    """``topic`` stops ``seconds`` before the recording's end: the episode ends there, so the guess wrote too far."""
    def edit(t: str, k: int, m: Any, log: int) -> Iterable[Out] | None:
        return [] if t == topic and log > CLEAN_END_NS[0] - seconds * S else None
    return edit


CLEAN_END_NS: list[int] = []  # the clean recording's last log time, set by the fixture


def _dup_and_late(t: str, k: int, m: Any, log: int) -> Iterable[Out] | None:
    if t == "/joint_states" and k % 10 == 3:
        return [(t, "sensor_msgs/msg/JointState", m, log), (t, "sensor_msgs/msg/JointState", m, log + 1000)]
    if t == "/franka_gripper/joint_states" and k % 20 == 5:
        return [(t, "sensor_msgs/msg/JointState", m, log + 50_000_000)]  # the grasp stream, out of order
    return None


def _zero_camera_stamps(t: str, k: int, m: Any, log: int) -> None:
    if t == "/camera_wrist/color/image_raw" and k % 9 == 4:
        set_stamp(m, 0)


def _camera_gap(t: str, k: int, m: Any, log: int) -> Iterable[Out] | None:
    return [] if t == "/camera_right/color/image_raw/compressed" and 20 <= k < 28 else None


def _late_gel(t: str, k: int, m: Any, log: int) -> Iterable[Out] | None:
    if t == "/gelsight_right/image_raw" and k % 11 == 6:
        set_stamp(m, stamp_ns(m) - 80_000_000)  # stamped before the one recorded before it
    return None


#: flaw -> (edit, rig changes, passes). The plan sorts the small streams and drops their repeats; the guess
#: reads no joint state and checks every grasp state it took against the plan's, so those flaws keep one pass.
FLAWS: dict[str, tuple[Any, dict[str, Any], int]] = {
    "duplicate and out-of-order small stamps": (_dup_and_late, {}, 1),
    "zero stamps on a camera": (_zero_camera_stamps, {}, 2),
    "a camera gap (frames dropped, episode split)": (_camera_gap, {"sync__stale_policy": "split"}, 2),
    "a camera gap (frames dropped)": (_camera_gap, {}, 2),
    "a gel image out of order": (_late_gel, {}, 2),
    "a camera stopping 2 s early": (_early_stop("/camera_left/color/image_raw/compressed", 2.0), {}, 2),
    "the grid from the first message": (None, {"sync__start": "first_message"}, 2),
}


@pytest.mark.parametrize("flaw", sorted(FLAWS))
def test_a_flawed_recording_is_found_out_and_read_twice_to_the_same_bytes(flaw: str, clean: Path, tmp_path: Path) -> None:
    edit, changes, passes = FLAWS[flaw]
    rec = clean if edit is None else rewrite(clean, tmp_path / "flawed" / clean.name, edit)
    r, _ = both_ways(rec, rig(tmp_path, **changes), tmp_path)
    assert r.passes == passes


def test_silent_gels_held_or_invalid_are_read_twice_to_the_same_bytes(clean: Path, tmp_path: Path) -> None:
    first: list[int] = []
    rec = rewrite(clean, tmp_path / "silent" / clean.name, _silence(first, (1.0, 1.6)))
    for policy in ("hold", "invalid"):
        r, _ = both_ways(rec, rig(tmp_path, tactile__silent_policy=policy), tmp_path / policy)
        assert r.passes == 2


def test_a_rig_that_splits_by_a_marker_topic_is_not_guessed(clean: Path, tmp_path: Path) -> None:
    data = yaml.safe_load(rig(tmp_path).read_text())
    # The metadata message comes first, before the grid: one episode, but a split the guess does not follow.
    data["split"] = {"topic": "/tapvla/metadata", "type": "std_msgs/msg/String", "stamp": "log"}
    cfg = tmp_path / "split.yaml"
    cfg.write_text(yaml.safe_dump(data))
    r, _ = both_ways(clean, cfg, tmp_path)
    assert r.passes == 2


def test_ingest_spills_its_per_message_columns_to_the_same_bytes(synth_recording: Any, tmp_path: Path,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    """The first pass keeps a block of each stream's stamps, joint rows and pooled shear in memory and
    the older ones in nameless files (util/columns.py): with blocks of 16 values the files are used for
    every stream, and the workspace is the same bytes as with everything held in memory, either way."""
    import tempfile

    from tapvla_convert.util import columns

    rec = synth_recording("medicine", "full").path
    cfg_path = rig(tmp_path)
    made = []
    real = tempfile.TemporaryFile

    def counted(*args: Any, **kwargs: Any) -> Any:
        made.append(kwargs.get("dir"))
        return real(*args, **kwargs)

    monkeypatch.setattr(columns.tempfile, "TemporaryFile", counted)
    out = {}
    for block in (16, 10**9):
        monkeypatch.setattr(columns, "BLOCK", block)
        made.clear()
        r, out[block] = both_ways(rec, cfg_path, tmp_path / f"block-{block}", coded=False)
        assert r.passes == 1
        if block == 16:
            # Two runs (one pass, two passes), each: the image streams' and joints' stamps and log times, the joints' rows, each gel's
            # pooled shear and each image stream's picks; none of the grasp stream's (the guess reads them).
            assert len(made) >= 2 * (2 * 6 + 1 + 2) and all(d is not None for d in made)
        else:
            assert not made
    assert out[16] == out[10**9]
