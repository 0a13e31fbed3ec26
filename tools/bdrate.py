"""Moved to `codec.bench.bdrate` (part of `sadm bench`, and the product never imports tools/); kept
importable here for code that still names `tools.bdrate`."""

from codec.bench.bdrate import *  # noqa: F403
