"""The compact model's pixels: images as one greyscale JPEG plane per channel (iterated to a fixed
point, PNG as the fallback), and the mean texture by LOCO-I median prediction in the reference grid
(exact integer arithmetic, so both ends predict alike)."""

from __future__ import annotations

import struct

import cv2
import numpy as np

from codec.errors import SadmError
from codec.model.compact_format import PLANE_JPEG, PLANE_PNG
from codec.model.texture import TextureSpace

# ----------------------------------------------------------------------------------------------
# Images: one greyscale plane per channel, JPEG iterated to a fixed point, PNG as the fallback


def encode_image(image: np.ndarray, luma_quality: int, chroma_quality: int, iterations: int) -> bytes:
    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise SadmError("compact model: frames must be (H, W, 3) uint8")
    out = bytearray()
    for channel in range(3):
        quality = luma_quality if channel == 0 else chroma_quality
        kind, data = _encode_plane(np.ascontiguousarray(image[..., channel]), quality, iterations)
        out += bytes([kind]) + struct.pack("<I", len(data)) + data
    return bytes(out)


def _encode_plane(plane: np.ndarray, quality: int, iterations: int) -> tuple[int, bytes]:
    h, w = plane.shape
    current = plane
    for _ in range(iterations):
        ok, buf = cv2.imencode(".jpg", current, [cv2.IMWRITE_JPEG_QUALITY, quality, cv2.IMWRITE_JPEG_OPTIMIZE, 1,
                                                 cv2.IMWRITE_JPEG_PROGRESSIVE, 0])
        if not ok:
            break
        data = _strip_jpeg(buf.tobytes())
        decoded = _decode_plane(PLANE_JPEG, data, h, w, "compact model")
        if np.array_equal(decoded, current):
            return PLANE_JPEG, data
        current = decoded
    # No fixed point: store the ORIGINAL plane losslessly (a second pass then decides the same way).
    ok, buf = cv2.imencode(".png", plane, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    if not ok:
        raise SadmError("compact model: could not encode an image plane")
    return PLANE_PNG, buf.tobytes()


def _strip_jpeg(data: bytes) -> bytes:
    """Drop APPn and COM segments (the JFIF header: a decoder needs none of it for one grey plane)."""
    out, pos = bytearray(data[:2]), 2
    while pos + 4 <= len(data) and data[pos] == 0xFF:
        marker = data[pos + 1]
        length = int.from_bytes(data[pos + 2 : pos + 4], "big")
        if marker == 0xDA:
            break
        if not (0xE0 <= marker <= 0xEF or marker == 0xFE):
            out += data[pos : pos + 2 + length]
        pos += 2 + length
    return bytes(out + data[pos:])


def _check_jpeg(data: bytes, h: int, w: int) -> None:
    """Baseline, 8-bit, one component, exactly (h, w): checked on the markers before decoding."""
    if data[:2] != b"\xff\xd8":
        raise SadmError("not a JPEG image")
    pos, size = 2, None
    while pos + 4 <= len(data):
        if data[pos] != 0xFF:
            raise SadmError("bad JPEG marker")
        marker = data[pos + 1]
        if marker == 0xFF:
            pos += 1
            continue
        if marker in (0x01, 0xD8, 0xD9) or 0xD0 <= marker <= 0xD7:
            raise SadmError("unexpected JPEG marker")
        length = int.from_bytes(data[pos + 2 : pos + 4], "big")
        if length < 2 or pos + 2 + length > len(data):
            raise SadmError("truncated JPEG segment")
        segment = data[pos + 4 : pos + 2 + length]
        if marker in (0xC0, 0xC1):
            if size is not None or len(segment) != 9:
                raise SadmError("bad JPEG frame header")
            size = (segment[0], int.from_bytes(segment[1:3], "big"), int.from_bytes(segment[3:5], "big"), segment[5])
            if size != (8, h, w, 1):
                raise SadmError(f"JPEG plane is {size[2]}x{size[1]}, {size[3]} component(s); expected {w}x{h}, 1")
        elif 0xC2 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            raise SadmError("only baseline JPEG planes are read")
        elif marker == 0xDA:
            if size is None:
                raise SadmError("JPEG scan before its frame header")
            return
        pos += 2 + length
    raise SadmError("truncated JPEG image")


def _check_png(data: bytes, h: int, w: int) -> None:
    if len(data) < 33 or data[:8] != b"\x89PNG\r\n\x1a\n" or data[12:16] != b"IHDR":
        raise SadmError("not a PNG image")
    width, height = struct.unpack(">II", data[16:24])
    if (width, height, data[24], data[25], data[28]) != (w, h, 8, 0, 0):
        raise SadmError(f"PNG plane is {width}x{height}; expected 8-bit grey {w}x{h}, not interlaced")


def _decode_plane(kind: int, data: bytes, h: int, w: int, where: str) -> np.ndarray:
    try:
        if kind == PLANE_JPEG:
            _check_jpeg(data, h, w)
        elif kind == PLANE_PNG:
            _check_png(data, h, w)
        else:
            raise SadmError(f"unknown image plane kind {kind}")
    except SadmError as exc:
        raise SadmError(f"{where}: {exc}") from None
    try:
        plane = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
    except cv2.error:
        plane = None
    if plane is None or plane.shape != (h, w) or plane.dtype != np.uint8:
        raise SadmError(f"{where}: an image plane does not decode")
    return plane


def decode_image(payload: bytes, h: int, w: int, where: str) -> np.ndarray:
    planes, pos = [], 0
    for _ in range(3):
        if pos + 5 > len(payload):
            raise SadmError(f"{where}: truncated image plane")
        kind = payload[pos]
        (length,) = struct.unpack_from("<I", payload, pos + 1)
        pos += 5
        if length > len(payload) - pos:
            raise SadmError(f"{where}: image plane of {length} bytes overruns its section")
        planes.append(_decode_plane(kind, payload[pos : pos + length], h, w, where))
        pos += length
    if pos != len(payload):
        raise SadmError(f"{where}: {len(payload) - pos} stray bytes after the image planes")
    return np.ascontiguousarray(np.dstack(planes))


# ----------------------------------------------------------------------------------------------
# The mean texture: LOCO-I median prediction in the reference grid (exact integer arithmetic)


def texture_masks(space: TextureSpace) -> list[np.ndarray]:
    """The masks of the texture vector's three parts, in vector order: luma, Cr, Cb."""
    return [space.luma.mask, space.chroma.mask, space.chroma.mask]


def med_encode(values: np.ndarray, masks: list[np.ndarray]) -> np.ndarray:
    """Prediction residuals of a texture vector of ints, plane by plane (see `med_decode`)."""
    out, start = [], 0
    for mask in masks:
        count = int(mask.sum())
        grid = np.zeros(mask.shape, np.int64)
        grid[mask] = values[start : start + count]
        out.append(values[start : start + count] - _med_predict(grid, mask)[mask])
        start += count
    return np.concatenate(out)


def _med_predict(grid: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Per-pixel prediction from the causal neighbours inside the mask (vectorised twin of the loop)."""
    def shifted(a: np.ndarray, dy: int, dx: int, fill: float) -> np.ndarray:
        out = np.full_like(a, fill)
        out[dy:, dx:] = a[: a.shape[0] - dy, : a.shape[1] - dx]
        return out

    a, b, c = shifted(grid, 0, 1, 0), shifted(grid, 1, 0, 0), shifted(grid, 1, 1, 0)
    has_a, has_b, has_c = shifted(mask, 0, 1, False), shifted(mask, 1, 0, False), shifted(mask, 1, 1, False)
    inside = grid[mask]
    last = np.zeros(mask.shape, np.int64)
    last[mask] = np.concatenate([[0], inside[:-1]])
    low, high = np.minimum(a, b), np.maximum(a, b)
    med = np.where(c >= high, low, np.where(c <= low, high, a + b - c))
    return np.where(has_a & has_b & has_c, med,
                    np.where(has_a & has_b, (a + b) // 2, np.where(has_a, a, np.where(has_b, b, last))))


def med_decode(residuals: np.ndarray, masks: list[np.ndarray]) -> np.ndarray:
    """The texture vector of ints from its residuals (the sequential decoder of `_med_predict`)."""
    values = np.empty(len(residuals), np.int64)
    res = residuals.tolist()
    k = 0
    for mask in masks:
        h, w = mask.shape
        inside = mask.tolist()
        grid = [[0] * w for _ in range(h)]
        last = 0
        for y in range(h):
            row, up, inside_row = grid[y], grid[y - 1] if y else None, inside[y]
            inside_up = inside[y - 1] if y else None
            for x in range(w):
                if not inside_row[x]:
                    continue
                has_a = x > 0 and inside_row[x - 1]
                has_b = y > 0 and inside_up[x]
                if has_a and has_b:
                    a, b = row[x - 1], up[x]
                    if x > 0 and inside_up[x - 1]:
                        c = up[x - 1]
                        low, high = (a, b) if a < b else (b, a)
                        pred = low if c >= high else high if c <= low else a + b - c
                    else:
                        pred = (a + b) // 2
                elif has_a:
                    pred = row[x - 1]
                elif has_b:
                    pred = up[x]
                else:
                    pred = last
                last = row[x] = pred + res[k]
                values[k] = last
                k += 1
    return values
