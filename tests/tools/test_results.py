"""tools.results: README.md and docs/results.md are what the committed records generate (fast, no clip)."""

import importlib
import shutil

import pytest

from codec.bench import records
from tools import results


def test_the_committed_readme_and_results_are_what_the_records_generate():
    # A figure edited by hand in README.md or docs/results.md fails here: regenerate with
    # `python3 -m tools.results` (or rerun the benchmark with `--run NAME`).
    assert results.main(["--check"]) == 0


def test_the_readme_blocks_have_their_records():
    committed = records.read_records(results.RECORDS)
    assert {needs for needs, _ in results.README_BLOCKS.values()} <= set(committed)
    text = results.README.read_text()
    for name in results.README_BLOCKS:
        assert f"<!-- results:{name} -->" in text and f"<!-- /results:{name} -->" in text


def test_a_hand_edited_figure_is_found(tmp_path):
    readme, doc = tmp_path / "README.md", tmp_path / "results.md"
    shutil.copyfile(results.README, readme)
    shutil.copyfile(results.RESULTS, doc)
    expected = results.outputs(results.RECORDS, readme, doc)
    assert results.differences(expected) == []
    block = readme.read_text().split("<!-- results:demo -->", 1)[1].split("<!-- /results:demo -->", 1)[0]
    edited = block.replace(" dB", " dB ", 1)
    assert edited != block
    readme.write_text(readme.read_text().replace(block, edited))
    doc.write_text(doc.read_text().replace("|", "| ", 1))
    problems = results.differences(results.outputs(results.RECORDS, readme, doc))
    assert [p.split(":")[0] for p in problems] == ["README.md", "results.md"]


def test_only_the_marked_blocks_are_rewritten():
    text = "before\n<!-- results:demo -->\nold figures\n<!-- /results:demo -->\nafter 1.23 dB\n"
    demo = {"demo": {"tool": "demo_record", "command": "sadm demo", "text": "new figures\n",
                     "machine": {"cpu": "CPU", "simd": "avx2", "cores": 2, "blas": []},
                     "versions": {"python": "3"}, "git": None, "date": "2026-01-01T00:00:00Z"}}
    out = results.render_readme(text, demo)
    assert out.startswith("before\n<!-- results:demo -->\n```\nnew figures\n```\n")
    assert out.endswith("<!-- /results:demo -->\nafter 1.23 dB\n") and "old figures" not in out
    assert "no record yet" in results.render_readme(text, {})
    with pytest.raises(ValueError, match="unknown generated block 'nonsense'"):
        results.render_readme("<!-- results:nonsense -->\n<!-- /results:nonsense -->", demo)


def test_every_benchmark_renders_its_own_record():
    for bench in results.BENCHES:
        module = importlib.import_module(bench.module)
        assert callable(module.markdown), bench.module


def test_an_unknown_benchmark_name_is_refused(capsys):
    with pytest.raises(SystemExit) as exit_:
        results.main(["--run", "no_such_bench"])
    assert exit_.value.code == 2 and "unknown benchmark no_such_bench" in capsys.readouterr().err


def test_the_expected_figures_are_the_records_and_keep_their_margins():
    """tests/expected/figures.json copies the recorded figures beside the bounds tests assert; a rerun
    benchmark without `python3 -m tools.expected --write`, or a bound left without a margin, fails."""
    from tools.expected import main

    assert main(["--check"]) == 0


def test_the_expected_check_catches_a_stale_copy_and_a_bound_without_margin():
    import json

    from codec.bench.records import read_records
    from tools.expected import EXPECTED, RECORDS, problems

    expected = json.loads(EXPECTED.read_text(encoding="utf-8"))
    records = read_records(RECORDS)
    stale = json.loads(json.dumps(expected))
    stale["demo.sadm_gain_db"]["from_record"]["values"] = [9.99]
    assert any("demo.sadm_gain_db" in p for p in problems(stale, records))
    tight = json.loads(json.dumps(expected))
    tight["demo.sadm_gain_db"]["at_least"] = 5.0
    assert any("not above the bound" in p for p in problems(tight, records))
