"""Ingest: recordings -> synchronised episodes with tactile shear fields in the workspace.

The stage's modules, in the order data flows through them:

- :mod:`.streams`: the streams the config names, checked against the recording; a message -> stamp and value;
- :mod:`.sync`: the frame grid and each stream's selection on it (policies, tolerances, flawed stamps);
- :mod:`.plan`: the grid, the selections and the stale frames -> episodes;
- :mod:`.recording`: the unit, one recording through its passes into the workspace;
- :mod:`.onepass`: the single pass that writes a clean recording while its stamps are first read;
- :mod:`.episode_files`, :mod:`.frames_table`: what is written per episode;
- :mod:`.results`: what the unit reports; :mod:`.job`: many recordings, found, named, checked, run.
"""

from tapvla_convert.ingest.job import ingest_job, iter_recordings, preflight, recording_ids
from tapvla_convert.ingest.plan import episode_id
from tapvla_convert.ingest.recording import STAGE, ingest_recording, params_key
from tapvla_convert.ingest.results import EpisodeResult, IngestOptions, RecordingResult, Timings
from tapvla_convert.ingest.streams import Stream, streams_of

__all__ = [
    "STAGE",
    "EpisodeResult",
    "IngestOptions",
    "RecordingResult",
    "Stream",
    "Timings",
    "episode_id",
    "ingest_job",
    "ingest_recording",
    "iter_recordings",
    "params_key",
    "preflight",
    "recording_ids",
    "streams_of",
]
