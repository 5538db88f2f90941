"""Where the real recordings from other projects are (``../shared/data/real``, see its README).

One place finds the folder for every test: ``TAPVLA_REAL_DATA`` names it, else it is
``shared/data/real`` beside the checkout. A test that needs a file calls :func:`real_file`
(or uses the ``real_data`` fixture): when the file is absent the test is skipped, saying
where it looked, unless ``TAPVLA_REQUIRE_REAL_DATA=1`` (as ``.ci/run`` sets where the folder
is provided), when it fails instead, so that CI cannot pass with the real-data checks unrun.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

#: The default place: ``<checkout>/../shared/data/real``.
DEFAULT = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"


def real_data_dir() -> Path:
    """The folder of the real recordings (it may be missing)."""
    named = os.environ.get("TAPVLA_REAL_DATA")
    return Path(named) if named else DEFAULT


def required() -> bool:
    return os.environ.get("TAPVLA_REQUIRE_REAL_DATA") == "1"


def missing(what: Path) -> None:
    """Skip the running test for lack of ``what``, or fail it when real data is required."""
    why = (f"{what} not present (real recordings from other projects, see ../shared/data/real/README.md; "
           "TAPVLA_REAL_DATA names another folder)")
    if required():
        pytest.fail(f"TAPVLA_REQUIRE_REAL_DATA=1 but {why}")
    pytest.skip(why)


def real_file(name: str = "") -> Path:
    """``name`` in the real-data folder (the folder itself for ``""``); skips or fails when absent."""
    path = real_data_dir() / name if name else real_data_dir()
    if not path.exists():
        missing(path)
    return path
