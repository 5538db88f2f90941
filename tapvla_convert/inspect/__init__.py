"""Inspect: what a recording holds (:mod:`.report`), and a draft rig config from it (:mod:`.scaffold`)."""

from tapvla_convert.inspect.report import Gap, InspectReport, TopicReport, format_report, inspect_recording
from tapvla_convert.inspect.scaffold import FILL, scaffold_blanks, scaffold_config, view_name, write_scaffold

__all__ = [
    "FILL",
    "Gap",
    "InspectReport",
    "TopicReport",
    "format_report",
    "inspect_recording",
    "scaffold_blanks",
    "scaffold_config",
    "view_name",
    "write_scaffold",
]
