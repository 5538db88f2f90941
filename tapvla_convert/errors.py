"""One exception root for every error the user can act on.

A message says what was wrong, where (file, topic, frame, field) and what to do.
The CLI prints it without a traceback and exits with the class's ``exit_code``.
"""

from __future__ import annotations


class TapvlaError(Exception):
    """Root of the project's errors. ``exit_code`` is what the CLI exits with."""

    exit_code = 1


class ConfigError(TapvlaError):
    """The rig config (or a file it names) is missing, malformed or inconsistent."""

    exit_code = 2


class CalibrationError(ConfigError):
    """A calibration file (URDF, camera_info, extrinsics) cannot be used."""


class RecordingError(TapvlaError):
    """A recording cannot be read, or lacks what the config asks of it."""

    exit_code = 3


class WorkspaceError(TapvlaError):
    """The workspace is missing, locked, or was made with other inputs."""

    exit_code = 4


class ExportError(TapvlaError):
    """A dataset cannot be written (or would overwrite one without --overwrite)."""

    exit_code = 5


class WorkerLostError(TapvlaError):
    """A unit's worker process (or its node) was lost more times than a unit is retried."""
