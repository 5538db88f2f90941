"""Fuzzing the readers and the rig-config loader: mutated recordings (MCAP, ROS 1 bag, ROS 2
db3) and mutated configs must give only the project's own errors, never another exception
and never a hang.

Sizes: the default run tries ``TAPVLA_FUZZ_EXAMPLES`` (default 60) mutations per target, a few
seconds each; the ``slow`` campaign (CI) ten times as many. For a long campaign:

    TAPVLA_FUZZ_EXAMPLES=20000 python -m pytest -m "slow or not slow" tests/test_fuzz.py

A failure prints the smallest mutation hypothesis found; keep it as an ``@example`` below.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sqlite3
import struct
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Rosbag2Writer

from tapvla_convert.config import load_rig
from tapvla_convert.errors import TapvlaError
from tapvla_convert.sources import compressed_bytes, decode_image, field_value, is_compressed_image, is_raw_image, open_recording
from tapvla_convert.synth import default_rig_path
from tapvla_convert.synth.messages import Messages
from tapvla_convert.synth.writers import typestore_for
from tapvla_convert.synth.writers import open_recording as write_recording

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"
EXAMPLES = int(os.environ.get("TAPVLA_FUZZ_EXAMPLES", "60"))
LONG = "TAPVLA_FUZZ_EXAMPLES" in os.environ
HANG_S = 20  # one example that runs this long is a hang


def _settings(examples: int) -> settings:
    return settings(max_examples=examples, deadline=None, derandomize=not LONG, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                                           HealthCheck.data_too_large])


@contextlib.contextmanager
def _no_hang(seconds: int = HANG_S) -> Iterator[None]:
    """Fail an example that runs longer than ``seconds`` (hypothesis' deadline cannot stop a loop)."""
    def hang(signum: int, frame: object) -> None:
        raise TimeoutError(f"one example ran longer than {seconds} s: a hang")

    old = signal.signal(signal.SIGALRM, hang)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


# --------------------------------------------------------------------------- seeds: small real bytes


def _tiny(path: Path, fmt: str, compression: str | None) -> Path:
    m = Messages(fmt)  # type: ignore[arg-type]
    rgb = np.arange(4 * 4 * 3, dtype=np.uint8).reshape(4, 4, 3)
    ok, jpeg = cv2.imencode(".jpg", np.zeros((8, 8, 3), np.uint8))
    assert ok
    with write_recording(path, fmt, {"task": "wipe"}, compression=compression) as w:  # type: ignore[arg-type]
        for i in range(3):
            t = 1_700_000_000_000_000_000 + i * 33_000_000
            w.write("/cam", "sensor_msgs/msg/Image", m.image(t, "cam", rgb, "rgb8"), t + 1000)
            w.write("/wrist", "sensor_msgs/msg/CompressedImage", m.compressed_image(t, "w", jpeg.tobytes()), t + 2000)
            w.write("/joint_states", "sensor_msgs/msg/JointState", m.joint_state(t, ["a", "b"], [0.1 * i, 0.2]), t + 3000)
    return path


@pytest.fixture(scope="module")
def seeds(tmp_path_factory: pytest.TempPathFactory) -> dict[str, bytes]:
    root = tmp_path_factory.mktemp("fuzz_seeds")
    out = {
        "zstd.mcap": _tiny(root / "a.mcap", "mcap", "zstd").read_bytes(),
        "lz4.mcap": _tiny(root / "b.mcap", "mcap", "lz4").read_bytes(),
        "plain.bag": _tiny(root / "a.bag", "bag", "none").read_bytes(),
        "bz2.bag": _tiny(root / "b.bag", "bag", "bz2").read_bytes(),
        "lz4.bag": _tiny(root / "c.bag", "bag", "lz4").read_bytes(),
    }
    out["tiny.db3"] = _tiny_db3(root / "db3")
    talker = REAL / "ros2_talker_sqlite3" / "talker.db3"
    if talker.exists():
        out["talker.db3"] = talker.read_bytes()
    return out


def _tiny_db3(folder: Path) -> bytes:
    """A rosbag2 sqlite3 recording (with its definitions) written by rosbags; its .db3 file."""
    ts = typestore_for("mcap")
    m = Messages("mcap")
    with Rosbag2Writer(folder, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        js = w.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=ts)
        for i in range(9):
            t = 1_700_000_000_000_000_000 + i * 10_000_000
            w.write(js, t + 7, ts.serialize_cdr(m.joint_state(t, ["a", "b"], [0.1 * i, 0.2]), js.msgtype))
    (db3,) = folder.glob("*.db3")
    return db3.read_bytes()


@st.composite
def mutated(draw: st.DrawFn, data: bytes) -> bytes:
    """``data`` with 1 to 4 of: bit flips, byte insertions / deletions, a truncation, a spliced length field."""
    out = bytearray(data)
    for _ in range(draw(st.integers(1, 4))):
        if not out:
            break
        pos = draw(st.integers(0, len(out) - 1))
        kind = draw(st.sampled_from(["flip", "insert", "delete", "truncate", "length", "overwrite"]))
        if kind == "flip":
            out[pos] ^= 1 << draw(st.integers(0, 7))
        elif kind == "insert":
            out[pos:pos] = draw(st.binary(min_size=1, max_size=16))
        elif kind == "delete":
            del out[pos : pos + draw(st.integers(1, 64))]
        elif kind == "truncate":
            del out[pos:]
        elif kind == "length":  # a length field claiming a lot, nothing, or just past the end
            value = draw(st.sampled_from([0, 1, 0x7FFFFFFF, 0xFFFFFFFF, 50 << 30, 2**64 - 1, len(out) + 1]))
            width = draw(st.sampled_from([4, 8]))
            out[pos : pos + width] = struct.pack("<Q", value % 2**64)[:width] if width == 8 else struct.pack("<I", value % 2**32)
        else:
            chunk = draw(st.binary(min_size=1, max_size=8))
            out[pos : pos + len(chunk)] = chunk
    return bytes(out)


def _exercise(path: Path) -> None:
    """Everything ingest and inspect ask of a recording; only TapvlaError may come out."""
    try:
        with _no_hang(), open_recording(path) as rec:
            topics = rec.topics()
            _ = (rec.start_ns, rec.end_ns, rec.damage, rec.metadata())
            names = [t for t, i in topics.items() if i.count]
            images = [t for t in names if topics[t].msgtype.endswith("Image")]
            small = [t for t in names if t not in images]
            for m in rec.scan(small, images):
                pass
            for s in rec.stamps(names):
                pass
            for m in rec.messages(names):
                where = f"{rec.path}: {m.topic}"
                if is_compressed_image(m.msg):
                    compressed_bytes(m.msg, where)
                    decode_image(m.msg, where)
                elif is_raw_image(m.msg):
                    decode_image(m.msg, where)
                elif m.topic == "/joint_states":
                    field_value(m.msg, "position", where)
    except TapvlaError:
        pass


def _fuzz_container(seeds: dict[str, bytes], suffix: str, tmp: Path, examples: int) -> None:
    names = sorted(n for n in seeds if n.endswith(suffix))
    assert names, f"no {suffix} seed"
    path = tmp / f"fuzzed{suffix}"

    @_settings(examples)
    @given(st.sampled_from(names).flatmap(lambda n: mutated(seeds[n])))
    def run(data: bytes) -> None:
        path.write_bytes(data)
        _exercise(path)

    run()


@pytest.mark.parametrize("suffix", [".mcap", ".bag", ".db3"])
def test_fuzz_containers(seeds: dict[str, bytes], suffix: str, tmp_path: Path) -> None:
    _fuzz_container(seeds, suffix, tmp_path, EXAMPLES)


@pytest.mark.slow
@pytest.mark.parametrize("suffix", [".mcap", ".bag", ".db3"])
def test_fuzz_containers_campaign(seeds: dict[str, bytes], suffix: str, tmp_path: Path) -> None:
    _fuzz_container(seeds, suffix, tmp_path, EXAMPLES * 10)


def test_fuzz_db3_contents(seeds: dict[str, bytes], tmp_path: Path) -> None:
    """The .db3's tables edited through SQLite (a valid database, wrong contents)."""
    path = tmp_path / "edited.db3"
    dbs = sorted(n for n in seeds if n.endswith(".db3"))

    @_settings(EXAMPLES)
    @given(st.sampled_from(["UPDATE messages SET data = ?", "UPDATE topics SET type = ?", "UPDATE topics SET name = ?",
                            "UPDATE messages SET timestamp = ?", "UPDATE topics SET serialization_format = ?",
                            "UPDATE messages SET topic_id = ?"]),
           st.one_of(st.binary(max_size=40), st.integers(-(2**63), 2**63 - 1), st.text(max_size=20)),
           st.sampled_from(dbs))
    @example("UPDATE topics SET type = ?", b"", dbs[0])  # found: a BLOB type made rosbags' normaliser raise TypeError
    @example("UPDATE topics SET name = ?", b"", dbs[0])  # found: a BLOB topic name failed sorting with TypeError
    @example("UPDATE messages SET timestamp = ?", b"", dbs[-1])  # found: a BLOB time failed min() with TypeError
    @example("UPDATE messages SET data = ?", "text", dbs[-1])  # data as TEXT, not BLOB
    def run(statement: str, value: object, db: str) -> None:
        path.write_bytes(seeds[db])
        with contextlib.closing(sqlite3.connect(path)) as db:
            db.execute(statement + " WHERE rowid % 2 = 0", (value,))
            db.commit()
        _exercise(path)

    run()


# --------------------------------------------------------------------------- the rig-config loader


def _leaves(data: object, path: tuple = ()) -> Iterator[tuple]:
    if isinstance(data, dict):
        for k, v in data.items():
            yield from _leaves(v, (*path, k))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            yield from _leaves(v, (*path, i))
    yield path


def _set(data: object, path: tuple, value: object) -> object:
    if not path:
        return None if value is _DELETE else value  # the whole document replaced (or emptied)
    node = data
    for key in path[:-1]:
        node = node[key]  # type: ignore[index]
    if value is _DELETE:
        del node[path[-1]]  # type: ignore[attr-defined]
    else:
        node[path[-1]] = value  # type: ignore[index]
    return data


_DELETE = object()
_VALUES = st.one_of(st.none(), st.booleans(), st.integers(-(2**70), 2**70), st.floats(allow_nan=True),
                    st.text(max_size=12), st.just("pkg:nowhere"), st.just("../../etc/passwd"),
                    st.lists(st.integers(), max_size=3), st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
                    st.just(_DELETE))


def _load(path: Path) -> None:
    try:
        with _no_hang():
            load_rig(path)
    except TapvlaError:
        pass


def _fuzz_config_text(tmp: Path, examples: int) -> None:
    text = default_rig_path().read_text(encoding="utf-8")
    path = tmp / "rig.yaml"

    @_settings(examples)
    @given(mutated(text.encode("utf-8")))
    @example(b"fps: 10\nrobot: !!python/object/apply:os.system ['true']\n")
    @example(b"a: &x [*x]\n")  # found: a recursive alias made the schema check raise RecursionError
    @example(b"[" * 5000)  # found: PyYAML's parser raised RecursionError
    @example(b"a: &a [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]\n" + b"".join(
        b"%c: &%c [*%c, *%c, *%c, *%c, *%c, *%c, *%c, *%c, *%c, *%c]\n" % ((c, c) + (c - 1,) * 10)
        for c in range(ord("b"), ord("k"))))
    def run(data: bytes) -> None:
        path.write_bytes(data)
        _load(path)

    run()


def _fuzz_config_values(tmp: Path, examples: int) -> None:
    valid = yaml.safe_load(default_rig_path().read_text(encoding="utf-8"))
    places = list(_leaves(valid))
    path = tmp / "rig.yaml"

    @_settings(examples)
    @given(st.lists(st.tuples(st.sampled_from(places), _VALUES), min_size=1, max_size=3))
    def run(edits: list[tuple[tuple, object]]) -> None:
        data = yaml.safe_load(yaml.safe_dump(valid))
        for place, value in edits:
            try:
                data = _set(data, place, value)
            except (KeyError, IndexError, TypeError):
                continue  # an earlier edit removed or replaced this place
        path.write_text(yaml.safe_dump(data, allow_unicode=True), encoding="utf-8")
        _load(path)

    run()


def test_fuzz_config_text(tmp_path: Path) -> None:
    _fuzz_config_text(tmp_path, EXAMPLES)


def test_fuzz_config_values(tmp_path: Path) -> None:
    _fuzz_config_values(tmp_path, EXAMPLES)


@pytest.mark.slow
def test_fuzz_config_campaign(tmp_path: Path) -> None:
    _fuzz_config_text(tmp_path, EXAMPLES * 10)
    _fuzz_config_values(tmp_path, EXAMPLES * 10)


def test_seeds_are_readable(seeds: dict[str, bytes], tmp_path: Path) -> None:
    """The unmutated seeds read whole: the fuzzer starts from good recordings."""
    for name, data in seeds.items():
        path = tmp_path / f"seed{Path(name).suffix}"
        path.write_bytes(data)
        with open_recording(path) as rec:
            assert rec.damage is None and sum(i.count for i in rec.topics().values()) >= 9
