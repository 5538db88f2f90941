"""tapvla-convert: visuo-tactile recordings to TAP-VLA annotated LeRobot datasets."""

__version__ = "0.1.0"
