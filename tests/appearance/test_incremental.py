"""The incremental coder (`AppearanceEncoder`, which the file path and the live sender both run)
against the whole-clip walk it replaced, kept here verbatim as the reference: a file's appearance
items and report must stay byte-for-byte what they were (carphone 72:120, model 0:72, a lambda
that sends innovations and corrections, one that sends mostly nothing, and a clip with faceless
frames)."""

from __future__ import annotations

import numpy as np
import pytest

from bitstream.varint import encode_varint
from codec.appearance.coding import (
    AppearanceReport,
    AppearanceSettings,
    _LevelsCodec,
    code_appearance,
)
from codec.appearance.decide import Decider
from codec.appearance.innovation import InnovationCodec
from codec.appearance.layer import AppearanceLayer
from codec.appearance.wire import Setup, UpdateBytes
from codec.parameters import ParameterLayout


def _reference(model, frames, values, found, settings, frames_per_item):
    """`code_appearance` as it was before the incremental coder (commit cd59e87), for comparison."""
    layer = AppearanceLayer(model, settings.step_sigmas, settings.limits)
    innovation = InnovationCodec(model.texture.space, codec=settings.codec, quality=settings.quality)
    decider = Decider(layer, _LevelsCodec(innovation), settings.lam)
    setup = Setup(settings.step_sigmas, settings.limits, innovation.header).encode()
    shape = ParameterLayout.of(model)
    groups: dict[int, bytearray] = {0: bytearray(setup)}
    report = AppearanceReport()
    report.bytes_by_part["setup"] += len(setup)
    for t in range(len(values)):
        pose, b_s = values[t, shape.pose], values[t, shape.shape]
        if not found[t]:
            layer.apply(t, pose, b_s, None)
            report.kinds.append("none")
            continue
        target = model.texture.space.sample(frames[t], model.face_points(pose, b_s))
        version = layer.state.updates
        width = layer.coded_width
        choice = decider.choose(t, pose, b_s, target)
        report.kinds.append(choice.kind)
        report.mse.append(choice.mse)
        if choice.update is None:
            continue
        has_delta = choice.update.delta is not None
        update = UpdateBytes(version, width if has_delta else 0, choice.correction if has_delta else b"",
                             choice.innovation).encode()
        key = t - t % frames_per_item
        entry = encode_varint(t - key, 2) + encode_varint(len(update), 3) + update
        groups.setdefault(key, bytearray()).extend(entry)
        report.bytes_by_part["corrections"] += len(choice.correction) if has_delta else 0
        report.bytes_by_part["innovations"] += len(choice.innovation)
        report.bytes_by_part["fields"] += len(entry) - (len(choice.correction) if has_delta else 0) \
            - len(choice.innovation)
    if len(groups) == 1 and len(groups[0]) == len(setup):
        report.bytes_by_part["setup"] = 0
        return {}, report
    return {key: bytes(data) for key, data in groups.items()}, report


@pytest.mark.parametrize(("lam", "faceless"), [(400.0, False), (20000.0, False), (400.0, True)])
def test_the_file_items_are_those_of_the_walk_before(carphone, wire, values, lam, faceless):
    frames, v = carphone.frames[72:120], values[72:120]
    found = np.ones(len(v), bool)
    if faceless:
        found[[3, 4, 17, 30, 31, 32]] = False
    settings = AppearanceSettings(lam=lam)
    items, report = code_appearance(wire.model, frames, v, found, settings, 10)
    reference, expected = _reference(wire.model, frames, v, found, settings, 10)
    assert items == reference
    assert report.kinds == expected.kinds and report.mse == expected.mse
    assert dict(report.bytes_by_part) == dict(expected.bytes_by_part)
