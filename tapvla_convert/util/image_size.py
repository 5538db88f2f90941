"""The pixel size of an encoded image from its header alone (JPEG start-of-frame, PNG IHDR), without decoding it.

Ingest checks every image a frame uses for a size change, and inspect samples a few per
topic; decoding each JPEG only for its size would cost as much as the rest of ingest.
"""

from __future__ import annotations

_PNG = b"\x89PNG\r\n\x1a\n"
#: JPEG markers without a length field: SOI, TEM and the restart markers.
_STANDALONE = {0xD8, 0x01, *range(0xD0, 0xD8)}
#: Start-of-frame markers (C0-CF but DHT C4, JPG C8, DAC CC): precision, height, width follow the length.
_SOF = set(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}


def encoded_size(data: bytes) -> tuple[int, int] | None:
    """``(width, height)`` of a JPEG or PNG image; ``None`` for other encodings or a header that does not parse."""
    if data[:8] == _PNG and len(data) >= 24:
        return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    if data[:2] != b"\xff\xd8":
        return None
    i = 2
    while i + 9 <= len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte before a marker
            i += 1
        elif marker in _SOF:
            return int.from_bytes(data[i + 7:i + 9], "big"), int.from_bytes(data[i + 5:i + 7], "big")
        elif marker in _STANDALONE:
            i += 2
        else:
            i += 2 + int.from_bytes(data[i + 2:i + 4], "big")
    return None
