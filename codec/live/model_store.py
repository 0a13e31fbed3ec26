"""The models a receiver holds, by fingerprint: ``-m MODEL``, a cache folder, and models received
during the run.
"""

from __future__ import annotations

import os

from codec.errors import SadmError
from codec.wire import WireModel


class ModelStore:
    """Models the receiver holds, by fingerprint: ``-m MODEL``, a cache folder, and models received
    during this run. ``cache_dir`` keeps received models as ``<fingerprint hex>.sadmw`` (the wire
    bytes), so the next call with the same person skips the transfer."""

    SUFFIX = ".sadmw"

    def __init__(self, wire: WireModel | None = None, cache_dir: str | None = None):
        self._models: dict[bytes, WireModel] = {}
        if wire is not None:
            self._models[wire.fingerprint] = wire
        if cache_dir is not None and not os.path.isdir(cache_dir):
            try:
                os.makedirs(cache_dir, exist_ok=True)
            except OSError as exc:
                raise SadmError(f"--model-cache {cache_dir}: cannot create the folder ({exc.strerror})") from None
        self.cache_dir = cache_dir

    def _path(self, fingerprint: bytes) -> str:
        return os.path.join(self.cache_dir, fingerprint.hex() + self.SUFFIX)

    def get(self, fingerprint: bytes) -> WireModel | None:
        """The model with this fingerprint, or None (a damaged cache file counts as absent)."""
        if fingerprint in self._models:
            return self._models[fingerprint]
        if self.cache_dir is None or not os.path.isfile(self._path(fingerprint)):
            return None
        try:
            with open(self._path(fingerprint), "rb") as handle:
                wire = WireModel.from_bytes(handle.read(), self._path(fingerprint))
        except (OSError, SadmError):
            return None
        if wire.fingerprint != fingerprint:
            return None
        self._models[fingerprint] = wire
        return wire

    def add(self, wire: WireModel) -> None:
        """Hold a received model (and write it to the cache folder, atomically)."""
        self._models[wire.fingerprint] = wire
        if self.cache_dir is None:
            return
        from codec.video import AtomicPath

        try:
            with AtomicPath(self._path(wire.fingerprint)) as tmp, open(tmp.path, "wb") as handle:
                handle.write(wire.data)
        except (OSError, SadmError):
            pass  # a cache that cannot be written only costs the next transfer
