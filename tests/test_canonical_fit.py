"""The Gauss-Newton fitter in the canonical texture frame (codec.canonical_fit): on a model of
synthetic faces it recovers the parameters a frame was rendered at, for SADM's texture and for any
texture in the span; it is never worse than its start by its own error; its Jacobian is the
error's; on carphone it beats the tracked start by the decoder's face error, and `auto_method`
picks it only for the face sizes where it measured no worse than the search."""

import numpy as np
import pytest

from codec.canonical_fit import SADM, CanonicalFitter
from codec.metrics import hull_mask
from codec.refine import AUTO, GAUSS_NEWTON, SEARCH, SPAN, auto_method, face_error, fit_landmarks, refine_clip
from tests.synthetic_faces import train_face_model
from tests.tiny_model import train_tiny_model


@pytest.fixture(scope="module")
def synthetic():
    model, frames, marks = train_face_model()
    return model, frames, marks, CanonicalFitter(model)


def _truth(model, index):
    return np.concatenate([model.training.poses[index], model.training.shape_params[index]])


def _perturbation(model):
    """About 2-3 search units off in every parameter: 1.5 px, 2 % scale, 0.9 degrees, 0.5 sigma."""
    return np.concatenate([[0.02, 0.015, 1.5, -1.2], 0.5 * model.shape.pca.sigmas])


@pytest.mark.parametrize("index", [2, 9])
def test_the_fit_recovers_the_parameters_a_frame_was_rendered_at_with_sadms_texture(synthetic, index):
    model, _, _, fitter = synthetic
    truth = _truth(model, index)
    frame = model.render(truth[:4], truth[4:])  # a frame the decoder draws exactly
    start = truth + _perturbation(model)
    result = fitter.fit(frame, start, target=SADM, region=model.shape.to_image(truth[:4], truth[4:]))
    before = np.abs(start - truth) / fitter.units
    after = np.abs(result.values - truth) / fitter.units
    # The start is at least 1.5 units off (exactly 1.5 for some components: allow the last bits a
    # BLAS kernel or SIMD level may round differently), the result within a quarter of a pixel.
    assert before.min() >= 1.5 - 1e-9 and after.max() < 0.5
    assert result.error < 0.05 * result.start_error


def test_the_landmark_fit_finds_the_geometry_whatever_the_texture_in_the_span(synthetic):
    model, _, _, fitter = synthetic
    truth = _truth(model, 5)
    texture = 0.8 * model.texture.pca.sigmas * np.cos(np.arange(model.texture.n_components))  # not SADM's
    frame = model.render(truth[:4], truth[4:], texture)
    true_points = model.shape.to_image(truth[:4], truth[4:])
    start = truth + _perturbation(model)
    result = fitter.fit(frame, start, target=SPAN, region=true_points)
    fitted = model.shape.to_image(result.values[:4], result.values[4:])
    start_points = model.shape.to_image(start[:4], start[4:])
    rms = [np.sqrt(np.mean(np.sum((p - true_points) ** 2, axis=1))) for p in (start_points, fitted)]
    assert rms[0] > 1.5 and rms[1] < 0.2 * rms[0]  # pixels


def test_the_fit_is_never_worse_than_its_best_start_and_clamps_b_s(synthetic):
    model, frames, marks, fitter = synthetic
    truth = _truth(model, 3)
    frame = model.render(truth[:4], truth[4:])
    far = truth + 3 * _perturbation(model)
    far[4:] = 10 * model.shape.pca.sigmas  # far beyond the clamp
    for target in (SADM, SPAN):
        result = fitter.fit(frame, far, target=target, iterations=2)
        assert result.error <= result.start_error
        assert np.all(np.abs(result.values[4:]) <= 3 * model.shape.pca.sigmas + 1e-9)
        # Given the truth as another start, it starts there (the lower error) and stays as good.
        helped = fitter.fit(frame, far, target=target, starts=(truth,))
        assert helped.start_error < result.start_error and helped.error <= helped.start_error
    with pytest.raises(ValueError, match="fit target"):
        fitter.fit(frame, truth, target="pixels")


@pytest.mark.parametrize("target", [SADM, SPAN])
def test_the_jacobian_is_the_errors(synthetic, target):
    """Analytic against central differences of the residual: the image gradients are central
    differences of pixels and the frame is bilinearly interpolated between them, so the two agree
    closely, not exactly (least for the small shape components, which move the mesh least)."""
    model, frames, marks, fitter = synthetic
    values = np.concatenate(model.analyse(marks[7]))
    evaluate = fitter.evaluation(frames[7], values, target, marks[7])
    state = evaluate(values)
    jacobian = evaluate.jacobian(values, state)
    for column in range(len(values)):
        step = np.zeros_like(values)
        step[column] = 0.1 * fitter.units[column]
        numeric = (evaluate(values + step).residual - evaluate(values - step).residual) / (2 * step[column])
        cosine = numeric @ jacobian[:, column] / (np.linalg.norm(numeric) * np.linalg.norm(jacobian[:, column]))
        ratio = np.linalg.norm(jacobian[:, column]) / np.linalg.norm(numeric)
        if column <= 4:  # the pose and the main shape component; the others move the mesh by far less
            assert cosine > 0.85 and 0.7 < ratio < 1.4, (column, cosine, ratio)
        assert cosine > 0.4, (column, cosine)


def test_auto_picks_gauss_newton_for_large_faces_and_refuses_unknown_methods(synthetic):
    model = synthetic[0]  # eyes 61 px apart
    assert auto_method(model) == GAUSS_NEWTON and auto_method(model, SEARCH) == SEARCH
    assert auto_method(train_tiny_model(frames=8)) == SEARCH  # eyes 22 px apart, as carphone's
    with pytest.raises(ValueError, match="fitting method"):
        auto_method(model, "powell")


def test_clip_functions_use_it_keep_faceless_frames_and_refuse_a_given_texture(synthetic):
    model, frames, marks, _ = synthetic
    found = np.ones(len(frames[:6]), bool)
    found[2] = False
    values = np.stack([np.concatenate(model.analyse(m)) for m in marks[:6]])
    refined = refine_clip(model, frames[:6], marks[:6], found, values, method=AUTO)
    assert not np.allclose(refined[0], values[0]) and np.array_equal(refined[2], refined[1])
    points = fit_landmarks(model, frames[:6], marks[:6], found, method=GAUSS_NEWTON)
    np.testing.assert_array_equal(points[2], marks[2])
    with pytest.raises(ValueError, match="given b_g"):
        refine_clip(model, frames[:2], marks[:2], found[:2], values[:2], method=GAUSS_NEWTON,
                    texture_params=np.zeros(model.texture.n_components))


TEST = slice(72, 80)


def test_on_carphone_the_fast_fit_beats_the_tracked_start_by_the_decoders_face_error(carphone, values):
    model, t = carphone.model, carphone.tracked
    frames = carphone.frames[TEST]
    refined = refine_clip(model, frames, t.landmarks[TEST], t.found[TEST], values[TEST], method=GAUSS_NEWTON)
    fitted = fit_landmarks(model, frames, t.landmarks[TEST], t.found[TEST], method=GAUSS_NEWTON)
    gains = {"refine": [], "fit": []}
    for i, index in enumerate(range(TEST.start, TEST.stop)):
        mask = hull_mask(t.landmarks[index], frames[i].shape[:2])
        before = face_error(model, frames[i], mask, values[index])
        gains["refine"].append(10 * np.log10(before / face_error(model, frames[i], mask, refined[i])))
        span_before = face_error(model, frames[i], mask, values[index], SPAN)
        span_after = face_error(model, frames[i], mask, np.concatenate(model.analyse(fitted[i])), SPAN)
        gains["fit"].append(10 * np.log10(span_before / span_after))
    for name, row in gains.items():  # dB: better on average, and on no frame much worse
        assert np.mean(row) > 0.2 and min(row) > -0.3, (name, row)
    assert np.all(np.abs(refined[:, 4:]) <= 3 * model.shape.pca.sigmas + 1e-9)


def test_a_live_sender_fits_and_refines_with_it_and_sends_what_the_analyser_computes(carphone, wire):
    import io

    from codec.encoder import EncoderSettings, encode_parameters
    from codec.live import ClipSource, FigurePrinter, SendOptions, run_sender
    from codec.live.analyser import FrameAnalyser
    from tests.stream_helpers import finish, receiving

    assert SendOptions("127.0.0.1", 1).fitter == AUTO and auto_method(wire.model) == SEARCH  # carphone: as before
    frames = carphone.frames[72:84]
    with receiving(wire) as (rx, result, thread):
        sent = run_sender(wire, ClipSource(carphone.path, "72:84"),
                          SendOptions("127.0.0.1", rx.address[1], realtime=False, timeout=5.0, fitter=GAUSS_NEWTON),
                          printer=FigurePrinter(False, out=io.StringIO(), err=io.StringIO()))
        report = finish(result, thread)
    assert report.sessions[0].received.all()
    fast, plain = (FrameAnalyser(wire.model, float(carphone.fps), fitter=f) for f in (GAUSS_NEWTON, SEARCH))
    rows, cuts, tracked = [], [], []
    for frame in frames:
        rows.append(fast(frame).copy())
        cuts.append(fast.shot_change)
        tracked.append(plain(frame).copy())
    _, encoded, _ = encode_parameters(wire, np.stack(rows), EncoderSettings(tables="training"), carphone.fps,
                                      shot_changes=np.array(cuts))
    np.testing.assert_array_equal(sent.reconstruction, encoded.reconstruction)
    t = carphone.tracked
    gains = [10 * np.log10(face_error(wire.model, f, hull_mask(t.landmarks[i], f.shape[:2]), b)
                           / face_error(wire.model, f, hull_mask(t.landmarks[i], f.shape[:2]), a))
             for i, f, a, b in zip(range(72, 84), frames, rows, tracked, strict=True)]
    assert np.mean(gains) > 0.2  # dB: the fitted and refined values draw a closer face than the tracked


def test_the_gradients_sampled_at_the_pixels_are_the_boxs_central_differences(synthetic):
    """The Jacobian samples the luma and the region one pixel either side of each reference pixel
    instead of differencing the whole box: bilinear interpolation is linear in the pixels, so that
    is the interpolated central difference (to float32 rounding)."""
    import cv2

    from codec.model.mesh import remap_points

    model, frames, marks, fitter = synthetic
    values = np.concatenate(model.analyse(marks[4]))
    evaluate = fitter.evaluation(frames[4], values, SADM, marks[4])
    state = evaluate(values)
    image = evaluate.image
    kernels = [cv2.Sobel(image, cv2.CV_32F, dx, dy, ksize=1, scale=0.5, borderType=cv2.BORDER_REPLICATE)
               for dx, dy in ((1, 0), (0, 1))]
    expected = np.stack([remap_points(k, state.points).T for k in kernels])  # (x/y, luma/region, P)
    got = evaluate.gradients(state)
    assert np.abs(expected).max() > 10  # the face has edges
    np.testing.assert_allclose(got, expected, atol=2e-3 * np.abs(expected).max())


def test_the_early_stop_ends_as_close_as_running_the_iterations_out(synthetic, carphone, values):
    """`MIN_GAIN` and `MAX_TRIALS` stop the fit once it gains little: on synthetic frames and held-out
    carphone frames its error stays within 1 % of that of the fit that tries every damping for all
    its iterations (and is never above its start)."""
    model, frames, marks, fitter = synthetic
    thorough = CanonicalFitter(model, min_gain=0.0, max_trials=100)
    cases = [(fitter, thorough, frames[i], np.concatenate(model.analyse(marks[i])), marks[i]) for i in (1, 6, 11)]
    wired = carphone.model
    fast, slow = CanonicalFitter(wired), CanonicalFitter(wired, min_gain=0.0, max_trials=100)
    t = carphone.tracked
    cases += [(fast, slow, carphone.frames[i], values[i], t.landmarks[i]) for i in (74, 90, 110) if t.found[i]]
    for quick, full, frame, start, region in cases:
        for target in (SADM, SPAN):
            a, b = (f.fit(frame, start, target=target, region=region) for f in (quick, full))
            assert a.error <= a.start_error and a.error <= 1.01 * b.error, (target, a.error, b.error)
            assert a.iterations <= b.iterations


def test_one_fitter_fits_frame_after_frame_as_a_fresh_one_does(synthetic):
    """Nothing of one frame (its box, its region, a Jacobian) is kept for the next: the second of
    two frames fitted by one fitter comes out exactly as a fresh fitter fits it."""
    model, frames, marks, fitter = synthetic
    used = CanonicalFitter(model)
    first = np.concatenate(model.analyse(marks[2]))
    used.fit(frames[2], first, target=SADM, region=marks[2])
    start = np.concatenate(model.analyse(marks[8]))
    again = used.fit(frames[8], start, target=SADM, region=marks[8])
    fresh = CanonicalFitter(model).fit(frames[8], start, target=SADM, region=marks[8])
    np.testing.assert_array_equal(again.values, fresh.values)
    assert again.error == fresh.error and again.start_error == fresh.start_error
