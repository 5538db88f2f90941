"""What ingest reports: its options, and the result of one recording (episodes, drops, timings)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class Timings:
    """Seconds spent per phase (for the benchmark and the summary)."""

    read: float = 0.0
    decode: float = 0.0
    flow: float = 0.0
    write: float = 0.0

    def add(self, other: Timings) -> None:
        for k in ("read", "decode", "flow", "write"):
            setattr(self, k, getattr(self, k) + getattr(other, k))


@dataclass
class EpisodeResult:
    id: str
    frames: int
    task: str


@dataclass
class RecordingResult:
    """What happened to one recording: ``done``, ``skipped`` (already ingested) or ``failed``."""

    recording: Path
    recording_id: str
    status: str
    episodes: list[EpisodeResult] = field(default_factory=list)
    grid_frames: int = 0
    dropped: dict[str, int] = field(default_factory=dict)
    issues: dict[str, int] = field(default_factory=dict)  # flawed streams dealt with (docs/sync.md): reason -> count
    error: str | None = None
    #: A damaged recording read up to its damage: what was recovered and what is lost (--strict refuses it).
    warnings: list[str] = field(default_factory=list)
    timings: Timings = field(default_factory=Timings)
    #: How often the recording was read: 1 when the single pass held (see onepass), else 2 (0: skipped or failed early).
    passes: int = 0

    @property
    def frames(self) -> int:
        return sum(e.frames for e in self.episodes)


@dataclass(frozen=True)
class IngestOptions:
    force: bool = False
    strict: bool = False  # a damaged recording (read up to its damage otherwise) is an error
    #: False: always read the images in a second pass (the reference the single pass is tested against; see onepass).
    single_pass: bool = True
