"""tools.live_bench's table from hand-made records (no call is run)."""

from __future__ import annotations

from tools.live_bench import markdown


def _row(**extra) -> dict:
    return {"frames": 300, "kept_fps": 29.9, "clip_fps": 30.0, "sender_cpu_ms_per_frame": 20.0,
            "sender_fps_per_cpu_s": 50.0, "track_ms_per_frame": 9.0, "grouping_ms": 300.0,
            "beyond_grouping_ms": 20.0, "beyond_grouping_p95_ms": 30.0, "beyond_grouping_max_ms": 40.0, **extra}


def _record(row: dict) -> dict:
    return {"figures": {"seconds": 10.0, "fps_bar": 30.0, "latency_bar_ms": 50.0, "load_average": [1.0, 1.0, 1.0],
                        "clips": {"carphone 176x144": row}}}


def test_the_sender_s_capture_to_send_delay_has_its_column():
    lines = markdown(_record(_row(send_delay_ms=12.34, send_delay_p95_ms=20.0))).splitlines()
    assert "capture to send ms beyond grouping (mean / p95)" in lines[0]
    assert lines[1].count("|") == lines[0].count("|") == lines[2].count("|")
    assert "| 9.0 | 12.3 / 20.0 | 300 + **20.0** / 30.0 / 40.0 |" in lines[2]


def test_a_record_from_before_the_column_shows_a_dash():
    lines = markdown(_record(_row())).splitlines()
    assert "| 9.0 | - | 300 + **20.0** / 30.0 / 40.0 |" in lines[2]


def test_a_call_with_the_camera_motion_is_set_against_the_same_call_without():
    """The --camera-motion row's line: its CPU as a ratio of the call without, and its extra rate."""
    record = _record(_row(kbps_wire=10.0))
    record["figures"]["clips"]["carphone 176x144 --camera-motion"] = _row(
        sender_cpu_ms_per_frame=25.0, kbps_wire=10.0, motion_kbps=0.5, motion_items=30, motion_items_decoded=30,
        motion_wait_ms_per_frame=1.25)
    text = markdown(record)
    assert ("* carphone 176x144 --camera-motion: sender CPU 1.25x the call without it, its items 0.50 kbit/s "
            "(framing in), 30 of 30 items decoded, waiting for the fits 1.2 ms/frame") in text
    assert "--camera-motion:" not in markdown(_record(_row()))  # no line without the variant
