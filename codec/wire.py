"""The model as both ends of a stream use it (`WireModel`), and the one check that a model fits a stream.

Both ends render with the same WIRE model, named by the fingerprint in the stream header:

* the model file itself (``WireModel.exact``) when the receiver holds the ``.npz`` (``sadm encode``
  without ``--embed-model``): no compaction loss, the decoded frames are the ones ``sadm synth``
  would make from the same quantised parameters;
* its compact form (``WireModel.of``, `codec.model.compact`, 37 kB on carphone) when the model travels
  with the stream (``--embed-model``) or over a live connection; a receiver holding the ``.npz``
  rebuilds the same compact form from it.

The encoder and the decoder both import this module; neither imports the other.
"""

from __future__ import annotations

from dataclasses import dataclass

from bitstream.checksum import model_fingerprint
from bitstream.format import StreamHeader
from codec.errors import SadmError
from codec.model.compact import from_compact_bytes, to_compact_bytes
from codec.model.face_model import FaceModel


@dataclass
class WireModel:
    """The model as both ends use it: its fingerprint, the model, and (compact form only) the
    bytes that ``--embed-model`` or a live handshake sends (``None`` for the exact form)."""

    data: bytes | None
    fingerprint: bytes
    model: FaceModel

    @property
    def exact(self) -> bool:
        """True when this is the model file itself rather than its compact form."""
        return self.data is None

    @classmethod
    def exact_of(cls, model: FaceModel) -> WireModel:
        """The model file as it is (fingerprint `FaceModel.fingerprint`): for streams whose receiver
        holds the ``.npz``; nothing to embed."""
        return cls(data=None, fingerprint=model.fingerprint(), model=model)

    @classmethod
    def for_stream(cls, model: FaceModel, embed: bool) -> WireModel:
        """The compact form when the model goes in the stream, else the exact model file."""
        return cls.of(model) if embed else cls.exact_of(model)

    @classmethod
    def of(cls, model: FaceModel) -> WireModel:
        """The compact form (what ``--embed-model`` and live handshakes send)."""
        data = to_compact_bytes(model)
        rebuilt = from_compact_bytes(data, "model")
        rebuilt.training = model.training  # the sender keeps its training parameters (entropy tables)
        return cls(data=data, fingerprint=model_fingerprint(data), model=rebuilt)

    @classmethod
    def from_bytes(cls, data: bytes, where: str = "stream") -> WireModel:
        return cls(data=data, fingerprint=model_fingerprint(data), model=from_compact_bytes(data, where))


def model_misfit(wire: WireModel, header: StreamHeader) -> str | None:
    """Why this model cannot decode a stream with this header, fingerprint aside (None: it can).

    The stream's shape and texture component counts and its frame size (pixels) must be the model's.
    """
    model = wire.model
    if header.n_shape != model.shape.n_components or header.n_texture not in (0, model.texture.n_components):
        return f"stream component counts {header.counts} do not fit the model"
    if (header.width, header.height) != (model.width, model.height):
        return f"stream frame size {header.width}x{header.height} differs from the model's"
    return None


def check_stream_model(wire: WireModel, header: StreamHeader, where: str) -> None:
    """The model-stream check every decoder makes before the first frame: the stream names this
    model (fingerprint) and the model fits it (`model_misfit`); else a SadmError naming ``where``."""
    if wire.fingerprint != header.fingerprint:
        raise SadmError(f"{where}: the model does not match the stream (it names model "
                        f"{header.fingerprint.hex()}, this one is {wire.fingerprint.hex()})")
    problem = model_misfit(wire, header)
    if problem:
        raise SadmError(f"{where}: {problem}")
