"""Moved to `codec.bench.records` (part of `sadm bench`, and the product never imports tools/); kept
importable here for code that still names `tools.records`."""

from codec.bench.records import *  # noqa: F403
