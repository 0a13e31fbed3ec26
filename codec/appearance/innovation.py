"""The innovation codec: a texture-space residual coded as a small YUV 4:2:0 picture.

An innovation is the part of one frame's shape-normalised texture the current texture basis cannot
represent (a vector in `codec.texture.TextureSpace` layout, grey levels: luma at the mesh pixels of
the reference grid, then Cr and Cb at half resolution). Both ends add each decoded innovation to
their basis, so they must hold the SAME numbers: `InnovationCodec.decode` returns integer levels
(int16, one per texture-vector entry) from a decoder whose output is exactly specified (AV1 by
default, see `codec.appearance.image_codecs`), and `InnovationCodec.residual` scales them by the
power-of-two gain, exactly, to float32 grey levels.

Mapping (encoder side, need not be bit-exact): each sample becomes ``128 + gain * residual``,
rounded and clipped to 0..255, on the luma plane (the grid, padded to the codec's minimum) and the
Cb and Cr planes (half size). Pixels outside the mesh and the padding are filled smoothly from the
mesh's edge towards the residual's local mean (`smooth_fill`), so that the codec meets no step at
the mesh's edge (on carphone and single_face a flat fill at 128 turned out to cost no more: the
residual is near zero at the edge); the decoder reads only the mesh's pixels.

Bounds: the decoder refuses, with `InnovationError` (a `SadmError`), a payload over `max_bytes`
(the raw planes' size plus `MAX_OVERHEAD_BYTES`), a header or payload the codec's parser rejects,
any declared picture size other than the grid's, and any library failure; it never crashes.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from codec.appearance.bitreader import HeaderError
from codec.appearance.image_codecs import CodecError, PlaneCodec, Planes, codec_named
from codec.errors import SadmError
from codec.model.texture import TextureSpace

#: Grey level that codes a zero residual.
OFFSET = 128
#: The codec chosen by ``python3 -m tools.innovation_study --settings`` (payload bytes against texture
#: PSNR on the held-out residuals of carphone, 60 x 82 grid, and single_face, 184 x 248): at payloads of
#: at most 600 bytes HEVC needs -1.4% and +17.6% the bytes of AV1 (and an 80-byte header against 15),
#: WebP +40% and +146%, JPEG +93% (carphone; no overlap on single_face). AV1 decoding is exactly specified.
DEFAULT_CODEC = "av1"
#: AV1 CRF. In the study's oracle, at 2-8 kbit/s of innovations the best face PSNR came from CRF 50-60
#: with an innovation every 4 to 16 frames (carphone: 30.2 dB at 5.1 kbit/s with CRF 56 every 8 frames,
#: against 27.8 dB with the true b_g; single_face: 37.4 dB at 6.1 kbit/s with CRF 56 every 4, against 36.4).
DEFAULT_QUALITY = 56
#: Residual grey levels per coded level. Gain 2 saved 12% of the bytes on single_face's small residuals
#: but cost 28% on carphone's, which it clips (|residual| reaches 160 levels there); gain 0.5 cost 5-12%.
DEFAULT_GAIN = 1.0
#: Gains allowed: powers of two, so that dividing the integer levels by them is exact in float32.
GAINS = (0.25, 0.5, 1.0, 2.0, 4.0)
#: Outside the mesh: "smooth" (`smooth_fill`) or "flat" (zero residual, grey level 128). Measured
#: (``--settings``), the two cost the same bytes to within 1.6% on both clips.
FILLS = ("smooth", "flat")
DEFAULT_FILL = "smooth"
#: Bytes a payload may exceed the raw 8-bit planes by before the decoder refuses it.
MAX_OVERHEAD_BYTES = 1024


class InnovationError(SadmError):
    """An innovation the decoder refuses (oversize, garbage, wrong picture size, codec failure)."""


@dataclass(frozen=True)
class PlaneLayout:
    """Where the texture vector's samples sit in the coded planes: the luma grid (``height`` x
    ``width``) in the top-left corner of a ``coded_height`` x ``coded_width`` picture, chroma at half."""

    height: int
    width: int
    coded_height: int
    coded_width: int

    @classmethod
    def of(cls, space: TextureSpace, *, minimum: int = 16) -> PlaneLayout:
        """The texture grid padded to even sizes of at least ``minimum`` pixels."""
        h, w = space.layout.height, space.layout.width
        if h % 2 or w % 2:
            raise ValueError(f"texture grid {w}x{h} is not of even size, so 4:2:0 chroma does not fit")
        return cls(h, w, max(h + (h & 1), minimum), max(w + (w & 1), minimum))

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the coded luma picture, pixels."""
        return self.coded_width, self.coded_height

    @property
    def raw_bytes(self) -> int:
        """Bytes of the three uncompressed 8-bit planes."""
        return self.coded_height * self.coded_width * 3 // 2


def smooth_fill(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``values`` (float, 2-D) kept where ``mask`` is True and filled smoothly elsewhere (float32).

    Push-pull: mask-weighted averages on a pyramid of halvings, then from the coarsest level up each
    level's pixels take their own average where they have mask coverage and the upsampled coarser
    fill where they do not (blended by the coverage), so the fill is smooth and tends to the local
    mean of the known values away from the mask.
    """
    weight = mask.astype(np.float32)
    known = np.where(mask, values, 0.0).astype(np.float32)
    levels = [(known, weight)]
    while min(levels[-1][0].shape) > 1:
        sums, cover = levels[-1]
        half = ((sums.shape[1] + 1) // 2, (sums.shape[0] + 1) // 2)
        levels.append((cv2.resize(sums, half, interpolation=cv2.INTER_AREA),
                       cv2.resize(cover, half, interpolation=cv2.INTER_AREA)))
    sums, cover = levels[-1]
    filled = np.divide(sums, cover, out=np.zeros_like(sums), where=cover > 0)
    for sums, cover in reversed(levels[:-1]):
        coarse = cv2.resize(filled, (sums.shape[1], sums.shape[0]), interpolation=cv2.INTER_LINEAR)
        own = np.divide(sums, cover, out=np.zeros_like(sums), where=cover > 0)
        alpha = np.clip(cover, 0.0, 1.0)
        filled = alpha * own + (1.0 - alpha) * coarse
    return np.where(mask, values, filled).astype(np.float32)


class InnovationCodec:
    """Codes texture-space residuals of one `TextureSpace` with one image codec, quality and gain.

    ``header``: the bytes every innovation of this grid and setting shares (the codec's sequence
    header or tables), sent once; `encode` returns the per-innovation payload and `decode` takes it
    back (with ``header``, or another given one that declares the same picture size).
    """

    def __init__(self, space: TextureSpace, *, codec: str = DEFAULT_CODEC, quality: int = DEFAULT_QUALITY,
                 gain: float = DEFAULT_GAIN, fill: str = DEFAULT_FILL, options: dict[str, str] | None = None):
        if gain not in GAINS:
            raise ValueError(f"innovation gain {gain}: choose one of {', '.join(map(str, GAINS))}")
        if fill not in FILLS:
            raise ValueError(f"innovation fill {fill!r}: choose one of {', '.join(FILLS)}")
        self.space = space
        self.codec: PlaneCodec = codec_named(codec)
        self.codec.check_quality(quality)
        self.quality = quality
        self.gain = float(gain)
        self.fill = fill
        self.options = {**self.codec.options, **(options or {})}
        self.layout = PlaneLayout.of(space)
        self.max_bytes = self.layout.raw_bytes + MAX_OVERHEAD_BYTES
        self._header: bytes | None = None

    # ------------------------------------------------------------------ texture vector <-> planes
    def to_planes(self, residual: np.ndarray) -> Planes:
        """The coded picture of a residual (``space.size`` grey levels): Y, Cb, Cr uint8 planes."""
        residual = np.asarray(residual, np.float64)
        space, layout = self.space, self.layout
        if residual.shape != (space.size,):
            raise ValueError(f"residual has shape {residual.shape}, the texture space {(space.size,)}")
        n_luma, n_chroma = space.n_luma, space.n_chroma
        parts = (residual[:n_luma], residual[n_luma + n_chroma :], residual[n_luma : n_luma + n_chroma])
        masks = (space.luma.mask, space.chroma.mask, space.chroma.mask)
        shapes = ((layout.coded_height, layout.coded_width),) + ((layout.coded_height // 2,
                                                                  layout.coded_width // 2),) * 2
        planes = []
        for values, mask, shape in zip(parts, masks, shapes, strict=True):
            grid = np.zeros(shape)
            inside = np.zeros(shape, bool)
            inside[: mask.shape[0], : mask.shape[1]] = mask
            grid[inside] = values * self.gain
            filled = smooth_fill(grid, inside) if self.fill == "smooth" else grid
            planes.append(np.clip(np.rint(OFFSET + filled), 0, 255).astype(np.uint8))
        return planes[0], planes[1], planes[2]

    def levels_of(self, planes: Planes) -> np.ndarray:
        """The integer levels (int16, ``space.size``, texture-vector order) the planes hold at the mesh."""
        space = self.space
        h, w = space.luma.mask.shape
        ch, cw = space.chroma.mask.shape
        y, cb, cr = planes
        return np.concatenate([y[:h, :w][space.luma.mask], cr[:ch, :cw][space.chroma.mask],
                               cb[:ch, :cw][space.chroma.mask]]).astype(np.int16) - OFFSET

    def residual(self, levels: np.ndarray) -> np.ndarray:
        """Grey levels (float32) of decoded integer levels: ``levels / gain``, exact (power-of-two gain)."""
        return (np.asarray(levels, np.float32) / np.float32(self.gain)).astype(np.float32)

    # ------------------------------------------------------------------ bytes
    @property
    def header(self) -> bytes:
        """The shared header of this grid and setting (made once, from a flat picture)."""
        if self._header is None:
            self._header, _ = self._split(self._encode(np.zeros(self.space.size)))
        return self._header

    def _split(self, data: bytes) -> tuple[bytes, bytes]:
        try:
            return self.codec.split(data)
        except HeaderError as exc:
            raise InnovationError(f"{self.codec.name} encoder output could not be split: {exc}") from None

    def _encode(self, residual: np.ndarray) -> bytes:
        try:
            return self.codec.encode(self.to_planes(residual), self.quality, self.options)
        except CodecError as exc:
            raise InnovationError(f"{self.codec.name} innovation: {exc}") from None

    def encode(self, residual: np.ndarray) -> bytes:
        """The payload of one innovation (the shared `header` not included)."""
        header, payload = self._split(self._encode(residual))
        if header != self.header:
            raise InnovationError(f"{self.codec.name} wrote a header unlike this setting's shared one")
        if len(payload) > self.max_bytes:
            raise InnovationError(f"innovation of {len(payload)} bytes is over the {self.max_bytes}-byte bound; "
                                  "code it at a lower quality")
        return payload

    def decode(self, payload: bytes, header: bytes | None = None) -> np.ndarray:
        """Integer levels (int16, ``space.size``) of a payload, identical on every machine.

        A receiver passes the ``header`` it was sent once (without one, this setting's own is made by
        running the encoder, which a receiver need not have). Refuses with `InnovationError` (never
        another exception) anything but a payload of at most `max_bytes` whose header declares the
        grid's coded size.
        """
        payload = bytes(payload)
        header = self.header if header is None else bytes(header)
        name = self.codec.name
        if len(payload) > self.max_bytes or len(header) > self.max_bytes:
            raise InnovationError(f"innovation of {len(payload)} bytes (header {len(header)}): the bound is "
                                  f"{self.max_bytes} bytes for a {self.layout.coded_width}x"
                                  f"{self.layout.coded_height} grid")
        if not payload:
            raise InnovationError("empty innovation payload")
        try:
            size = self.codec.declared_size(header, payload)
        except (ValueError, IndexError) as exc:  # HeaderError is a ValueError
            raise InnovationError(f"{name} innovation: bad header or payload ({exc})") from None
        if size != self.layout.size:
            raise InnovationError(f"{name} innovation declares a {size[0]}x{size[1]} picture; the texture grid "
                                  f"codes as {self.layout.coded_width}x{self.layout.coded_height}")
        try:
            planes = self.codec.decode(header, payload, size)
        except CodecError as exc:
            raise InnovationError(f"{name} innovation: {exc}") from None
        return self.levels_of(planes)
