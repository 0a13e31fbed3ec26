"""The live sender's render-based judgement (`codec.live.conventional.ConventionalSender.reason`)
within its budget: never on a packet's closing frame unless it must, and its budget by frame size."""

from __future__ import annotations

from fractions import Fraction

import pytest

from codec.live.conventional import (
    FIT_BUDGET_MS,
    LARGE_FIT_BUDGET_MS,
    ConventionalSender,
    fit_budget_ms_of,
)
from codec.parameters import neutral_vector
from tests.tiny_model import train_tiny_model


@pytest.fixture(scope="module")
def model():
    return train_tiny_model()


def _judged(model, closing: list[bool], shot: list[bool], budget) -> list[int]:
    sender = ConventionalSender(model, 176, 144, Fraction(30), codec="vp9", quality=41, fit_budget_ms=budget)
    values = neutral_vector(model, 0)
    points = model.neutral_landmarks
    frame = model.neutral_frame
    judged = []
    for t, (closes, cut) in enumerate(zip(closing, shot, strict=True)):
        before = sender.counts.judged
        sender.reason(frame, values, True, points, model.shape.n_components, 0, shot_change=cut, closes_packet=closes)
        if sender.counts.judged > before:
            judged.append(t)
    return judged


def test_a_packets_closing_frame_is_judged_only_when_it_must_be(model):
    closing = [t % 10 == 9 for t in range(30)]
    shot = [t == 19 for t in range(30)]  # a shot change on a closing frame: judged all the same
    judged = _judged(model, closing, shot, budget=1000.0)  # ample credit: every other frame is judged
    assert judged == [t for t in range(30) if t % 10 != 9 or t == 19]
    # Without a budget (tests, benchmarks) every frame is judged, closing ones too.
    assert _judged(model, closing, [False] * 30, budget=None) == list(range(30))


def test_the_budget_is_smaller_beyond_640x360():
    assert fit_budget_ms_of(176, 144) == fit_budget_ms_of(640, 360) == FIT_BUDGET_MS
    assert fit_budget_ms_of(1280, 720) == fit_budget_ms_of(641, 360) == LARGE_FIT_BUDGET_MS < FIT_BUDGET_MS
