"""Export: a workspace -> a LeRobot dataset (v3.0 or v2.1), the annotated views encoded once."""

from tapvla_convert.export.dataset import (
    DEFAULT_VIDEO,
    ExportSummary,
    FORMATS,
    UNITS_DIR,
    export_dataset,
)

__all__ = [
    "DEFAULT_VIDEO",
    "ExportSummary",
    "FORMATS",
    "UNITS_DIR",
    "export_dataset",
]
