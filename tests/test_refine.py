"""Encoder-side refinement (codec.refine): it finds the parameters a frame was rendered from, is
never worse than the tracked ones, and `sadm encode --refine` codes a better face at about the
same rate. The model-based landmark fit (the SPAN target) finds the geometry a frame was rendered
at whatever its texture, never loses to the tracked points, and does not depend on SADM."""

import re

import numpy as np
import pytest

from codec.cli.main import main
from codec.metrics import hull_mask
from codec.refine import SPAN, face_error, fit_landmarks, refine_clip, refine_frame
from tests.expected_figures import below

TEST = slice(72, 80)


def test_refinement_recovers_the_parameters_a_frame_was_rendered_from(carphone, values):
    model = carphone.model
    truth = values[90].copy()
    frame = model.render(truth[:4], truth[4:])  # a frame the model can render exactly
    landmarks = model.shape.to_image(truth[:4], truth[4:])
    start = truth + np.concatenate([[0.02, 0.015, 1.2, -1.0], 0.6 * model.shape.pca.sigmas])
    mask = hull_mask(landmarks, frame.shape[:2])
    found = refine_frame(model, frame, landmarks, start)
    assert face_error(model, frame, mask, start) > 40  # the perturbed start is visibly wrong
    assert face_error(model, frame, mask, found) < 0.25 * face_error(model, frame, mask, start)
    pose_units = np.array([0.01, 0.01, 0.5, 0.5])
    assert np.all(np.abs(found[:4] - truth[:4]) / pose_units < np.abs(start[:4] - truth[:4]) / pose_units)


def test_refined_parameters_are_never_worse_and_stay_clamped(carphone, values):
    model, t = carphone.model, carphone.tracked
    refined = refine_clip(model, carphone.frames[TEST], t.landmarks[TEST], t.found[TEST], values[TEST],
                          iterations=2)
    gains = []
    for i, index in enumerate(range(TEST.start, TEST.stop)):
        mask = hull_mask(t.landmarks[index], carphone.frames[index].shape[:2])
        before = face_error(model, carphone.frames[index], mask, values[index])
        after = face_error(model, carphone.frames[index], mask, refined[i])
        assert after <= before
        gains.append(10 * np.log10(before / after))
    assert np.mean(gains) > 0.3  # dB: on held-out frames the search finds a better-rendering shape
    limit = 3 * model.shape.pca.sigmas
    assert np.all(np.abs(refined[:, 4:]) <= limit + 1e-9)


def test_the_landmark_fit_finds_the_geometry_a_frame_was_rendered_at(carphone, values):
    model = carphone.model
    truth = values[100].copy()
    texture = 0.8 * model.texture.pca.sigmas * np.cos(np.arange(model.texture.n_components))  # not SADM's
    frame = model.render(truth[:4], truth[4:], texture)
    true_points = model.shape.to_image(truth[:4], truth[4:])
    start = truth + np.concatenate([[0.02, -0.015, 1.0, 0.8], 0.5 * model.shape.pca.sigmas])
    start_points = model.shape.to_image(start[:4], start[4:])
    fitted = fit_landmarks(model, frame[None], start_points[None], np.array([True]), iterations=10)[0]
    before = np.sqrt(np.mean(np.sum((start_points - true_points) ** 2, axis=1)))
    after = np.sqrt(np.mean(np.sum((fitted - true_points) ** 2, axis=1)))
    # RMS landmark error, pixels (the texture span absorbs the last fraction of a pixel)
    assert before > 1.5 and after < below("refine.geometry_recovery_ratio") * before
    pose, shape_params = model.analyse(fitted)  # fitted points are exactly a pose and b_s
    np.testing.assert_allclose(model.shape.to_image(pose, shape_params), fitted, atol=1e-6)


def test_the_landmark_fit_is_never_worse_keeps_missing_frames_and_ignores_sadm(carphone):
    model, t = carphone.model, carphone.tracked
    frames, points = carphone.frames[TEST], t.landmarks[TEST]
    found = t.found[TEST].copy()
    found[3] = False
    fitted = fit_landmarks(model, frames, points, found, iterations=2)
    np.testing.assert_array_equal(fitted[3], points[3])  # a frame without a face is left alone
    gains = []
    for i in np.flatnonzero(found):
        mask = hull_mask(points[i], frames[i].shape[:2])
        before = face_error(model, frames[i], mask, np.concatenate(model.analyse(points[i])), SPAN)
        after = face_error(model, frames[i], mask, np.concatenate(model.analyse(fitted[i])), SPAN)
        assert after <= before + 1e-9
        gains.append(10 * np.log10(before / after))
    assert np.mean(gains) > 0.3  # dB: the model explains the held-out frames better at the fitted points
    other = model.refit_sadm("linear")  # another SADM, the same texture model: the same fit
    np.testing.assert_array_equal(fit_landmarks(other, frames, points, found, iterations=2), fitted)


def _face_db(printed: str) -> float:
    return float(re.search(r"local reconstruction: face (\d+\.\d+) dB", printed).group(1))


@pytest.mark.e2e
def test_cli_encode_refine_codes_a_better_face_and_refuses_texture_streams(carphone, tmp_path, capsys):
    args = ["encode", carphone.path, "-m", carphone.model_path, "--frames", "72:80"]
    assert main([*args, "-o", str(tmp_path / "plain.sadm")]) == 0
    plain = _face_db(capsys.readouterr().out)
    assert main([*args, "-o", str(tmp_path / "refined.sadm"), "--refine"]) == 0
    printed = capsys.readouterr().out
    assert _face_db(printed) > plain + 0.3 and "refining included" in printed
    assert main(["decode", str(tmp_path / "refined.sadm"), "-m", carphone.model_path,
                 "-o", str(tmp_path / "out.y4m")]) == 0
    capsys.readouterr()
    assert main([*args, "-o", str(tmp_path / "t.sadm"), "--refine", "--texture"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--refine" in err and not (tmp_path / "t.sadm").exists()


@pytest.mark.e2e
def test_refine_bench_prints_both_parameter_sets_and_the_like_for_like_gain(capsys, tmp_path):
    from tools.refine_bench import main as bench

    figure, figures = tmp_path / "refine.png", tmp_path / "refine.json"
    assert bench(["--splits", "0:72/72:120", "--iterations", "1", "--png", str(figure),
                  "--json", str(figures)]) == 0
    assert figure.read_bytes().startswith(b"\x89PNG") and "refined" in figures.read_text()
    out = capsys.readouterr().out
    rows = {line[:26].strip(): line[26:].split() for line in out.splitlines() if line.startswith("  ")}
    tracked, refined = (float(rows[f"SADM, {k}"][0]) for k in ("tracked", "refined"))
    assert refined > tracked  # face dB: the search never makes a frame worse, and here it helps
    assert float(rows["SADM, refined"][3]) < 60  # bits/frame: the same kind of stream
    assert "both refined" in out and "encoder time: refinement" in out
    flicker = re.search(r"tracked (\d+\.\d+), refined (\d+\.\d+), original (\d+\.\d+) levels", out)
    assert flicker and all(0 < float(v) < 20 for v in flicker.groups())
