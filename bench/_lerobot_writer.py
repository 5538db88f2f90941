"""Helper of ``bench/bench_export.py``: LeRobot's own writer on dumped frames, and dataset checks.

Runs under the python of the lerobot 0.4.4 reference env (never imported there from this
project, so only numpy, av and lerobot are used, and lerobot only inside functions); the
bench imports :func:`dir_bytes` and :func:`video_frame_counts` from it too.

    python _lerobot_writer.py write FRAMES_DIR OUT_ROOT default|streaming
    python _lerobot_writer.py check DATASET_ROOT

The frames folder (written by the bench, see ``dump_frames`` there) holds ``meta.json``
(fps, robot type, views with their keys and sizes, episodes with their task and length)
and per episode ``ep{i:03d}_state.npy``, ``ep{i:03d}_action.npy`` and one
``ep{i:03d}_v{j}.npy`` of shape (frames, height, width, 3) uint8 per view, read memory-mapped.
``write`` prints one JSON line: wall seconds from ``create`` to ``finalize`` and frames added.
``check`` loads the dataset with ``LeRobotDataset``, decodes its first and last item and
prints one JSON line with its length, episodes, video keys and packets per video key.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path


def dir_bytes(root: Path) -> int:
    """Total size of the files under ``root``."""
    return sum(p.stat().st_size for p in Path(root).rglob("*") if p.is_file())


def video_frame_counts(root: Path) -> dict[str, int]:
    """Per video key, the packets (= encoded frames) of every mp4 under ``videos/<key>/``."""
    import av

    counts: dict[str, int] = {}
    videos = Path(root) / "videos"
    for key_dir in sorted(p for p in videos.iterdir() if p.is_dir()) if videos.is_dir() else []:
        n = 0
        for mp4 in sorted(key_dir.rglob("*.mp4")):
            with av.open(str(mp4)) as c:
                n += sum(1 for pkt in c.demux(c.streams.video[0]) if pkt.size)
        counts[key_dir.name] = n
    return counts


def write(frames_dir: Path, out: Path, mode: str) -> dict:
    import numpy as np
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    meta = json.loads((frames_dir / "meta.json").read_text())
    features = {
        "observation.state": {"dtype": "float32", "shape": (meta["state_dim"],), "names": meta["state_names"]},
        "action": {"dtype": "float32", "shape": (meta["action_dim"],), "names": meta["action_names"]},
    }
    for v in meta["views"]:
        features[v["key"]] = {"dtype": "video", "shape": (v["height"], v["width"], 3),
                              "names": ["height", "width", "channels"]}
    longest = max(e["frames"] for e in meta["episodes"])
    streaming = mode == "streaming"
    # Everything opened before the clock starts: the arrays are memory-mapped (pages come in as read).
    episodes = []
    for i, e in enumerate(meta["episodes"]):
        episodes.append((e, np.load(frames_dir / f"ep{i:03d}_state.npy"), np.load(frames_dir / f"ep{i:03d}_action.npy"),
                         [np.load(frames_dir / f"ep{i:03d}_v{j}.npy", mmap_mode="r") for j in range(len(meta["views"]))]))
    keys = [v["key"] for v in meta["views"]]
    dropped: dict[str, int] = {}
    t0 = time.perf_counter()
    ds = LeRobotDataset.create(
        "local/bench", fps=meta["fps"], features=features, root=out, robot_type=meta["robot_type"], use_videos=True,
        vcodec="libsvtav1", streaming_encoding=streaming,
        # Streaming DROPS a frame whenever a camera's queue is full (0.1 s put timeout); on one core the
        # encoders fall behind a feeder reading from memory, so the queue holds a whole episode: no drops.
        **({"encoder_queue_maxsize": longest + 1} if streaming else {}),
    )
    added = 0
    for e, state, action, images in episodes:
        for k in range(e["frames"]):
            frame = {"observation.state": state[k], "action": action[k], "task": e["task"]}
            for key, arr in zip(keys, images):
                frame[key] = np.asarray(arr[k])
            ds.add_frame(frame)
            added += 1
        ds.save_episode()
        enc = getattr(ds, "_streaming_encoder", None)
        for key, n in (getattr(enc, "_dropped_frames", None) or {}).items():
            dropped[key] = dropped.get(key, 0) + n
    ds.finalize()
    wall = time.perf_counter() - t0
    return {"wall": wall, "frames": added, "dropped": dropped,
            "images_left": (out / "images").exists() and any((out / "images").rglob("*.png"))}


def check(root: Path) -> dict:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/bench", root=root, video_backend="pyav")
    first, last = ds[0], ds[len(ds) - 1]
    shapes = {k: list(first[k].shape) for k in ds.meta.video_keys}
    assert all(list(last[k].shape) == shapes[k] for k in ds.meta.video_keys)
    return {"len": len(ds), "episodes": ds.meta.total_episodes, "video_keys": list(ds.meta.video_keys),
            "shapes": shapes, "packets": video_frame_counts(root)}


if __name__ == "__main__":
    cmd = sys.argv[1]
    if cmd == "write":
        result = write(Path(sys.argv[2]), Path(sys.argv[3]), sys.argv[4])
    elif cmd == "check":
        result = check(Path(sys.argv[2]))
    else:
        raise SystemExit(f"unknown command {cmd!r}")
    print(json.dumps(result))
