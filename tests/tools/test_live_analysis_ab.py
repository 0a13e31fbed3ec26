"""tools.live_analysis_ab loads the base commit's modules from git: the tracker's exact warp of
then and now give the same pixels (the rewrite reads fewer pixels and gathers once, bit-exact)."""

import subprocess

import numpy as np
import pytest

from codec.model.exact_image import warp_affine_u8
from tools.live_analysis_ab import DEFAULT_BASE, FILES, ROOT, module_at


def _has_base() -> bool:
    try:
        return subprocess.run(["git", "cat-file", "-e", f"{DEFAULT_BASE}^{{commit}}"], cwd=ROOT,
                              capture_output=True).returncode == 0
    except OSError:
        return False


@pytest.mark.skipif(not _has_base(), reason=f"no git history with {DEFAULT_BASE} (a source tree without .git)")
def test_the_base_warp_and_todays_give_the_same_pixels():
    base = module_at(DEFAULT_BASE, FILES["warp"], "test_base_exact_image")
    rng = np.random.default_rng(11)
    for _ in range(20):
        image = rng.integers(0, 256, (int(rng.integers(20, 200)), int(rng.integers(20, 200))), dtype=np.uint8)
        angle, scale = rng.uniform(-0.5, 0.5), rng.uniform(0.3, 2.5)
        matrix = np.array([[scale * np.cos(angle), -scale * np.sin(angle), rng.uniform(-100, 100)],
                           [scale * np.sin(angle), scale * np.cos(angle), rng.uniform(-100, 100)]])
        size = (int(rng.integers(1, 200)), int(rng.integers(1, 200)))
        np.testing.assert_array_equal(warp_affine_u8(image, matrix, size), base.warp_affine_u8(image, matrix, size))


def test_a_commit_that_does_not_exist_is_a_one_line_exit():
    with pytest.raises(SystemExit, match="cannot read"):
        module_at("0" * 40, FILES["warp"], "test_missing")
