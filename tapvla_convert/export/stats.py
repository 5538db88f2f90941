"""Feature statistics as LeRobot datasets carry them: min, max, mean, std, count, q01..q99.

Per episode: vectors per dimension over the episode's frames; images per channel over a
sample of frames (``sample_indices``: n ** 0.75 evenly spaced frames, at least 100 or
all, at most 10,000), each downsampled by striding to about 150 px when larger than 300
px, values scaled to [0, 1], shaped (3, 1, 1). Across episodes the stats aggregate as
LeRobot aggregates them: count-weighted means, the parallel variance formula, min of
mins, max of maxes, count-weighted quantiles. Quantiles here are exact (numpy, linear)
where LeRobot 0.4 approximates them with a histogram.
"""

from __future__ import annotations

from typing import Any

import numpy as np

QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}


def sample_indices(n: int) -> list[int]:
    """Frames whose images enter the stats (LeRobot's rule)."""
    wanted = max(min(n, 100), min(int(n ** 0.75), 10_000))
    return np.round(np.linspace(0, n - 1, wanted)).astype(int).tolist()


def downsample(img: np.ndarray) -> np.ndarray:
    """HWC image strided to about 150 px on its longer side when it is 300 px or more."""
    h, w = img.shape[:2]
    if max(h, w) < 300:
        return img
    f = int(w / 150) if w > h else int(h / 150)
    return img[::f, ::f]


def vector_stats(values: np.ndarray) -> dict[str, np.ndarray]:
    """Stats per dimension of ``(N, D)`` values."""
    v = np.asarray(values, dtype=np.float64)
    out = {"min": v.min(axis=0), "max": v.max(axis=0), "mean": v.mean(axis=0), "std": v.std(axis=0),
           "count": np.array([v.shape[0]])}
    for key, q in QUANTILES.items():
        out[key] = np.quantile(v, q, axis=0)
    return out


def _quantile_from_counts(counts: np.ndarray, q: float) -> float:
    """numpy's linear quantile of integer values 0..255 given how often each occurs (exact)."""
    n = int(counts.sum())
    h = (n - 1) * q
    lo, hi = int(np.floor(h)), int(np.ceil(h))
    cum = np.cumsum(counts)
    v_lo = int(np.searchsorted(cum, lo, side="right"))  # value of the lo-th order statistic (0-based)
    v_hi = int(np.searchsorted(cum, hi, side="right"))
    return v_lo + (h - lo) * (v_hi - v_lo)


class ImageStats:
    """:func:`image_stats` of images given one at a time: only each channel's 256-value
    histogram is kept, never the images (an episode's sample is n ** 0.75 frames: 680 full
    images per view for a 10-minute episode at 10 fps)."""

    def __init__(self) -> None:
        self.counts: np.ndarray | None = None
        self.images = 0

    def add(self, image: np.ndarray) -> None:
        small = downsample(image)
        if self.counts is None:
            self.counts = np.zeros((small.shape[-1], 256), dtype=np.int64)
        for c in range(self.counts.shape[0]):
            self.counts[c] += np.bincount(small[..., c].ravel(), minlength=256)
        self.images += 1

    def result(self) -> dict[str, np.ndarray]:
        if self.counts is None:
            raise ValueError("image stats of no image")
        return _stats_from_counts(self.counts, self.images)


def image_stats(images: list[np.ndarray]) -> dict[str, np.ndarray]:
    """Stats per channel of sampled HWC uint8 images, in [0, 1], shaped (C, 1, 1).

    Computed from each channel's 256-value histogram: the same numbers as numpy over the
    pixels (quantiles exact, linear), several times faster than sorting them."""
    acc = ImageStats()
    for img in images:
        acc.add(img)
    return acc.result()


def _stats_from_counts(counts: np.ndarray, images: int) -> dict[str, np.ndarray]:
    values = np.arange(256, dtype=np.float64)
    n = counts.sum(axis=1).astype(np.float64)
    mean = (counts * values).sum(axis=1) / n
    var = (counts * (values[None, :] - mean[:, None]) ** 2).sum(axis=1) / n
    out = {"min": np.array([np.flatnonzero(c)[0] for c in counts], dtype=np.float64),
           "max": np.array([np.flatnonzero(c)[-1] for c in counts], dtype=np.float64),
           "mean": mean, "std": np.sqrt(var)}
    for key, q in QUANTILES.items():
        out[key] = np.array([_quantile_from_counts(c, q) for c in counts])
    out = {k: (v / 255.0).reshape(-1, 1, 1) for k, v in out.items()}
    out["count"] = np.array([images])
    return out


def aggregate(per_episode: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Stats of several episodes combined."""
    counts = np.stack([s["count"] for s in per_episode]).astype(np.float64)
    means = np.stack([s["mean"] for s in per_episode])
    while counts.ndim < means.ndim:
        counts = counts[..., None]
    total = counts.sum(axis=0)
    mean = (means * counts).sum(axis=0) / total
    var = ((np.stack([s["std"] for s in per_episode]) ** 2 + (means - mean) ** 2) * counts).sum(axis=0) / total
    out = {"min": np.min(np.stack([s["min"] for s in per_episode]), axis=0),
           "max": np.max(np.stack([s["max"] for s in per_episode]), axis=0),
           "mean": mean, "std": np.sqrt(var), "count": np.sum([s["count"] for s in per_episode], axis=0)}
    for key in QUANTILES:
        out[key] = (np.stack([s[key] for s in per_episode]) * counts).sum(axis=0) / total
    return out


def to_json(stats: dict[str, dict[str, np.ndarray]]) -> dict[str, dict[str, Any]]:
    return {f: {k: np.asarray(v).tolist() for k, v in s.items()} for f, s in stats.items()}
