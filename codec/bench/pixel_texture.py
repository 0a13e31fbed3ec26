"""Raw texture updating by pixels: the shape-normalised face texture sent every frame as an image.

Why: this is the paper's "direct texture updating" baseline. It answers "what if the model only
supplied the geometry and the face's pixels were simply sent?" - the face texture, warped onto the
model's mean shape (the texture grid, about 60 x 84 px on carphone), is coded per frame as a still
image (JPEG or WebP through OpenCV), beside the same pose + b_s stream SADM sends. The decoder
decodes the image, turns it into a texture vector and warps and pastes it exactly as SADM does
(`render_texture` is `FaceModel.render` with the given texture vector in place of the PCA
reconstruction of the predicted b_g).

Closed loop: the encoder samples each frame's texture on the mesh of the *decoded* pose and b_s (it
knows them: the bitstream's reconstruction), so the decoder's warp puts every pixel back where it
was taken from; what is lost is the image codec's error and the resampling.

What is counted (bytes, all of them on disk):

* the pose + b_s stream: a normal ``.sadm`` stream without the texture layer;
* the image stream (``.pxt``, format below): per frame the image codec's entropy-coded data and a
  length prefix. The parts of each image file that are the same in every frame are sent ONCE at the
  start: for JPEG the tables and frame/scan headers up to the scan data (about 600 bytes at 60 x 84,
  the way RTP/JPEG, RFC 2435, avoids resending them) and the end-of-image marker; for WebP the
  20-byte RIFF/"VP8 " wrapper, which the receiver rebuilds from the length (as the RTP VP8 payload
  format, RFC 7741, carries bare VP8 frames). Charging 600 bytes of repeated tables per frame would
  make the baseline look ~3x worse than it is. If a frame's constant part differed (it does not with
  OpenCV's fixed tables), whole files are sent instead (``mode`` 0).

``.pxt`` layout: ``b"SPXT"``, version (1 byte), format (0 JPEG, 1 WebP), mode (0 whole files, 1
shared header), LEB128 frame count, LEB128 shared-header length, the shared header, then per frame
a LEB128 length and that many bytes.

Units: bytes unless named bits; image quality on OpenCV's 0..100 (JPEG) / 1..100 (WebP) scale.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from fractions import Fraction

import cv2
import numpy as np

from bitstream.errors import BitstreamError
from bitstream.varint import decode_varint, encode_varint
from codec.decoder import decode_bytes
from codec.encoder import EncoderSettings, analyse_frames, encode_parameters
from codec.errors import SadmError
from codec.model.compose import compose_background, paste_face
from codec.model.face_model import FaceModel
from codec.parameters import split_vectors
from codec.wire import WireModel

MAGIC = b"SPXT"
VERSION = 1
#: Image formats: name -> (format code in the stream, OpenCV extension, OpenCV quality flag).
FORMATS = {
    "jpeg": (0, ".jpg", cv2.IMWRITE_JPEG_QUALITY),
    "webp": (1, ".webp", cv2.IMWRITE_WEBP_QUALITY),
}
#: Quality of the pose + b_s stream beside the images (the codec's default, as SADM uses it).
DEFAULT_SHAPE_QUALITY = 50
MODE_WHOLE, MODE_SHARED = 0, 1
_JPEG_EOI = b"\xff\xd9"
#: JPEG markers that stand alone (no length field): SOI, EOI, RST0-7, TEM.
_STANDALONE = {0xD8, 0xD9, 0x01, *range(0xD0, 0xD8)}


# ------------------------------------------------------------------------------ texture <-> image
def texture_image(model: FaceModel, g: np.ndarray) -> np.ndarray:
    """The texture vector ``g`` as an 8-bit BGR image on the texture grid (what the image codec sees).

    Outside the mesh the grid is edge-filled (`TextureSpace.to_image`), so the image codec meets no
    hard black border to spend bits on. BGR because OpenCV's encoders take BGR and do their own
    YCbCr 4:2:0 conversion (our texture's chroma is half-resolution already).
    """
    ycc = np.clip(np.rint(model.texture.space.to_image(g)), 0, 255).astype(np.uint8)
    return cv2.cvtColor(ycc, cv2.COLOR_YCrCb2BGR)


def texture_from_image(model: FaceModel, bgr: np.ndarray) -> np.ndarray:
    """Texture vector (float32, ``space.size``) of a decoded texture-grid BGR image.

    Inverse of `texture_image` up to rounding: luma is read at the mesh pixels, chroma is averaged
    down to the half-resolution grid the texture vector keeps it on.
    """
    space = model.texture.space
    expected = (space.layout.height, space.layout.width)
    if bgr is None or bgr.shape[:2] != expected:
        got = None if bgr is None else bgr.shape[:2]
        raise SadmError(f"texture image is {got}, the model's texture grid is {expected}")
    ycc = cv2.cvtColor(bgr, cv2.COLOR_BGR2YCrCb).astype(np.float32)
    luma = ycc[..., 0][space.luma.mask]
    h, w = expected
    small = cv2.resize(ycc[..., 1:], (w // 2, h // 2), interpolation=cv2.INTER_AREA)
    chroma = small[space.chroma.mask]
    return np.concatenate([luma, chroma[:, 0], chroma[:, 1]]).astype(np.float32)


def render_texture(model: FaceModel, pose: np.ndarray, shape_params: np.ndarray, g: np.ndarray, *,
                   seam: str = "feather", background: str = "layered") -> np.ndarray:
    """The decoded frame (H, W, 3) uint8 YCrCb for a pose, b_s and a given texture VECTOR ``g``.

    `FaceModel.render` step for step, with ``g`` in place of ``texture.reconstruct(b_g)``; so
    ``render_texture(m, p, s, m.texture.reconstruct(b))`` equals ``m.render(p, s, b)`` exactly.
    """
    face = model.face_points(pose, shape_params)
    rgba = np.dstack([model.texture.space.to_image(np.asarray(g, np.float32)), model.texture.space.alpha])
    target = model.frame_mesh.target_points(face, pose)
    canvas = compose_background(model.neutral_frame, model.plate, model.frame_mesh, target, background)
    layout = model.texture.space.layout
    return paste_face(canvas, rgba, layout.points, layout.triangles, face, seam=seam)


# ------------------------------------------------------------------------------ image stream
#: Longest length field: 6 LEB128 bytes (values below 2**42).
_VARINT_BYTES = 6


def _varint(value: int) -> bytes:
    return encode_varint(value, _VARINT_BYTES)


def _read_varint(data: bytes, pos: int) -> tuple[int, int]:
    try:
        return decode_varint(data, pos, _VARINT_BYTES)
    except BitstreamError as exc:
        raise SadmError(f"pixel texture stream: length field at byte {pos}: {exc}") from None


def _jpeg_split(data: bytes) -> tuple[bytes, bytes] | None:
    """(constant header up to the scan data, entropy-coded scan) of a JPEG file; None if unparsable."""
    if data[:2] != b"\xff\xd8" or not data.endswith(_JPEG_EOI):
        return None
    pos = 2
    while pos + 4 <= len(data):
        if data[pos] != 0xFF:
            return None
        marker = data[pos + 1]
        if marker in _STANDALONE:
            pos += 2
            continue
        (length,) = struct.unpack(">H", data[pos + 2 : pos + 4])
        end = pos + 2 + length
        if marker == 0xDA:  # start of scan: everything after its header is entropy-coded data
            return data[:end], data[end : -len(_JPEG_EOI)]
        pos = end
    return None


def _webp_split(data: bytes) -> tuple[bytes, bytes] | None:
    """(b"", bare VP8 frame) of a simple lossy WebP file; None for any other layout (VP8L, VP8X)."""
    if len(data) < 20 or data[:4] != b"RIFF" or data[8:16] != b"WEBPVP8 ":
        return None
    (size,) = struct.unpack("<I", data[16:20])
    if len(data) != 20 + size + (size & 1):
        return None
    return b"", data[20 : 20 + size]


def _webp_join(payload: bytes) -> bytes:
    size = len(payload)
    chunk = b"VP8 " + struct.pack("<I", size) + payload + (b"\x00" if size & 1 else b"")
    return b"RIFF" + struct.pack("<I", 4 + len(chunk)) + b"WEBP" + chunk


def _join(fmt: str, header: bytes, payload: bytes) -> bytes:
    return header + payload + _JPEG_EOI if fmt == "jpeg" else _webp_join(payload)


@dataclass
class ImageStream:
    """A coded image sequence and its byte account."""

    data: bytes  # the whole .pxt stream
    header_bytes: int  # the shared constant part, sent once (0 in whole-file mode)
    frame_bytes: np.ndarray  # (T,) image bytes per frame, length prefix excluded
    framing_bytes: int  # fixed fields + length prefixes


def encode_images(images_bgr: list[np.ndarray], fmt: str, quality: int) -> ImageStream:
    """Code BGR images with OpenCV (``fmt`` 'jpeg' or 'webp' at ``quality``) as one ``.pxt`` stream."""
    if fmt not in FORMATS:
        raise SadmError(f"image format {fmt!r}: choose one of {', '.join(FORMATS)}")
    code, ext, flag = FORMATS[fmt]
    files = []
    for image in images_bgr:
        ok, buf = cv2.imencode(ext, image, [flag, int(quality)])
        if not ok:
            raise SadmError(f"OpenCV could not encode a {fmt} image at quality {quality}")
        files.append(buf.tobytes())
    split = _jpeg_split if fmt == "jpeg" else _webp_split
    parts = [split(f) for f in files]
    shared = (all(p is not None for p in parts) and len({p[0] for p in parts}) == 1
              and all(_join(fmt, p[0], p[1]) == f for p, f in zip(parts, files, strict=True)))
    if shared:
        mode, header, payloads = MODE_SHARED, parts[0][0], [p[1] for p in parts]
    else:
        mode, header, payloads = MODE_WHOLE, b"", files
    out = bytearray(MAGIC + bytes([VERSION, code, mode]) + _varint(len(payloads)) + _varint(len(header)))
    out += header
    for payload in payloads:
        out += _varint(len(payload)) + payload
    frame_bytes = np.array([len(p) for p in payloads], np.int64)
    framing = len(out) - len(header) - int(frame_bytes.sum())
    return ImageStream(data=bytes(out), header_bytes=len(header), frame_bytes=frame_bytes, framing_bytes=framing)


def decode_images(data: bytes) -> tuple[str, list[np.ndarray]]:
    """(format, BGR images) of a ``.pxt`` stream."""
    if data[:4] != MAGIC or len(data) < 7:
        raise SadmError("not a pixel texture stream (no 'SPXT' magic)")
    if data[4] != VERSION:
        raise SadmError(f"pixel texture stream version {data[4]}, this sadm reads {VERSION}")
    names = {code: name for name, (code, _, _) in FORMATS.items()}
    if data[5] not in names or data[6] not in (MODE_WHOLE, MODE_SHARED):
        raise SadmError("pixel texture stream: unknown format or mode")
    fmt, mode = names[data[5]], data[6]
    count, pos = _read_varint(data, 7)
    length, pos = _read_varint(data, pos)
    header, pos = data[pos : pos + length], pos + length
    images = []
    for _ in range(count):
        length, pos = _read_varint(data, pos)
        if pos + length > len(data):
            raise SadmError("pixel texture stream: truncated")
        payload, pos = data[pos : pos + length], pos + length
        file = payload if mode == MODE_WHOLE else _join(fmt, header, payload)
        image = cv2.imdecode(np.frombuffer(file, np.uint8), cv2.IMREAD_COLOR)
        if image is None:
            raise SadmError(f"pixel texture stream: frame {len(images)} is not a decodable {fmt} image")
        images.append(image)
    return fmt, images


# ------------------------------------------------------------------------------ the method
@dataclass
class PixelEncoded:
    """The two streams of one clip and what the sender knows about them."""

    shape_stream: bytes  # .sadm stream of pose + b_s (no texture layer)
    images: ImageStream  # .pxt stream of the texture images
    reconstruction: np.ndarray  # (T, 4 + n_s) decoded pose + b_s, as the receiver will have them
    shape_packet_bytes: int  # bytes of the .sadm stream's packets (without its header and end marker)

    @property
    def total_bytes(self) -> int:
        return len(self.shape_stream) + len(self.images.data)


def encode_clip(wire: WireModel, frames: np.ndarray, landmarks: np.ndarray, found: np.ndarray,
                fps: Fraction | float, fmt: str, quality: int, *, shape_quality: int = DEFAULT_SHAPE_QUALITY,
                values: np.ndarray | None = None) -> PixelEncoded:
    """Code YCrCb frames (T, H, W, 3) with tracked landmarks as pose + b_s stream + texture images.

    ``values``: the (T, 4 + n_s) pose + b_s rows if already computed (`analyse_frames` without the
    texture layer); the stream and the texture sampling use their quantised reconstruction.
    """
    model = wire.model
    if values is None:
        values = analyse_frames(model, frames, landmarks, found, texture=False)
    data, encoded, _ = encode_parameters(wire, values, EncoderSettings(quality=shape_quality, texture=False), fps)
    poses, shapes, _ = split_vectors(model, encoded.reconstruction, texture=False)
    images = [texture_image(model, model.texture.space.sample(frame, model.face_points(pose, shape)))
              for frame, pose, shape in zip(frames, poses, shapes, strict=True)]
    return PixelEncoded(shape_stream=data, images=encode_images(images, fmt, quality),
                        reconstruction=encoded.reconstruction, shape_packet_bytes=encoded.account.packet_bytes)


def decode_clip(wire: WireModel, shape_stream: bytes, image_stream: bytes) -> np.ndarray:
    """Decoded frames (T, H, W, 3) YCrCb: each frame's image -> texture vector -> warp and paste."""
    clip = decode_bytes(shape_stream, wire=wire, where="pixel texture shape stream")
    _, images = decode_images(image_stream)
    if len(images) != len(clip.values):
        raise SadmError(f"pixel texture: {len(images)} images for {len(clip.values)} coded frames")
    poses, shapes, _ = split_vectors(wire.model, clip.values, texture=False)
    return np.stack([render_texture(wire.model, poses[i], shapes[i], texture_from_image(wire.model, images[i]))
                     for i in range(len(images))])
