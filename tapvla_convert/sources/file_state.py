"""Whether a recording changed while it was read: a recorder still writing it.

The rule (docs/RELIABILITY.md): a recording whose size or modification time (of the file, or
of any file of a rosbag2 folder, or the folder's list of files) differs at the end of its
reading from its start is refused: what was read is no consistent state of any file, and its
content hash names neither. A recording that does not change while it is read but was left
without its summary or index (a recorder that crashed, or one that is still running but wrote
nothing meanwhile) is read up to its last whole chunk, with the damage warning; when it was
modified moments before, the warning says that a recorder may still be running. Once the
recording is finished its hash differs, so the next ingest reads it anew by itself.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import NamedTuple

from tapvla_convert.errors import RecordingError

#: A recording modified this recently (s) may still be being written.
RECENT_S = 60.0


class FileState(NamedTuple):
    """Per file of a recording (name, size in bytes, modification time in ns)."""

    files: tuple[tuple[str, int, int], ...]


def file_state(path: Path) -> FileState:
    """The state of ``path``: the file, or every file directly in a rosbag2 folder."""
    path = Path(path)
    if not path.exists():
        return FileState(())  # opening it says what is wrong
    paths = sorted(p for p in path.iterdir() if p.is_file()) if path.is_dir() else [path]
    out = []
    for p in paths:
        st = p.stat()
        out.append((p.name, st.st_size, st.st_mtime_ns))
    return FileState(tuple(out))


def check_unchanged(path: Path, before: FileState, what: str = "ingest") -> None:
    """Raise a :class:`RecordingError` naming ``path`` (and the file in it) when it is not as ``before``."""
    try:
        after = file_state(path)
    except OSError as exc:
        raise RecordingError(f"{path}: it went away while it was being read ({exc.strerror}); nothing from it was "
                             f"kept") from None
    if after == before:
        return
    was = {name: (size, mtime) for name, size, mtime in before.files}
    now = {name: (size, mtime) for name, size, mtime in after.files}
    if was.keys() != now.keys():
        added, gone = sorted(now.keys() - was.keys()), sorted(was.keys() - now.keys())
        change = "files " + "; ".join(x for x in (f"added: {', '.join(added)}" if added else "",
                                                  f"removed: {', '.join(gone)}" if gone else "") if x)
    else:
        name = next(n for n in was if was[n] != now[n])
        inner = f"{name}: " if Path(path).is_dir() else ""
        change = f"{inner}{was[name][0]:,} -> {now[name][0]:,} bytes" if was[name][0] != now[name][0] else \
            f"{inner}same size, modified again"
    raise RecordingError(f"{path}: changed while it was being read ({change}): its recorder may still be running. "
                         f"Nothing from it was kept; {what} it again once the recording has stopped")


def recently_modified(before: FileState, now_ns: int | None = None) -> float | None:
    """Seconds since the recording was last modified, when that is less than :data:`RECENT_S`."""
    if not before.files:
        return None
    age = ((now_ns if now_ns is not None else time.time_ns()) - max(m for _, _, m in before.files)) / 1e9
    return max(age, 0.0) if age < RECENT_S else None


def still_recording_hint(before: FileState) -> str:
    """What a damage warning adds for a recording modified moments ago ('' otherwise)."""
    age = recently_modified(before)
    if age is None:
        return ""
    return (f" (it was modified {age:.0f} s ago: if its recorder is still running, this is only what was written so "
            "far; once it has stopped, ingest it again and the finished recording is read anew)")
