"""The images of an exported dataset, per variant, frame by frame from the workspace.

Variants (the paper's conditions, all from one workspace):

* ``tap``: the camera views with the shear vectors drawn (the default);
* ``vision``: the clean camera views;
* ``tap+clean``: annotated and clean views side by side as features;
* ``tactile-views``: clean views plus the raw tactile images as extra views;
* ``tactile-features``: clean views plus the raw tactile images resized (64x64) as
  features of their own (for a tactile encoder).

With ``resize`` the views are resized first and the annotation is drawn at the target
size (so thin lines survive a policy's input resize), scaled from the stored segments.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Iterator

import numpy as np

from tapvla_convert.annotate import iter_segments
from tapvla_convert.annotate.drawing import FrameSegments, colormap_lut, draw_at_size
from tapvla_convert.config import RigConfig
from tapvla_convert.errors import ExportError
from tapvla_convert.workspace import Workspace

VARIANTS = ("tap", "vision", "tap+clean", "tactile-views", "tactile-features")


@dataclass(frozen=True)
class View:
    """One image feature: where it comes from, whether it is annotated, and its output size (w, h)."""

    key: str
    kind: str  # "cameras" or "tactile"
    name: str
    annotated: bool
    size: tuple[int, int]
    source_size: tuple[int, int]


_FEATURE_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")


def views_for(cfg: RigConfig, variant: str, source_sizes: dict[tuple[str, str], tuple[int, int]],
              names: dict[str, str] | None = None, resize: tuple[int, int] | None = None,
              tactile_size: tuple[int, int] = (64, 64)) -> list[View]:
    """The image features of ``variant``. ``names`` renames cameras (e.g. onto pi0.5's slots);
    ``resize`` is (height, width) for every camera view; ``source_sizes[(kind, name)]`` = (w, h)."""
    if variant not in VARIANTS:
        raise ExportError(f"unknown variant {variant!r}; use one of {', '.join(VARIANTS)}")
    names = names or {}
    unknown = sorted(set(names) - {c.name for c in cfg.cameras})
    if unknown:
        raise ExportError(f"--camera-name renames unknown camera(s) {', '.join(unknown)}; cameras: "
                          f"{', '.join(c.name for c in cfg.cameras)}")
    for cam, key in names.items():  # a feature name becomes a folder of the dataset (videos/<key>/...)
        if not _FEATURE_NAME.fullmatch(key) or ".." in key:
            raise ExportError(f"--camera-name {cam}={key!r}: a feature name may hold only letters, digits, '_', '-' "
                              "and '.', not '..' (it names a folder of the dataset); choose another")
    views = []
    for cam in cfg.cameras:
        src = source_sizes[("cameras", cam.name)]
        out = (resize[1], resize[0]) if resize else src
        key = f"observation.images.{names.get(cam.name, cam.name)}"
        if variant in ("tap", "tap+clean"):
            views.append(View(key, "cameras", cam.name, True, out, src))
        if variant == "tap+clean":
            views.append(View(f"{key}_clean", "cameras", cam.name, False, out, src))
        if variant in ("vision", "tactile-views", "tactile-features"):
            views.append(View(key, "cameras", cam.name, False, out, src))
    for t in cfg.tactile:
        src = source_sizes[("tactile", t.name)]
        if variant == "tactile-views":
            views.append(View(f"observation.images.tactile_{t.name}", "tactile", t.name, False, src, src))
        elif variant == "tactile-features":
            views.append(View(f"observation.tactile.{t.name}", "tactile", t.name, False, tactile_size, src))
    keys = [v.key for v in views]
    if len(set(keys)) != len(keys):
        raise ExportError(f"two image features would share a name: {sorted(k for k in keys if keys.count(k) > 1)}")
    return views


def render(view: View, image: np.ndarray, segments: FrameSegments | None, lut: np.ndarray) -> np.ndarray:
    """One output image: resized to the view's size, annotated there when asked."""
    return draw_at_size(image, segments if view.annotated else None, lut, view.size)


def episode_images(ws: Workspace, episode_id: str, views: list[View], colormap: str) -> Iterator[dict[str, np.ndarray]]:
    """Per frame, every view's output image (streamed: one frame of every source at a time)."""
    lut = colormap_lut(colormap)
    sources = {(v.kind, v.name) for v in views}
    # Segments streamed beside the images (both in frame order), a batch at a time.
    seg_iters = {name: iter_segments(ws, episode_id, name) for name in sorted({v.name for v in views if v.annotated})}
    iters = {src: ws.iter_images(episode_id, src[0], src[1]) for src in sorted(sources)}
    while True:
        frame: dict[tuple[str, str], tuple[int, np.ndarray]] = {}
        for src, it in iters.items():
            item = next(it, None)
            if item is None:
                return
            frame[src] = item
        indices = {fi for fi, _ in frame.values()}
        if len(indices) != 1:
            raise ExportError(f"episode {episode_id}: image tables are out of step at frames {sorted(indices)}; re-ingest it")
        (k,) = indices
        segs = {}
        for name, sit in seg_iters.items():
            got = next(sit, None)
            if got is None or got[0] != k:
                raise ExportError(f"episode {episode_id}: the annotation of {name} has no segments for frame {k} "
                                     f"(found {'none' if got is None else f'frame {got[0]}'}); run `tapvla annotate "
                                     f"-w {ws.root} --force`")
            segs[name] = got[1]
        yield {v.key: render(v, frame[(v.kind, v.name)][1], segs[v.name] if v.annotated else None, lut) for v in views}
