"""The compact on-the-wire form of a trained `FaceModel` (what ``--embed-model`` puts in a stream).

The float model file is a few MB, nearly all of it the texture basis (n x ~45 000 float32 in the
canonical frame) and two raw frames. A decoder needs far less precision than that; the compact form
(carphone, 5/30 components, ensemble SADM: ~45 kB, and within 64 kB at any camera resolution; see
``python3 -m tools.compact_bench`` and ``python3 -m tools.canonical_size``) keeps:

* texture basis -- component i scaled by sigma_i = sqrt(lambda_i) (its typical contribution, in
  grey levels) and quantised with one uniform step (``texture_step`` grey levels) for all
  components: the step on the unit basis vector is ``texture_step / sigma_i``, so bits go where the
  variance is (reverse water-filling; low-variance components end up mostly zeros); the smallest
  int type that holds them, lzma. Under the budget the finest step of a short ladder (1.5 to 3 grey
  levels) with which the whole model fits is taken: this quantisation is nearly all that
  compaction costs in face PSNR, so a small face's model (carphone: 43 kB at step 1.5) spends its
  spare bytes there; a rebuilt model keeps its step (the coarsest on whose grid it lies). Where
  the canonical grid is finer than the training faces (carphone: 3x), only every second pixel each
  way is kept and the receiver interpolates (`codec.model.compact_basis`, ``basis_levels``);
* texture mean -- rounded to ``mean_step`` grey levels, coded in its reference-grid layout with
  the LOCO-I / JPEG-LS median predictor (MED), residuals lzma;
* background plate -- each YCrCb plane as a greyscale baseline JPEG (no colour conversion), luma
  at ``jpeg_luma``, chroma at ``jpeg_chroma`` quality; a frame wider or taller than
  ``image_side`` pixels has its plate and neutral frame halved until they fit, and again while the
  model is over ``max_bytes`` (64 kB), and the receiver doubles them back (`codec.model.compact_scale`);
* neutral frame -- likewise, but only the box around its head band (``crop_neutral``): the
  ``layered`` composition reads nothing else of it; outside the box the decoded neutral frame is
  the plate (so the ``warp`` / ``static`` backgrounds show the plate's scenery there);
* SADM arrays -- float16 with ``sadm_mantissa_bits`` of the 10 mantissa bits kept, stored as two
  byte planes (float32 where float16 cannot hold them); the kernel expansions' support vectors
  (training inputs, shared by SVR and KRR in an ensemble) stored once, as a row table plus
  per-member row indices;
* shape model and mesh/landmark points -- int16 fixed point with the finest power-of-two step that
  fits (pixel coordinates at most 1/256 px); eigenvalues and the pose float32; triangles uint8 /
  uint16; scalars float64.

Training parameters (``train_*``) are left out: a decoder does not need them.

Compaction is a projection: ``compact_model(m)`` = ``from_compact_bytes(to_compact_bytes(m))``, and
``to_compact_bytes(compact_model(m)) == to_compact_bytes(m)`` byte for byte. Every quantiser is
chosen so that re-quantising its own output gives the same integers (steps depend only on values
that are themselves stored exactly), and each JPEG plane is iterated to a fixed point of
encode/decode (``decode(encode(x)) == x``; a plane that does not reach one within
``jpeg_iterations`` is stored losslessly as PNG). So a sender that encodes with the compacted model
and a receiver that rebuilds it from the bytes hold the same model, and a fingerprint over either
(arrays or bytes) is stable. The encoder uses only exactly rounded arithmetic (elementwise numpy,
integer codecs), so the bytes do not depend on the machine -- only on the zlib, liblzma and
libjpeg builds (a different build may code the same model into different, equally valid bytes).

Container (all integers little-endian)::

    6   magic  b"SADMcm"
    1   version (3: the canonical frame, the kept basis samples, the images' levels)
    then sections, head first (written as head shape mesh sadm tmean tbasis neutral plate), each:
    1   name length n (1..15), n bytes ASCII name
    4   payload length
    ..  payload
    4   CRC-32 (zlib) of everything before it

``head`` is deflated UTF-8 JSON: fps, meta, frame size, texture grid, component counts, the coding
parameters, the SADM member kinds, the neutral frame's box, and for every array section the list
of its arrays (name, dtype, shape[, fixed-point exponent]), so each section's decompressed size is
known -- and bounded -- before it is decompressed. Array sections (``shape``, ``mesh``, ``sadm``,
``tmean``, ``tbasis``) are raw LZMA2 (1 MiB dictionary) of the arrays' bytes in that order. Image
sections (``neutral``, ``plate``) hold three planes (Y, Cr, Cb), each ``1`` kind (0 JPEG, 1 PNG)
``4`` length and the image bytes; the image header's size is checked before anything is decoded.

Any damage -- truncation, bad lengths, a CRC mismatch, inconsistent arrays, an array no section
holds (`SECTION_ARRAYS`) -- raises `SadmError` with a one-line message; nothing is allocated beyond
the bounds the header allows, and all array sections together decompress to at most
``MAX_ARRAY_BYTES``, checked from the head before any is decompressed. A model that
decodes has been rendered once (neutral pose) before it is returned.

Modules: this one is the API; `codec.model.compact_writer` and `codec.model.compact_reader` are the two
directions, `codec.model.compact_pixels` the images and the mean texture, `codec.model.compact_format` the
constants, limits and `CompactConfig` they share.
"""

from __future__ import annotations

import lzma
import struct
import zlib

import cv2
import numpy as np

from codec.errors import SadmError
from codec.model.compact_format import MAGIC, CompactConfig
from codec.model.compact_reader import as_bytes, decode_compact, split_sections
from codec.model.compact_writer import CompactWriter
from codec.model.face_model import FaceModel


def to_compact_bytes(model: FaceModel, config: CompactConfig | None = None) -> bytes:
    """The model's compact form (see the module docstring); deterministic."""
    config = config or CompactConfig()
    config.check()
    return CompactWriter(model, config).encode()


def from_compact_bytes(data: bytes, where: str = "stream") -> FaceModel:
    """Rebuild a model from `to_compact_bytes` output; any damage raises `SadmError`."""
    try:
        return decode_compact(data, where)
    except SadmError:
        raise
    except (ValueError, TypeError, IndexError, KeyError, ArithmeticError, struct.error, lzma.LZMAError,
            zlib.error, cv2.error, np.linalg.LinAlgError, MemoryError, RecursionError) as exc:
        kind = "cv2.error" if isinstance(exc, cv2.error) else type(exc).__name__
        raise SadmError(f"{where}: damaged compact model ({kind})") from None


def compact_model(model: FaceModel, config: CompactConfig | None = None) -> FaceModel:
    """``from_compact_bytes(to_compact_bytes(model))``: the model both ends of a stream use."""
    return from_compact_bytes(to_compact_bytes(model, config), "compact model")


def section_sizes(data: bytes, where: str = "stream") -> dict[str, int]:
    """Bytes per section (payload plus its name/length framing); ``container`` is magic, version, CRC."""
    sections = split_sections(as_bytes(data, where), where)
    sizes = {name: len(payload) + 1 + len(name) + 4 for name, payload in sections.items()}
    sizes["container"] = len(MAGIC) + 1 + 4
    return sizes
