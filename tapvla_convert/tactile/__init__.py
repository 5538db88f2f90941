"""The tactile signal: the shear field, its pooling and the base-image reset (:mod:`.shear`), shared by
ingest and the live annotator; and the marker-tracking reference that judges the flow (:mod:`.markers`)."""

from tapvla_convert.tactile.markers import detect_markers, sample_field, track_markers
from tapvla_convert.tactile.shear import (
    CHANNEL_ORDERS,
    DEFAULT_SCALES,
    METHODS,
    BaseTracker,
    ShearEstimator,
    ShearStep,
    flow_scale,
    pooled_shear,
    shear_field,
    to_gray,
)

__all__ = [
    "CHANNEL_ORDERS",
    "DEFAULT_SCALES",
    "METHODS",
    "BaseTracker",
    "ShearEstimator",
    "ShearStep",
    "detect_markers",
    "flow_scale",
    "pooled_shear",
    "sample_field",
    "shear_field",
    "to_gray",
    "track_markers",
]
