"""Fast model fitting in the canonical texture frame: Gauss-Newton as active appearance model
trackers do it (issue 16 part 2).

Why: `codec.refine`'s search renders the whole frame once per parameter per iteration (a forward
difference of the decoded image), some 40 renders a frame: at 1280x720 about one frame a second.
An AAM tracker never renders inside its loop. It samples the frame into the model's own grid (here
the canonical, shape-normalised texture frame of `codec.model.texture`, at most 64 px between the
eyes whatever the camera) once per iteration and compares it there with the model's texture:

* residual ``r(p) = I(x(p)) - T(p)`` at the luma reference pixels (every ``stride``-th, about
  `TARGET_PIXELS`), where ``x(p)`` is where each falls in the frame for p = (pose, b_s): a fixed
  barycentric combination of the mesh vertices (`codec.model.mesh.ReferenceSampler`), which are a
  fixed linear map of the 68 landmarks (`extend_landmarks`), which are
  ``exp(s) R(theta) (mean + P_s b_s) + t``; ``I`` is the frame's luma, anti-aliased as the texture
  model samples it, in a box cut once a frame;
* Jacobian (forward additive): ``dI/dp = grad I(x(p)) . dx/dp``, the frame's gradient (central
  differences, sampled at the reference pixels only), ``dx/dp`` from the analytic landmark
  derivatives through the same fixed map (each pixel's motion per shape component precomputed
  once a model), minus ``dT/dp``;
* a Levenberg-Marquardt step on the 4 + n_s parameters (in `codec.refine`'s search units), taken
  only when it lowers the error, so the result is never worse than its start by this error; the
  start is the lowest-error of the tracked values and any others given (the previous frame's fit).

What is scored is the decoder's render in the image over the hull of the tracked landmarks, so the
error stands for that one: a reference pixel counts where it falls inside that hull (fixed in the
image, its edge blurred by `REGION_SIGMA` so the error is smooth as pixels cross it, and that
crossing is in the Jacobian), weighted by the image area it stands for and by the pasted face's
alpha (where the decoder fades the face into the background). Measured on carphone, a region
fixed in the grid instead let the fit shrink the face by about 2 % onto its smooth inside, for
0.6 dB less face PSNR than the search; the fixed image region closed that gap.

Two targets T, as in `codec.refine`:

* `SPAN` (the model fit, a landmark tracker): the frame's own texture at p projected on the
  texture basis (luma rows, least squares, clamped as b_g is): project-out, whose Jacobian is the
  image Jacobian with its component in the span removed; the fitted geometry is the one whose
  texture the model explains best, whatever b_g a sender would send;
* `SADM` (the encoder's refinement): SADM's predicted texture at the current b_s and pose, what the
  decoder draws; ``dT/dp`` is the texture basis times a forward difference of SADM's prediction
  (a few small regressions, no pixels).

``tools.speed_bench`` measures the speed and the held-out face PSNR each gives against the search.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import sparse

from codec.metrics import hull_mask
from codec.model.face_model import FaceModel
from codec.model.mesh import N_LANDMARKS, extend_landmarks, remap_points, triangle_areas
from codec.model.shape import POSE_SIZE
from codec.parameters import ParameterLayout
from codec.search_space import SEARCH_UNITS, SHAPE_UNIT_SIGMAS, SPAN

#: Targets: the frame's texture projected on the model's span (`codec.search_space.SPAN`: the landmark
#: fit), or SADM's texture (the encoder's refinement).
SADM = "sadm"
#: Gauss-Newton iterations a frame at most (each: one Jacobian, one sample of the frame per step
#: tried); the fit stops earlier once a step moves less than `CONVERGED_UNITS`.
DEFAULT_ITERATIONS = 8
CONVERGED_UNITS = 0.02
#: ... or once a step lowers the error by less than this fraction of it, and a Gauss-Newton
#: iteration tries at most this many dampings before it gives up (each one sample of the frame).
#: Why: of the 8 iterations, the last few lowered the error by tenths of a percent and the last
#: one tried up to 10 dampings in vain, some 15 samples and 6.5 Jacobians a frame; with these,
#: measured on the held-out frames of carphone and single_face (640x360, 1280x720), 7 samples and
#: 4.5 Jacobians for a face PSNR within 0.01 dB (`tools.speed_bench` prints both).
MIN_GAIN = 0.003
MAX_TRIALS = 2
#: Levenberg-Marquardt damping, relative to the diagonal of J^T J (as `codec.refine`'s search):
#: divided by 3 after a step that lowers the error, multiplied by 4 after one that does not.
INITIAL_DAMPING = 1.0
MAX_DAMPING = 1e4
#: About this many reference pixels enter the fit: every ``stride``-th in each direction, the
#: stride chosen per model (1 at carphone's 3,400 luma pixels, 3 at the 30,000 of a 640x360 face,
#: where 2 gave the same face PSNR within 0.05 dB at half the speed).
TARGET_PIXELS = 4000
#: Pixels of the frame kept around the start mesh's box, for the steps the fit takes.
BOX_MARGIN_PX = 8
#: Step of the forward difference of SADM's prediction, in search units.
SADM_STEP_UNITS = 0.1
#: Blur (pixels) of the scored region's edge, so that the error is smooth in the parameters as
#: reference pixels move in and out of it (0.5: 0.02-0.04 dB better than 1 on carphone).
REGION_SIGMA = 0.5


@dataclass
class FitResult:
    """Fitted (pose, b_s) vector (4 + n_s), and the canonical mean squared luma error (levels^2)
    at the start and at the end, and the Gauss-Newton iterations taken."""

    values: np.ndarray
    start_error: float
    error: float
    iterations: int


class CanonicalFitter:
    """Gauss-Newton fit of (pose, b_s) for one model (see the module docstring); built once a model
    (the precomputed pixel set, sparse warp matrix and texture rows), then `fit` per frame."""

    def __init__(self, model: FaceModel, *, stride: int | None = None, min_gain: float = MIN_GAIN,
                 max_trials: int = MAX_TRIALS):
        """``stride``: every how many reference pixels enter the fit (None: about `TARGET_PIXELS`);
        ``min_gain``, ``max_trials``: when the fit stops (`MIN_GAIN`, `MAX_TRIALS`; 0 and a large
        number run the iterations out)."""
        self.model = model
        self.min_gain, self.max_trials = float(min_gain), int(max_trials)
        self.layout = ParameterLayout.of(model)
        space = model.texture.space
        sampler = space.luma
        layout = space.layout
        # Reference pixels of the mesh on a grid of ``stride``; which of them count is decided per
        # frame, by where they fall in the image (`_Evaluation`).
        rows, cols = sampler.pixel_rows, sampler.pixel_cols
        if stride is None:
            stride = max(1, round(float(np.sqrt(len(rows) / TARGET_PIXELS))))
        self.stride = int(stride)
        self.pixels = np.flatnonzero((rows % stride == 0) & (cols % stride == 0))
        self.pixel_triangles = sampler.ids[rows[self.pixels], cols[self.pixels]]
        self.reference_areas = np.abs(triangle_areas(layout.points, layout.triangles))
        # Where the decoder's pasted face fades into the background (alpha < 1), the render's
        # error is about alpha times the texture's.
        self.alpha = space.alpha[rows[self.pixels], cols[self.pixels]].astype(np.float64)
        n = len(self.pixels)
        # Mesh vertices are a fixed linear map of the 68 landmarks (dense: the ring follows their
        # centroid), reference pixels a fixed barycentric map of 3 vertices each (sparse).
        self.extend = extend_landmarks(np.eye(N_LANDMARKS)[:, :, None].repeat(2, axis=2))[..., 0].T  # (V, 68)
        self.warp = sparse.csr_matrix((sampler.bary[self.pixels].ravel(),
                                       (np.repeat(np.arange(n), 3), sampler.vertex_index[self.pixels].ravel())),
                                      shape=(n, self.extend.shape[0]))
        pca = model.texture.pca
        self.mean = pca.mean[self.pixels]
        self.basis = pca.basis[self.pixels]
        # Parameters move in `codec.refine`'s search units: the damping is then even across them.
        self.units = np.concatenate([SEARCH_UNITS, SHAPE_UNIT_SIGMAS * model.shape.pca.sigmas])
        self.span_projector = np.linalg.pinv(self.basis)  # (n_g, P): least-squares b_g of a texture
        self.reference_shape_basis = model.shape.pca.basis.T.reshape(-1, N_LANDMARKS, 2)  # (n_s, 68, 2)
        # Each reference pixel is an affine combination of the landmarks (the rows of warp @ extend
        # sum to 1), so a landmark motion moves it by the same combination: per shape component,
        # the pixels' motion (P, n_s) in x and y, for b_s at unit scale and no rotation.
        pixel_map = self.warp @ self.extend  # (P, 68)
        self.pixel_shape_x = pixel_map @ self.reference_shape_basis[..., 0].T
        self.pixel_shape_y = pixel_map @ self.reference_shape_basis[..., 1].T

    # ------------------------------------------------------------------ geometry
    def landmarks(self, values: np.ndarray) -> np.ndarray:
        """The 68 image landmarks (pixels) of a (pose, b_s) vector (b_s clamped)."""
        return self.model.shape.to_image(values[self.layout.pose], values[self.layout.shape])

    def pixel_jacobian(self, values: np.ndarray, points: np.ndarray, along_x: np.ndarray,
                       along_y: np.ndarray) -> np.ndarray:
        """(P, 4 + n_s): ``along_x * dx/dp + along_y * dy/dp`` at the reference pixels, where
        (x, y) are where they fall in the image (``points`` (P, 2), pixels, at ``values``) and
        ``along_*`` (P,) what a pixel's motion in x and y is worth (an image gradient, say): the
        chain rule through the pose and the shape basis."""
        pose = values[self.layout.pose]
        rel_x, rel_y = points[:, 0] - pose[2], points[:, 1] - pose[3]
        scale = np.exp(pose[0])
        c, s = np.cos(pose[1]) * scale, np.sin(pose[1]) * scale
        out = np.empty((len(points), len(values)))
        out[:, 0] = along_x * rel_x + along_y * rel_y  # log scale
        out[:, 1] = along_y * rel_x - along_x * rel_y  # rotation
        out[:, 2], out[:, 3] = along_x, along_y  # translation
        out[:, POSE_SIZE:] = ((c * along_x + s * along_y)[:, None] * self.pixel_shape_x
                              + (c * along_y - s * along_x)[:, None] * self.pixel_shape_y)
        return out

    # ------------------------------------------------------------------ the fit
    def fit(self, frame: np.ndarray, values: np.ndarray, *, target: str = SADM,
            iterations: int = DEFAULT_ITERATIONS, starts: tuple[np.ndarray, ...] = (),
            region: np.ndarray | None = None) -> FitResult:
        """Fit (pose, b_s) to a YCrCb ``frame`` (H, W, 3) from ``values`` (4 + n_s, or longer: only
        the geometry is read) and any other ``starts`` (e.g. the previous frame's fit: the one with
        the lower canonical error is the start). ``target``: `SADM` or `SPAN`."""
        if target not in (SADM, SPAN):
            raise ValueError(f"fit target {target!r}: {SADM!r} or {SPAN!r}")
        geometry = self.layout.geometry
        candidates = [np.asarray(v, np.float64)[geometry].copy() for v in (values, *starts)]
        evaluate = self.evaluation(frame, candidates[0], target, region)
        states = [evaluate(c) for c in candidates]
        best = int(np.argmin([s.cost for s in states]))
        start, state = candidates[best], states[best]
        start_cost = state.cost
        step = np.zeros_like(start)
        damping = INITIAL_DAMPING
        taken = 0
        for _ in range(int(iterations)):
            taken += 1
            jacobian = evaluate.jacobian(start + step * self.units, state) * self.units
            normal, gradient = jacobian.T @ jacobian, jacobian.T @ state.residual
            diagonal = np.diag(np.diag(normal) + 1e-9)
            moved, gain = None, 0.0
            for _ in range(self.max_trials):
                if damping > MAX_DAMPING:
                    break
                delta = -np.linalg.solve(normal + damping * diagonal, gradient)
                trial = evaluate(start + (step + delta) * self.units)
                if trial.cost < state.cost:
                    gain = 1.0 - trial.cost / state.cost
                    step, state, moved = step + delta, trial, delta
                    damping = max(damping / 3, 1e-6)
                    break
                damping *= 4
            if moved is None or np.abs(moved).max() < CONVERGED_UNITS or gain < self.min_gain:
                break
        best_values = start + step * self.units
        best_values[self.layout.shape] = self.model.shape.pca.clamp(best_values[self.layout.shape])
        return FitResult(values=best_values, start_error=start_cost, error=state.cost, iterations=taken)

    def evaluation(self, frame: np.ndarray, values: np.ndarray, target: str = SADM,
                   region: np.ndarray | None = None) -> _Evaluation:
        """The residuals and Jacobians of one frame's fit: the frame's face box around the mesh at
        ``values`` and the scored region (the hull of ``region``, the landmarks at ``values`` when
        None), both fixed for the frame."""
        luma, offset = self._face_box(frame, values)
        region = self.landmarks(values) if region is None else np.asarray(region, np.float64)
        inside = cv2.GaussianBlur(hull_mask(region - offset, luma.shape[:2]).astype(np.float32), (0, 0),
                                  REGION_SIGMA)
        return _Evaluation(self, cv2.merge([luma, inside]), offset, target)

    def _face_box(self, frame: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Luma (h, w) float32 of the frame's face box, anti-aliased as `TextureSpace.sample` does,
        and the box's (x, y) offset in the frame (pixels)."""
        mesh = self.model.face_points(values[self.layout.pose], values[self.layout.shape])
        box, offset = self.model.texture.space.prefiltered_box(frame[..., 0], mesh, margin_px=BOX_MARGIN_PX)
        return box.astype(np.float32), offset


#: Where the Jacobian samples the box around each reference pixel: one pixel right, left, down and
#: up (x, y), for central differences.
_NEIGHBOURS = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]], np.float32)


@dataclass
class _State:
    """One evaluation: where the pixels fall, what they sample, their weights, the residual and its cost."""

    points: np.ndarray  # (P, 2) float32, box pixels (x, y)
    samples: np.ndarray  # (P, 2): luma, inside the region
    weights: np.ndarray  # (P,) square roots of the image pixels each stands for inside the region
    residual: np.ndarray  # (P,) weighted
    cost: float  # mean squared luma error over the region, levels^2
    texture: np.ndarray | None = None  # b_g at this point: SADM's, or the span's projection
    error: np.ndarray | None = None  # (P,) unweighted
    areas: np.ndarray | None = None  # (P,) square roots of the image area per reference pixel


class _Evaluation:
    """Residuals and Jacobians of one frame's fit (the frame's face box sampled at the pixels).

    The error is the image's: a reference pixel counts where it falls inside ``inside`` (the hull
    of the tracked landmarks, fixed in the image as the score's region is), weighted by the image
    area it stands for (its triangle's area in the image over that in the grid). A fixed region in
    the grid instead lets the fit shrink the face onto its smooth inside: on carphone that cost
    0.6 dB of the face PSNR the search gains, from a 2 % smaller face.

    ``image`` (h, w, 2) float32: the box's luma and the region's blurred mask. Their gradients
    (central differences) are sampled only where the Jacobian needs them, as the
    difference of bilinear samples one pixel either side: bilinear interpolation is linear in the
    pixels, so that is the interpolated central difference, without differencing the whole box.
    """

    def __init__(self, fitter: CanonicalFitter, image: np.ndarray, offset: np.ndarray, target: str):
        self.fitter, self.image, self.offset, self.target = fitter, image, offset, target

    def __call__(self, values: np.ndarray) -> _State:
        f = self.fitter
        mesh = f.extend @ (f.landmarks(values) - self.offset)
        points = (f.warp @ mesh).astype(np.float32)
        samples = remap_points(self.image, points)
        areas = np.sqrt(np.abs(triangle_areas(mesh, f.model.texture.space.layout.triangles)) / f.reference_areas)
        root_areas = areas[f.pixel_triangles]
        weights = f.alpha * np.clip(samples[:, 1], 0.0, 1.0) * root_areas
        total = max(float(weights @ weights), 1e-9)
        luma = samples[:, 0] - f.mean
        if self.target == SPAN:  # the frame's own texture, projected on the span (clamped, as b_g is)
            texture = f.model.texture.pca.clamp(f.span_projector @ luma)
        else:
            shape_params = f.model.shape.pca.clamp(values[f.layout.shape])
            texture = f.model.texture_params(shape_params, values[f.layout.pose])
        error = luma - f.basis @ texture
        residual = weights * error
        return _State(points, samples, weights, residual, float(residual @ residual) / total, texture, error,
                      root_areas)

    def gradients(self, state: _State) -> np.ndarray:
        """d/dx and d/dy (2, 2, P) of the luma and the region (second axis) at the state's pixels."""
        n = len(state.points)
        around = remap_points(self.image, (state.points[None, :, :] + _NEIGHBOURS[:, None, :]).reshape(-1, 2))
        around = around.reshape(4, n, 2)
        return 0.5 * np.stack([around[0] - around[1], around[2] - around[3]]).transpose(0, 2, 1)

    def jacobian(self, values: np.ndarray, state: _State) -> np.ndarray:
        """d(residual)/d(values) (P, 4 + n_s), per parameter unit (not yet per search unit)."""
        f = self.fitter
        (luma_dx, region_dx), (luma_dy, region_dy) = self.gradients(state)
        weights = state.weights
        # The region is fixed in the image: as the mesh moves, reference pixels move in and out of it.
        crossing = f.alpha * state.error * state.areas
        if self.target == SPAN:  # project-out: the span absorbs what it can of the image's change
            image_jac = f.pixel_jacobian(values, state.points + self.offset, luma_dx, luma_dy)
            error_jac = weights[:, None] * (image_jac - f.basis @ (f.span_projector @ image_jac))
            return error_jac + f.pixel_jacobian(values, state.points + self.offset, crossing * region_dx,
                                                crossing * region_dy)
        # SADM's texture moves with b_s and the pose: a forward difference of its prediction.
        steps = SADM_STEP_UNITS * f.units
        shifted = values[None, :] + np.diag(steps)
        shape_params = f.model.shape.pca.clamp(shifted[:, f.layout.shape])
        poses = shifted[:, f.layout.pose] if f.model.sadm.uses_pose else None
        texture_jac = (f.model.sadm.predict(shape_params, poses) - state.texture).T / steps  # (n_g, D)
        geometry_jac = f.pixel_jacobian(values, state.points + self.offset, weights * luma_dx + crossing * region_dx,
                                        weights * luma_dy + crossing * region_dy)
        return geometry_jac - weights[:, None] * (f.basis @ texture_jac)
