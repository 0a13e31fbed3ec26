"""The model as both ends of a stream use it (`WireModel`).

Both ends render with the same WIRE model, named by the fingerprint in the stream header:

* the model file itself (``WireModel.exact``) when the receiver holds the ``.npz`` (``sadm encode``
  without ``--embed-model``): no compaction loss, the decoded frames are the ones ``sadm synth``
  would make from the same quantised parameters;
* its compact form (``WireModel.of``, `codec.compact`, 37 kB on carphone) when the model travels
  with the stream (``--embed-model``) or over a live connection; a receiver holding the ``.npz``
  rebuilds the same compact form from it.

The encoder and the decoder both import this module; neither imports the other.
"""

from __future__ import annotations

from dataclasses import dataclass

from bitstream.checksum import model_fingerprint
from codec.compact import from_compact_bytes, to_compact_bytes
from codec.model import FaceModel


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

