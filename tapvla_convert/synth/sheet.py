"""Contact sheet of synthetic recordings: one row per recording, every camera with the
ground-truth sensor grid drawn, then both tactile images."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from tapvla_convert.synth.recorder import RecordingSummary

ROW_HEIGHT = 240
_FONT = cv2.FONT_HERSHEY_SIMPLEX


def _fit(img: np.ndarray, height: int) -> np.ndarray:
    scale = height / img.shape[0]
    return cv2.resize(img, (int(round(img.shape[1] * scale)), height), interpolation=cv2.INTER_AREA)


def _label(img: np.ndarray, text: str) -> np.ndarray:
    out = img.copy()
    cv2.rectangle(out, (0, 0), (min(out.shape[1], 9 * len(text) + 10), 22), (0, 0, 0), -1)
    cv2.putText(out, text, (5, 16), _FONT, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def contact_sheet(summaries: list[RecordingSummary], path: Path) -> Path:
    """Write a PNG with one row per recording (recorded with ``snapshot=True``)."""
    rows = []
    for s in summaries:
        if not s.snapshot:
            raise ValueError(f"recording {s.path} was made without a snapshot")
        tiles = []
        for name, img in s.snapshot.items():
            tiles.append(_label(_fit(img, ROW_HEIGHT), name))
        row = np.concatenate(tiles, axis=1)
        rows.append(_title(row, f"{s.task} / {s.variant}  (seed {s.seed})"))
    width = max(r.shape[1] for r in rows)
    sheet = np.concatenate([np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0))) for r in rows], axis=0)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    return path


def _title(row: np.ndarray, text: str) -> np.ndarray:
    bar = np.full((26, row.shape[1], 3), 255, np.uint8)
    cv2.putText(bar, text, (6, 19), _FONT, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([bar, row], axis=0)
