"""Moved to `codec.bench.conventional` (part of `sadm bench`, and the product never imports tools/); kept
importable here for code that still names `tools.conventional`."""

from codec.bench.conventional import *  # noqa: F403
