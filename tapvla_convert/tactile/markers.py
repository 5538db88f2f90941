"""The marker-tracking reference: not part of the method, the independent judge of the dense flow.

:func:`detect_markers` finds the gel's markers (blob centroids), :func:`track_markers` follows them
with pyramidal Lucas-Kanade, and :func:`sample_field` reads a dense flow field at those points, so
that the flow study (``bench/flow_study.py``) and the tests can compare the two on real GelSight video.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

def detect_markers(gray: np.ndarray, window_px: int = 21, min_area: int = 20, max_area: int = 250, border_px: int = 3) -> np.ndarray:
    """Centres ``(M, 2)`` (u, v) of the dark markers of a grey gel image, row-major.

    Darkness is ``1 - I / max_window(I)`` (robust to the uneven lighting); blobs of darkness
    > 0.5 with an area in ``[min_area, max_area]`` px that do not touch the image border are
    markers, and each centre is the darkness-weighted centroid over its padded box.
    """
    g = np.asarray(gray, dtype=np.float32)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (window_px, window_px))
    dark = np.clip(1.0 - g / np.maximum(cv2.dilate(g, kernel), 1.0), 0.0, 1.0)
    n, labels, stats, _ = cv2.connectedComponentsWithStats((dark > 0.5).astype(np.uint8))
    h, w = g.shape
    out = []
    for i in range(1, n):
        x, y, bw, bh, area = stats[i]
        if not min_area <= area <= max_area:
            continue
        u0, v0, u1, v1 = x - border_px, y - border_px, x + bw + border_px, y + bh + border_px
        if u0 < 0 or v0 < 0 or u1 > w or v1 > h:
            continue
        win = dark[v0:v1, u0:u1] * (dark[v0:v1, u0:u1] > 0.15)
        vv, uu = np.mgrid[v0:v1, u0:u1]
        out.append(((win * uu).sum() / win.sum(), (win * vv).sum() / win.sum()))
    pts = np.asarray(out, dtype=np.float64).reshape(-1, 2)
    return pts[np.lexsort((pts[:, 0], pts[:, 1]))]


def track_markers(
    frames_gray: Sequence[np.ndarray], rest_px: np.ndarray, window_px: int = 21, levels: int = 3, max_fb_px: float = 0.5, margin_px: float = 6.0
) -> tuple[np.ndarray, np.ndarray]:
    """Track markers from their positions in ``frames_gray[0]`` through the frames (pyramidal Lucas-Kanade).

    Frame-to-frame LK with a forward-backward check; a track that fails (LK status, a
    forward-backward error over ``max_fb_px`` or leaving the image by ``margin_px``) stays
    invalid from then on. Returns positions ``(T, M, 2)`` and validity ``(T, M)``.
    """
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 0.001)
    lk = {"winSize": (window_px, window_px), "maxLevel": levels, "criteria": criteria}
    pos = np.asarray(rest_px, dtype=np.float32).reshape(-1, 1, 2)
    positions, valid = [pos[:, 0].astype(np.float64)], [np.ones(len(pos), dtype=bool)]
    alive = valid[0].copy()
    for prev, cur in zip(frames_gray[:-1], frames_gray[1:]):
        nxt, st, _ = cv2.calcOpticalFlowPyrLK(prev, cur, pos, None, **lk)
        back, st_b, _ = cv2.calcOpticalFlowPyrLK(cur, prev, nxt, None, **lk)
        fb = np.linalg.norm(back[:, 0] - pos[:, 0], axis=1)
        h, w = cur.shape[:2]
        inside = (nxt[:, 0, 0] >= margin_px) & (nxt[:, 0, 0] <= w - 1 - margin_px)
        inside &= (nxt[:, 0, 1] >= margin_px) & (nxt[:, 0, 1] <= h - 1 - margin_px)
        alive &= (st[:, 0] == 1) & (st_b[:, 0] == 1) & (fb <= max_fb_px) & inside
        pos = nxt
        positions.append(pos[:, 0].astype(np.float64))
        valid.append(alive.copy())
    return np.stack(positions), np.stack(valid)


def sample_field(field: np.ndarray, points_px: np.ndarray) -> np.ndarray:
    """Bilinear samples ``(M, 2)`` of a dense ``(H, W, 2)`` field at pixel positions ``(M, 2)`` (u, v)."""
    pts = np.asarray(points_px, dtype=np.float32).reshape(1, -1, 2)
    out = cv2.remap(np.ascontiguousarray(field, dtype=np.float32), pts[..., 0], pts[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(-1, 2).astype(np.float64)
