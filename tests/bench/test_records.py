"""codec.bench.records: one JSON record format for every benchmark's figures (fast, no clip)."""

import json

import numpy as np
import pytest

from codec.bench import records

CPUINFO = """processor\t: 0
vendor_id\t: AuthenticAMD
model name\t: AMD EPYC 7B13
flags\t\t: fpu sse4_2 avx avx2 fma
"""


def test_a_record_names_the_command_the_figures_and_where_they_ran(monkeypatch):
    monkeypatch.setenv("OPENBLAS_CORETYPE", "Sandybridge")
    record = records.make_record("sadm_gain", {"gain": np.float64(0.8), "rows": np.arange(3)},
                                 ["--splits", "0:72/72:120", "--record", "out.json"])
    assert record["format"] == records.FORMAT and record["tool"] == "sadm_gain"
    assert record["command"] == "python3 -m tools.sadm_gain --splits 0:72/72:120"  # the record option left out
    assert record["figures"] == {"gain": 0.8, "rows": [0, 1, 2]}
    assert set(records.LIBRARIES) | {"python"} == set(record["versions"])
    assert record["versions"]["numpy"] == np.__version__
    assert record["machine"]["openblas_coretype"] == "Sandybridge"
    assert all({"internal_api", "architecture", "num_threads"} <= set(pool) for pool in record["machine"]["blas"])
    assert record["date"].endswith("Z") and len(record["date"]) == 20
    json.dumps(record, allow_nan=False)  # plain JSON throughout


def test_the_cpu_model_and_simd_level_come_from_cpuinfo():
    assert records.cpu_model(CPUINFO) == "AMD EPYC 7B13"
    assert records.simd_level(CPUINFO) == "avx2"
    assert records.simd_level(CPUINFO.replace("avx2", "avx2 avx512f")) == "avx512"
    assert records.simd_level("flags : fpu") == "unknown"


def test_figures_become_plain_json():
    assert records.plain({1.5: (np.int64(2), float("inf")), "x": [np.float32(0.5), None, True]}) == {
        "1.5": [2, None], "x": [0.5, None, True]}
    with pytest.raises(TypeError):
        records.plain({"f": object()})


def test_the_command_drops_both_record_option_spellings():
    assert records.command_line(["a", "--json=x.json", "--record", "r.json", "b c"], "sadm bench") == \
        "sadm bench a 'b c'"


def test_records_round_trip_through_a_folder_in_name_order(tmp_path):
    for name in ("b_tool", "a_tool"):
        records.write_record(tmp_path / f"{name}.json", records.make_record(name, {"v": 1}, [], prefix="sadm demo"))
    (tmp_path / "notes.txt").write_text("not a record")
    read = records.read_records(tmp_path)
    assert list(read) == ["a_tool", "b_tool"] and read["a_tool"]["command"] == "sadm demo"
    assert not list(tmp_path.glob("*.partial"))


def test_a_file_of_another_format_is_refused_with_its_name(tmp_path):
    (tmp_path / "old.json").write_text(json.dumps({"splits": {}}))
    with pytest.raises(ValueError, match="old.json: not a sadm-record/1 record"):
        records.read_records(tmp_path)
    (tmp_path / "old.json").write_text("{")
    with pytest.raises(ValueError, match="old.json: not JSON"):
        records.read_records(tmp_path)


def test_tee_prints_and_keeps_a_copy(capsys):
    with records.tee_stdout() as printed:
        print("figure 1.00")
    assert printed.getvalue() == "figure 1.00\n" and capsys.readouterr().out == "figure 1.00\n"


def test_a_benchmark_writes_its_record_and_renders_it(tmp_path, capsys):
    from tools import bitstream_bench

    path = tmp_path / "bitstream.json"
    bitstream_bench.main(["--frames", "120", "--repeats", "1", "--record", str(path)])
    printed = capsys.readouterr().out
    record = records.read_record(path)
    assert record["command"] == "python3 -m tools.bitstream_bench --frames 120 --repeats 1"
    rows = record["figures"]["rates"]
    assert len(rows) == 5 * 6 + 2 + 2 and all(r["total"] > r["symbols"] > 0 for r in rows)
    first = rows[0]  # the printed table and the record hold the same figures
    assert f"{first['symbols']:8.2f} {first['flush']:7.2f} {first['framing']:8.2f}" in printed
    table = bitstream_bench.markdown(record)
    assert f"| {first['total']:.2f} |" in table and table.count("\n|---") == 3


def test_the_demo_record_holds_what_sadm_demo_printed(tmp_path, monkeypatch, capsys):
    import codec.cli.demo
    from tools import demo_record

    def fake_demo(out_dir: str) -> codec.cli.demo.DemoReport:
        report = codec.cli.demo.DemoReport(figures={"gain_db": 0.5, "out": out_dir})
        report.say("  SADM gain over the mean texture: +0.50 dB (face)")
        return report

    monkeypatch.setattr(codec.cli.demo, "demo", fake_demo)
    path = tmp_path / "demo.json"
    assert demo_record.main(["--out", str(tmp_path / "d"), "--record", str(path)]) == 0
    record = records.read_record(path)
    assert record["command"] == f"sadm demo --out {tmp_path / 'd'}"
    assert record["text"] == "  SADM gain over the mean texture: +0.50 dB (face)\n" == capsys.readouterr().out
    assert record["figures"]["gain_db"] == 0.5
    assert demo_record.markdown(record) == "```\n" + record["text"] + "```\n"
