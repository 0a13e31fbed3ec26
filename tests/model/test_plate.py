"""The background plate's per-pixel median (`codec.model.compose.visible_median`)."""

import warnings

import numpy as np
import pytest

from codec.model.compose import MEDIAN_ROWS, background_plate, visible_median


def nan_median(frames: np.ndarray, covered: np.ndarray) -> np.ndarray:
    """The definition: NaN-masked float stack, numpy's nanmedian."""
    stack = frames.astype(np.float32)
    stack[covered] = np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmedian(stack, axis=0)


@pytest.mark.parametrize("count", [1, 2, 3, 8, 41])
def test_visible_median_is_the_nan_median_of_the_shown_frames(count):
    rng = np.random.default_rng(count)
    height = MEDIAN_ROWS + 5  # more than one band of rows
    frames = rng.integers(0, 256, (count, height, 13, 3), dtype=np.uint8)
    covered = rng.random((count, height, 13)) < 0.6
    covered[:, 0, 0] = True  # a pixel no frame shows
    covered[:, 1, 1] = False  # one every frame shows
    got = visible_median(frames, covered)
    assert got.dtype == np.float32
    np.testing.assert_array_equal(got, nan_median(frames, covered))
    assert np.isnan(got[0, 0]).all()


def test_visible_median_keeps_half_grey_levels_of_an_even_count():
    frames = np.array([10, 13, 200, 255], np.uint8).reshape(4, 1, 1, 1).repeat(3, axis=3)
    covered = np.array([False, False, True, True]).reshape(4, 1, 1)
    assert visible_median(frames, covered)[0, 0, 0] == pytest.approx(11.5)


def test_background_plate_takes_the_scene_where_the_head_moved_away():
    """A square 'head' moves across a flat scene: the plate shows the scene everywhere the head
    left uncovered in some frame, not the head's colour."""
    frames = np.full((6, 40, 60, 3), 90, np.uint8)
    bands = []
    for i in range(6):
        x = 5 + 8 * i
        frames[i, 10:30, x:x + 12] = 250
        bands.append(np.array([[x, 10], [x + 11, 10], [x + 11, 29], [x, 29]], float))
    plate = background_plate(frames, np.array(bands), frames[0])
    assert plate.dtype == np.uint8
    assert np.abs(plate.astype(int) - 90).max() <= 2
