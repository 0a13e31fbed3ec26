"""The bounds end-to-end tests assert, read from one place: tests/expected/figures.json (which says
what was measured on which machine and how to regenerate it)."""

from __future__ import annotations

import functools
import json

from tools.expected import EXPECTED


@functools.lru_cache(maxsize=1)
def _figures() -> dict:
    return json.loads(EXPECTED.read_text(encoding="utf-8"))


def at_least(name: str) -> float:
    """The lower bound a test asserts for figure ``name``."""
    return float(_figures()[name]["at_least"])


def below(name: str) -> float:
    """The upper bound a test asserts for figure ``name``."""
    return float(_figures()[name]["below"])
