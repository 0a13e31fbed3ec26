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
  differences, once a frame) sampled through the warp, ``dx/dp`` from the analytic landmark
  derivatives through the same fixed sparse matrix, minus ``dT/dp``;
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

    def __init__(self, model: FaceModel, *, stride: int | None = None):
        self.model = model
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

    # ------------------------------------------------------------------ geometry
    def landmarks(self, values: np.ndarray) -> np.ndarray:
        """The 68 image landmarks (pixels) of a (pose, b_s) vector (b_s clamped)."""
        return self.model.shape.to_image(values[self.layout.pose], values[self.layout.shape])

    def landmark_jacobian(self, values: np.ndarray) -> np.ndarray:
        """d(landmarks)/d(values) (68, 2, 4 + n_s) in pixels per parameter unit (b_s unclamped)."""
        pose = values[self.layout.pose]
        points = self.landmarks(values)
        rel = points - pose[2:4]
        jac = np.empty((N_LANDMARKS, 2, len(values)))
        jac[:, :, 0] = rel  # log scale
        jac[:, 0, 1], jac[:, 1, 1] = -rel[:, 1], rel[:, 0]  # rotation
        jac[:, :, 2] = [1.0, 0.0]
        jac[:, :, 3] = [0.0, 1.0]
        scale = np.exp(pose[0])
        c, s = np.cos(pose[1]) * scale, np.sin(pose[1]) * scale
        b = self.reference_shape_basis
        jac[:, 0, POSE_SIZE:] = (c * b[..., 0] - s * b[..., 1]).T
        jac[:, 1, POSE_SIZE:] = (s * b[..., 0] + c * b[..., 1]).T
        return jac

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
        image, offset = self._face_box(frame, candidates[0])
        region = self.landmarks(candidates[0]) if region is None else np.asarray(region, np.float64)
        inside = cv2.GaussianBlur(hull_mask(region - offset, image.shape[:2]).astype(np.float32), (0, 0),
                                  REGION_SIGMA)
        evaluate = _Evaluation(self, cv2.merge([image, inside, *_gradients(inside)]), offset, target)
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
            moved = None
            while damping <= MAX_DAMPING:
                delta = -np.linalg.solve(normal + damping * np.diag(np.diag(normal) + 1e-9), gradient)
                trial = evaluate(start + (step + delta) * self.units)
                if trial.cost < state.cost:
                    step, state, moved = step + delta, trial, delta
                    damping = max(damping / 3, 1e-6)
                    break
                damping *= 4
            if moved is None or np.abs(moved).max() < CONVERGED_UNITS:
                break
        best_values = start + step * self.units
        best_values[self.layout.shape] = self.model.shape.pca.clamp(best_values[self.layout.shape])
        return FitResult(values=best_values, start_error=start_cost, error=state.cost, iterations=taken)

    def _face_box(self, frame: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Luma and its x, y gradients (h, w, 3) float32 of the frame's face box, anti-aliased as
        `TextureSpace.sample` does, and the box's (x, y) offset in the frame (pixels)."""
        mesh = self.model.face_points(values[self.layout.pose], values[self.layout.shape])
        box, offset = self.model.texture.space.prefiltered_box(frame[..., 0], mesh, margin_px=BOX_MARGIN_PX)
        luma = box.astype(np.float32)
        return cv2.merge([luma, *_gradients(luma)]), offset


def _gradients(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Central differences d/dx, d/dy (per pixel) of a float32 image, edges replicated."""
    dx = cv2.Sobel(image, cv2.CV_32F, 1, 0, ksize=1, scale=0.5, borderType=cv2.BORDER_REPLICATE)
    dy = cv2.Sobel(image, cv2.CV_32F, 0, 1, ksize=1, scale=0.5, borderType=cv2.BORDER_REPLICATE)
    return dx, dy


@dataclass
class _State:
    """One evaluation: what the pixels sample, their weights, the residual and its cost."""

    samples: np.ndarray  # (P, 3): luma, d/dx, d/dy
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
    """

    def __init__(self, fitter: CanonicalFitter, image: np.ndarray, offset: np.ndarray, target: str):
        self.fitter, self.image, self.offset, self.target = fitter, image, offset, target

    def __call__(self, values: np.ndarray) -> _State:
        f = self.fitter
        mesh = f.extend @ (f.landmarks(values) - self.offset)
        samples = remap_points(self.image, f.warp @ mesh)
        areas = np.abs(triangle_areas(mesh, f.model.texture.space.layout.triangles)) / f.reference_areas
        weights = f.alpha * np.clip(samples[:, 3], 0.0, 1.0) * np.sqrt(areas[f.pixel_triangles])
        total = max(float(weights @ weights), 1e-9)
        if self.target == SPAN:  # the frame's own texture, projected on the span (clamped, as b_g is)
            texture = f.model.texture.pca.clamp(f.span_projector @ (samples[:, 0] - f.mean))
        else:
            shape_params = f.model.shape.pca.clamp(values[f.layout.shape])
            texture = f.model.texture_params(shape_params, values[f.layout.pose])
        error = samples[:, 0] - f.mean - f.basis @ texture
        residual = weights * error
        return _State(samples, weights, residual, float(residual @ residual) / total, texture, error,
                      np.sqrt(areas[f.pixel_triangles]))

    def jacobian(self, values: np.ndarray, state: _State) -> np.ndarray:
        """d(residual)/d(values) (P, 4 + n_s), per parameter unit (not yet per search unit)."""
        f = self.fitter
        landmark_jac = f.landmark_jacobian(values)  # (68, 2, D)
        d = landmark_jac.shape[2]
        vertex_jac = f.extend @ landmark_jac.reshape(N_LANDMARKS, 2 * d)  # (V, 2D)
        pixel_jac = f.warp @ vertex_jac
        dx, dy = pixel_jac[:, :d], pixel_jac[:, d:]
        image_jac = state.samples[:, 1:2] * dx + state.samples[:, 2:3] * dy
        weights = state.weights[:, None]
        if self.target == SPAN:  # project-out: the span absorbs what it can of the change
            error_jac = weights * (image_jac - f.basis @ (f.span_projector @ image_jac))
        else:
            # SADM's texture moves with b_s and the pose: a forward difference of its prediction.
            steps = SADM_STEP_UNITS * f.units
            shifted = values[None, :] + np.diag(steps)
            shape_params = f.model.shape.pca.clamp(shifted[:, f.layout.shape])
            poses = shifted[:, f.layout.pose] if f.model.sadm.uses_pose else None
            texture_jac = (f.model.sadm.predict(shape_params, poses) - state.texture).T / steps  # (n_g, D)
            error_jac = weights * (image_jac - f.basis @ texture_jac)
        # The region is fixed in the image: as the mesh moves, reference pixels move in and out of it.
        region_jac = state.samples[:, 4:5] * dx + state.samples[:, 5:6] * dy
        error_jac += (f.alpha * state.error * state.areas)[:, None] * region_jac
        return error_jac
