"""Where layer items go in a stream: each frame's layer bytes right after the packet that carries
the frame's parameters, so a live receiver has a frame's layer data with, or just after, the
parameters it needs to show the frame (and a file reader meets them in the same order).

`LayerInterleaver` holds the layer payloads of frames whose packet is not written yet, and
writes them through the `StreamWriter` when the packetiser reports the packet (`packets_written`
with the `PacketStats` that ``Packetiser.push``/``flush`` return). The sender of a whole clip
(``encode_stream``) and a live sender use it alike. Layer payloads are opaque bytes here.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

from .accounting import LayerStats, PacketStats
from .errors import BitstreamError
from .format import MAX_LAYER_ID, MAX_LAYER_PAYLOAD
from .stream import StreamWriter

LayerFrames = Mapping[int, Mapping[int, bytes]]
"""Layer id -> frame index -> that frame's payload in the layer (a frame may have none)."""


def check_layers(layers: LayerFrames, n_frames: int) -> None:
    """Refuse (BitstreamError) a layer id outside 1..MAX_LAYER_ID, a frame outside 0..n_frames - 1
    or a payload over MAX_LAYER_PAYLOAD bytes, before anything is written."""
    for layer, frames in layers.items():
        if not 1 <= int(layer) <= MAX_LAYER_ID:
            raise BitstreamError(f"layers: layer id {layer} outside 1..{MAX_LAYER_ID}")
        for frame, payload in frames.items():
            if not 0 <= int(frame) < n_frames:
                raise BitstreamError(f"layers: layer {layer} has frame {frame}, the clip has {n_frames} frames")
            if len(payload) > MAX_LAYER_PAYLOAD:
                raise BitstreamError(f"layers: layer {layer} frame {frame}: {len(payload)} bytes, "
                                     f"more than {MAX_LAYER_PAYLOAD}")


class LayerInterleaver:
    """Writes layer items right after the packet that carries their frame (see the module docstring).

    ``add(layer, frame, payload)`` queues one frame's bytes of one layer; if the frame's packet is
    already out, the item is written at once. ``packets_written(stats)`` writes the queued items
    of the frames those packets carry: frame by frame, and within a frame by layer id. Returns the
    `LayerStats` of what it wrote. ``pending`` counts the items still queued.
    """

    def __init__(self, writer: StreamWriter):
        self.writer = writer
        self._queued: dict[int, dict[int, bytes]] = {}  # frame -> layer -> payload
        self._sent_upto = 0  # frames below this index are in packets already written

    @property
    def pending(self) -> int:
        """Layer items queued for frames whose packet is not written yet."""
        return sum(len(v) for v in self._queued.values())

    def add(self, layer: int, frame: int, payload: bytes) -> list[LayerStats]:
        """Queue one layer item (or write it now if its frame's packet has gone)."""
        if frame < self._sent_upto:
            return [self.writer.write_layer(layer, frame, payload)]
        self._queued.setdefault(int(frame), {})[int(layer)] = bytes(payload)
        return []

    def packets_written(self, stats: Iterable[PacketStats]) -> list[LayerStats]:
        """Write the queued items of the frames that the packets ``stats`` carry."""
        out: list[LayerStats] = []
        for packet in stats:
            for frame in range(packet.first_frame, packet.first_frame + packet.n_frames):
                for layer, payload in sorted(self._queued.pop(frame, {}).items()):
                    out.append(self.writer.write_layer(layer, frame, payload))
            self._sent_upto = max(self._sent_upto, packet.first_frame + packet.n_frames)
        return out
