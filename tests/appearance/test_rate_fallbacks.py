"""The rate search's fallbacks (`codec.appearance.clip.fallbacks`): what it tries after the default
settings miss a target by over 10 %, and that "corrections only" never innovates."""

from __future__ import annotations

from codec.appearance.clip import describe, fallbacks
from codec.appearance.coding import AppearanceSettings


def test_fallbacks_step_the_innovation_quality_towards_the_worst_then_drop_innovations():
    tried = fallbacks(AppearanceSettings(lam=1.0, codec="av1", quality=56))
    assert [(s.quality, s.innovations) for s in tried] == [(58, True), (60, True), (63, True), (56, False)]
    assert describe(tried[-1]) == "corrections only" and "quality 60" in describe(tried[1])
    webp = fallbacks(AppearanceSettings(lam=1.0, codec="webp", quality=80))  # higher is better there
    assert [s.quality for s in webp[:-1]] == [60, 40, 0]
    at_worst = fallbacks(AppearanceSettings(lam=1.0, codec="av1", quality=63))
    assert [(s.quality, s.innovations) for s in at_worst] == [(63, False)]


def test_corrections_only_never_innovates_where_the_default_does(carphone, wire, values):
    from codec.appearance.coding import code_appearance

    test = slice(carphone.TEST.start, carphone.TEST.start + 12)
    args = (wire.model, carphone.frames[test], values[test], carphone.tracked.found[test])
    _, default = code_appearance(*args, AppearanceSettings(lam=20.0), 10)
    _, corrections = code_appearance(*args, AppearanceSettings(lam=20.0, innovations=False), 10)
    assert default.counts().get("innovation", 0) >= 1  # at this small lambda the default innovates
    assert corrections.counts().get("innovation", 0) == 0 and corrections.counts().get("correction", 0) >= 1
