"""Annotate: project every frame's shear vectors into every camera view (the stage), draw them
(:mod:`.drawing`), and the same drawing live on the robot (:mod:`.online`)."""

from tapvla_convert.annotate.stage import (
    AnnotateResult,
    SEGMENT_SCHEMA,
    STAGE,
    annotate_job,
    episode_segments,
    frame_inputs,
    geometry_for,
    pooled_of,
    iter_segments,
    read_segments,
    segments_table,
    write_preview_mp4,
    write_preview_sheet,
)

__all__ = [
    "AnnotateResult",
    "SEGMENT_SCHEMA",
    "STAGE",
    "annotate_job",
    "episode_segments",
    "frame_inputs",
    "geometry_for",
    "pooled_of",
    "iter_segments",
    "read_segments",
    "segments_table",
    "write_preview_mp4",
    "write_preview_sheet",
]
