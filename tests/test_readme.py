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
