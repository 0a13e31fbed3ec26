"""The README's ``sadm stream`` synopsis names every flag the commands take (so it cannot drift)."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import pytest

from codec.cli.main import build_parser

README = Path(__file__).resolve().parents[2] / "README.md"


def _stream_parsers() -> dict[str, argparse.ArgumentParser]:
    top = build_parser()
    sub = next(a for a in top._actions if isinstance(a, argparse._SubParsersAction))
    stream = sub.choices["stream"]
    actions = next(a for a in stream._actions if isinstance(a, argparse._SubParsersAction))
    return dict(actions.choices)


@pytest.mark.parametrize("command", ["send", "receive", "keygen"])
def test_the_synopsis_names_every_flag(command):
    commands = README.read_text().split("## Commands", 1)[1].split("```", 2)[1]
    lines = commands.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(f"sadm stream {command}"))
    end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("sadm ")), len(lines))
    synopsis = " ".join(lines[start:end])
    flags = [a.option_strings for a in _stream_parsers()[command]._actions
             if a.option_strings and a.option_strings[0] not in ("-h", "--help")]
    missing = sorted(max(names, key=len) for names in flags  # the short or the long form will do
                     if not any(re.search(re.escape(n) + r"(?![\w-])", synopsis) for n in names))
    assert not missing, f"README synopsis of 'sadm stream {command}' lacks {missing}"
