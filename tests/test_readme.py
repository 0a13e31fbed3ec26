"""The README's Python example runs as printed (so it cannot drift from the API)."""

import re
from pathlib import Path

README = Path(__file__).resolve().parent.parent / "README.md"


def test_the_python_example_runs(tmp_path, monkeypatch):
    text = README.read_text()
    section = text.split("## Using it from Python", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    assert len(blocks) == 1
    monkeypatch.chdir(tmp_path)  # the example saves carphone.npz where it runs
    scope: dict = {}
    exec(compile(blocks[0], "README.md", "exec"), scope)
    assert len(scope["shown"]) == 48
    assert (tmp_path / "carphone.npz").is_file()


def test_the_command_synopsis_lists_every_flag_of_the_file_commands():
    """Each option of train, synth, encode, decode, info and demo (and --version) appears on its
    command's lines of the README's synopsis."""
    import argparse

    from codec.cli.main import build_parser

    block = README.read_text().split("## Commands", 1)[1].split("```sh\n", 1)[1].split("```", 1)[0]
    lines: dict[str, str] = {}
    command = None
    for line in block.splitlines():
        if line.startswith("sadm "):
            command = line.split()[1]
            lines[command] = lines.get(command, "") + line
        elif command is not None:
            lines[command] += line
    parser = build_parser()
    assert "--version" in lines
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name in ("train", "synth", "encode", "decode", "info", "demo"):
        actions = [a.option_strings for a in sub.choices[name]._actions if a.option_strings and a.dest != "help"]
        missing = [spelled[-1] for spelled in actions  # written either way (-o or --output) is enough
                   if not any(re.search(rf"(^|[\s\[|]){re.escape(o)}\b", lines[name]) for o in spelled)]
        assert not missing, f"sadm {name}: {missing} not in the README synopsis"
