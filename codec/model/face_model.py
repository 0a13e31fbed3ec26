"""The trained person-specific `FaceModel`: train, save, load, and `render(pose, b_s)`.

The model, not its caller, knows how parameters become pixels (as ``AAM.instance`` in menpofit):

    pose, b_s  ->  shape (Eq. 1)  ->  b_g = SADM(b_s)  ->  g (Eq. 2)  ->  warp  ->  compose  ->  frame

Model files are one ``.npz`` (no pickles: loaded with ``allow_pickle=False``); every array's name,
dtype and shape is checked from the file's headers before any is read, and the total is capped
(`codec.model.model_file`), then the ``format`` and ``version`` entries; a file from another format
version is refused with a message saying so.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np
from threadpoolctl import threadpool_limits

from bitstream.checksum import canonical_array_bytes, model_fingerprint
from codec.errors import SadmError
from codec.model.compose import (
    BACKGROUNDS,
    SEAMS,
    Backdrop,
    FrameMesh,
    background_plate,
    compose_background,
    paste_face,
)
from codec.model.mesh import extend_landmarks, triangulate
from codec.model.model_file import read_model_arrays
from codec.model.pca import Pca
from codec.model.sadm import DEFAULT_REGRESSOR, Sadm, SelectionReport, fit_sadm
from codec.model.shape import ShapeModel, apply_pose, fit_shape_model
from codec.model.texture import (
    CANONICAL_IOD_PX,
    TextureLayout,
    TextureModel,
    TextureSpace,
    canonical_scale,
    fit_texture_model,
)
from codec.progress import progress
from codec.video import AtomicPath

MODEL_FORMAT = "sadm-model"
#: 3: the texture is sampled in the canonical frame (issue 16; `codec.model.texture`), so a version-2
#: model's texture grid is at its camera's scale and is refused: retrain.
MODEL_VERSION = 3
DEFAULT_SHAPE_COMPONENTS = 5
DEFAULT_TEXTURE_COMPONENTS = 30


@dataclass
class TrainConfig:
    """What to build: component counts (or variance fractions) and the regressor."""

    shape_components: int | None = DEFAULT_SHAPE_COMPONENTS
    shape_variance: float | None = None
    texture_components: int | None = DEFAULT_TEXTURE_COMPONENTS
    texture_variance: float | None = None
    regressor: str = DEFAULT_REGRESSOR
    #: Feed the pose to SADM as well as b_s.
    pose_input: bool = True
    #: Inter-ocular distance of the mean shape in the texture grid, texture pixels (the canonical
    #: frame); None samples at the camera's scale (one texture pixel per pixel of the mean face).
    canonical_iod: float | None = CANONICAL_IOD_PX


@dataclass
class TrainReport:
    """What `train` built, for printing."""

    frames: int
    shape_components: int
    shape_variance_kept: float
    texture_components: int
    texture_variance_kept: float
    regressor: str
    selection: SelectionReport | None
    neutral_index: int
    seconds: float


@dataclass
class FaceModel:
    """Everything the decoder needs to turn (pose, b_s[, b_g]) into a frame."""

    shape: ShapeModel
    texture: TextureModel
    sadm: Sadm
    neutral_frame: np.ndarray  # (H, W, 3) uint8 YCrCb
    neutral_landmarks: np.ndarray  # (68, 2) pixels
    neutral_pose: np.ndarray  # (4,)
    plate: np.ndarray  # (H, W, 3) uint8 YCrCb: the scene without the person
    frame_mesh: FrameMesh
    fps: Fraction
    meta: dict = field(default_factory=dict)
    #: Training frames' parameters, kept so SADM can be refitted (`refit_sadm`); not needed to decode.
    training: TrainingData | None = None

    # ------------------------------------------------------------------ geometry and synthesis
    @property
    def width(self) -> int:
        return int(self.neutral_frame.shape[1])

    @property
    def height(self) -> int:
        return int(self.neutral_frame.shape[0])

    def analyse(self, landmarks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Encoder side: (pose (4,), clamped b_s) of one frame's image landmarks (68, 2)."""
        return self.shape.pose_and_params(landmarks)

    def face_points(self, pose: np.ndarray, shape_params: np.ndarray) -> np.ndarray:
        """The extended face mesh (105, 2) in image pixels for a pose and b_s."""
        return extend_landmarks(self.shape.to_image(pose, shape_params))

    def texture_params(self, shape_params: np.ndarray, pose: np.ndarray | None = None) -> np.ndarray:
        """SADM: b_g predicted from b_s [and the pose] (clamped)."""
        return self.sadm.predict(shape_params, pose if self.sadm.uses_pose else None)

    def render(self, pose: np.ndarray, shape_params: np.ndarray, texture_params: np.ndarray | None = None,
               *, seam: str = "feather", background: str = "layered",
               texture_vector: np.ndarray | None = None, plate_motion=None,
               backdrop: Backdrop | None = None) -> np.ndarray:
        """The decoded frame (H, W, 3) uint8 YCrCb.

        ``texture_params`` (b_g) replaces the SADM prediction when given (texture updating); pass
        zeros for the mean texture only. ``texture_vector`` (a whole shape-normalised texture,
        ``texture.space.size`` values) bypasses the texture PCA altogether: a diagnostic, for the
        ceiling of warping and pasting. ``background``: ``layered`` (default) moves the neutral
        frame's head with the pose over the person-free plate; ``warp`` warps the whole neutral
        frame (drags scenery near the head along); ``static`` pastes on the unmoved neutral frame
        (the ghost-head baseline). ``plate_motion``: how the background layer moves the ``layered``
        plate (`codec.motion.body.PlateMotion`: the camera's affine, the body's). ``backdrop``:
        what to draw on instead of the model's own (`backdrop`): a refreshed plate
        (`codec.conventional.plate`), a decoded picture of the person (`codec.surround`).
        """
        if seam not in SEAMS:
            raise SadmError(f"--seam {seam!r}: choose one of {', '.join(SEAMS)}")
        if background not in BACKGROUNDS:
            raise SadmError(f"--background {background!r}: choose one of {', '.join(BACKGROUNDS)}")
        face = self.face_points(pose, shape_params)
        if texture_vector is not None:
            g = np.asarray(texture_vector, dtype=np.float32)
        else:
            if texture_params is None:
                texture_params = self.texture_params(shape_params, pose)
            g = self.texture.reconstruct(texture_params)
        rgba = np.dstack([self.texture.space.to_image(g), self.texture.space.alpha])
        backdrop = self.backdrop if backdrop is None else backdrop
        target = backdrop.mesh.target_points(face, pose)
        canvas = compose_background(backdrop.neutral, backdrop.plate, backdrop.mesh, target, background, plate_motion)
        layout = self.texture.space.layout
        # The canvas is a new frame unless the background is the neutral frame itself (``static``).
        return paste_face(canvas, rgba, layout.points, layout.triangles, face, seam=seam,
                          in_place=canvas is not backdrop.neutral)

    @property
    def backdrop(self) -> Backdrop:
        """The model's own backdrop: its neutral frame over its person-free plate."""
        return Backdrop(self.neutral_frame, self.plate, self.frame_mesh)

    def head_band(self, pose: np.ndarray, shape_params: np.ndarray) -> np.ndarray:
        """The head band's points (27, 2) image pixels for a frame's pose and b_s: the region that
        moves with the head (`codec.model.compose`)."""
        target = self.frame_mesh.target_points(self.face_points(pose, shape_params), pose)
        return self.frame_mesh.band_points(target)

    # ------------------------------------------------------------------ persistence
    def to_arrays(self) -> dict[str, np.ndarray]:
        """All arrays of the model, by name (what the ``.npz`` holds, header included)."""
        layout = self.texture.space.layout
        arrays = {
            "format": np.array(MODEL_FORMAT),
            "version": np.array(MODEL_VERSION),
            "meta": np.array(json.dumps(self.meta, sort_keys=True)),
            "fps": np.array([self.fps.numerator, self.fps.denominator], np.int64),
            "shape_mean": self.shape.pca.mean,
            "shape_basis": self.shape.pca.basis,
            "shape_eigenvalues": self.shape.pca.eigenvalues,
            "shape_total_variance": np.array(self.shape.pca.total_variance),
            "texture_points": layout.points,
            "texture_triangles": layout.triangles,
            "texture_grid": np.array([layout.height, layout.width], np.int64),
            "texture_mean": self.texture.pca.mean.astype(np.float32),
            "texture_basis": self.texture.pca.basis.astype(np.float32),
            "texture_eigenvalues": self.texture.pca.eigenvalues,
            "texture_total_variance": np.array(self.texture.pca.total_variance),
            "neutral_frame": self.neutral_frame,
            "neutral_landmarks": self.neutral_landmarks,
            "neutral_pose": self.neutral_pose,
            "plate": self.plate,
            "mesh_neutral_points": self.frame_mesh.neutral_points,
            "mesh_band_reference": self.frame_mesh.band_reference,
            "mesh_border": self.frame_mesh.border,
            "mesh_triangles": self.frame_mesh.triangles,
            "mesh_head_triangles": self.frame_mesh.head_triangles,
        }
        arrays.update(self.sadm.to_npz())
        if self.training is not None:
            arrays.update(self.training.to_npz())
        return arrays

    def decoder_arrays(self) -> dict[str, np.ndarray]:
        """The arrays a decoder needs (everything but the training parameters)."""
        return {k: v for k, v in self.to_arrays().items() if not k.startswith("train_")}

    def fingerprint(self) -> bytes:
        """The model's id in a stream header (``FINGERPRINT_BYTES``, 8): `model_fingerprint`
        (BLAKE2b) over the `canonical_array_bytes` of its decoder arrays (name, dtype, shape,
        bytes, sorted by name), the one scheme the compact form's bytes use too. It replaced a
        SHA-256 over the same arrays (issue 14): a stream coded against a model file before that
        names the file by its old fingerprint and is refused as not matching; re-encode it."""
        return model_fingerprint(canonical_array_bytes(self.decoder_arrays()))

    def size_report(self) -> dict[str, int]:
        """Uncompressed bytes by part: shape, texture, sadm, images (neutral frame + plate), mesh,
        training (parameters kept for refitting), header."""
        groups = {"shape": "shape", "texture": "texture", "sadm": "sadm", "neutral": "images", "plate": "images",
                  "mesh": "mesh", "train": "training"}
        parts: dict[str, int] = {}
        for name, value in self.to_arrays().items():
            part = next((g for prefix, g in groups.items() if name.startswith(prefix)), "header")
            parts[part] = parts.get(part, 0) + int(np.asarray(value).nbytes)
        return parts

    def save(self, path: str | os.PathLike) -> int:
        """Write the model atomically; returns the file size in bytes."""
        path = str(path)
        if not path.endswith(".npz"):
            raise SadmError(f"{path}: model files must end in .npz")
        with AtomicPath(path) as tmp, open(tmp.path, "wb") as handle:
            np.savez_compressed(handle, **self.to_arrays())
        return os.path.getsize(path)

    @classmethod
    def load(cls, path: str | os.PathLike) -> FaceModel:
        """Read a model file, refusing other formats and versions with a one-line message (each
        array's name, dtype and shape are checked before any is read: `codec.model.model_file`)."""
        path = str(path)
        if not os.path.isfile(path):
            raise SadmError(f"{path}: no such model file")
        return cls.from_arrays(read_model_arrays(path), path)

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], where: str = "model") -> FaceModel:
        if "format" not in arrays or str(arrays["format"]) != MODEL_FORMAT:
            raise SadmError(f"{where}: not a sadm model file (no '{MODEL_FORMAT}' header)")
        version = int(arrays.get("version", -1))
        if version != MODEL_VERSION:
            raise SadmError(
                f"{where}: model format version {version}, but this sadm reads version {MODEL_VERSION}; "
                "retrain the model with this version"
            )
        try:
            return cls._from_checked_arrays(arrays)
        except (KeyError, ValueError, IndexError, TypeError, np.linalg.LinAlgError) as exc:
            raise SadmError(f"{where}: damaged model file ({type(exc).__name__}: {exc})") from None

    @classmethod
    def _from_checked_arrays(cls, a: dict[str, np.ndarray]) -> FaceModel:
        shape_pca = Pca(mean=a["shape_mean"].astype(np.float64), basis=a["shape_basis"].astype(np.float64),
                        eigenvalues=a["shape_eigenvalues"].astype(np.float64),
                        total_variance=float(a["shape_total_variance"]))
        shape = ShapeModel(mean=shape_pca.mean.reshape(-1, 2), pca=shape_pca)
        grid = a["texture_grid"]
        layout = TextureLayout(points=a["texture_points"].astype(np.float64),
                               triangles=a["texture_triangles"].astype(np.int32),
                               height=int(grid[0]), width=int(grid[1]))
        space = TextureSpace(layout)
        texture_pca = Pca(mean=a["texture_mean"].astype(np.float64), basis=a["texture_basis"].astype(np.float64),
                          eigenvalues=a["texture_eigenvalues"].astype(np.float64),
                          total_variance=float(a["texture_total_variance"]))
        if texture_pca.mean.shape[0] != space.size or texture_pca.basis.shape[0] != space.size:
            raise ValueError("texture basis does not match the texture grid")
        texture = TextureModel(space=space, pca=texture_pca)
        sadm = Sadm.from_npz(a, shape_pca.sigmas, texture_pca.sigmas)
        mesh = FrameMesh(neutral_points=a["mesh_neutral_points"].astype(np.float64),
                         band_reference=a["mesh_band_reference"].astype(np.float64),
                         border=a["mesh_border"].astype(np.float64),
                         triangles=a["mesh_triangles"].astype(np.int32),
                         head_triangles=a["mesh_head_triangles"].astype(np.int32))
        neutral = np.ascontiguousarray(a["neutral_frame"])
        if neutral.dtype != np.uint8 or neutral.ndim != 3 or neutral.shape[2] != 3:
            raise ValueError("neutral frame must be (H, W, 3) uint8")
        plate = np.ascontiguousarray(a["plate"])
        if plate.shape != neutral.shape or plate.dtype != np.uint8:
            raise ValueError("background plate must match the neutral frame")
        fps = Fraction(int(a["fps"][0]), int(a["fps"][1]))
        return cls(shape=shape, texture=texture, sadm=sadm, neutral_frame=neutral,
                   neutral_landmarks=a["neutral_landmarks"].astype(np.float64),
                   neutral_pose=a["neutral_pose"].astype(np.float64), plate=plate, frame_mesh=mesh, fps=fps,
                   meta=json.loads(str(a["meta"])), training=TrainingData.from_npz(a))

    def refit_sadm(self, kind: str, where: str = "model", *, pose_input: bool | None = None,
                   pose_terms: tuple[int, ...] | None = None) -> FaceModel:
        """A copy whose SADM is refitted with regressor ``kind`` on the stored training parameters
        (with or without the pose as input, and which of its entries; default: as now)."""
        if self.training is None:
            raise SadmError(f"{where}: holds no training parameters, so SADM cannot be refitted")
        use_pose = self.sadm.uses_pose if pose_input is None else pose_input
        data = self.training
        sadm, _ = fit_sadm(data.shape_params, data.texture_params, self.shape.pca.sigmas,
                           self.texture.pca.sigmas, kind, poses=data.poses if use_pose else None,
                           pose_terms=self.sadm.pose_terms if pose_terms is None else pose_terms)
        return FaceModel(**{**self.__dict__, "sadm": sadm, "meta": dict(self.meta, regressor=sadm.kind)})


@dataclass
class TrainingData:
    """Per-frame parameters of the training frames (kept for refitting and for the paper's tables)."""

    poses: np.ndarray
    shape_params: np.ndarray
    texture_params: np.ndarray
    textures: np.ndarray | None = None  # (M, size) texture vectors; not saved

    def to_npz(self) -> dict[str, np.ndarray]:
        return {"train_poses": self.poses, "train_shape_params": self.shape_params,
                "train_texture_params": self.texture_params}

    @classmethod
    def from_npz(cls, a: dict[str, np.ndarray]) -> TrainingData | None:
        if "train_poses" not in a:
            return None
        return cls(poses=a["train_poses"].astype(np.float64), shape_params=a["train_shape_params"].astype(np.float64),
                   texture_params=a["train_texture_params"].astype(np.float64))


def train(frames: np.ndarray, landmarks: np.ndarray, fps: Fraction, config: TrainConfig | None = None,
          *, meta: dict | None = None) -> tuple[FaceModel, TrainReport, TrainingData]:
    """Build a person-specific model from training frames (M, H, W, 3) YCrCb and their landmarks (M, 68, 2).

    Frames whose landmarks are NaN (no face found) are left out.
    """
    # One BLAS thread: a multi-threaded BLAS may split sums differently with the thread count, and
    # training makes discrete choices (components kept, hyper-parameters) on those sums (issue 13).
    with threadpool_limits(limits=1, user_api="blas"):
        return _train(frames, landmarks, fps, config or TrainConfig(), meta)


def _train(frames: np.ndarray, landmarks: np.ndarray, fps: Fraction, config: TrainConfig,
           meta: dict | None) -> tuple[FaceModel, TrainReport, TrainingData]:
    started = time.perf_counter()
    usable = np.isfinite(landmarks).all(axis=(1, 2))
    if usable.sum() < 3:
        raise SadmError(f"training: a face was found on {int(usable.sum())} frames; at least 3 are needed")
    frames, landmarks = frames[usable], landmarks[usable]
    shape, poses, shape_params = fit_shape_model(landmarks, components=config.shape_components,
                                                 variance=config.shape_variance)
    layout_points = extend_landmarks(shape.mean)
    layout = TextureLayout.from_mean_shape(layout_points, triangulate(layout_points),
                                           canonical_scale(shape.mean, config.canonical_iod))
    space = TextureSpace(layout)
    # Sample each frame with the mesh the DECODER will see (the model's shape), so the texture
    # model also absorbs what the few shape components leave out.
    textures = np.stack([
        space.sample(frames[i], extend_landmarks(shape.to_image(poses[i], shape_params[i])))
        for i in progress(range(len(frames)), len(frames), "train")
    ])
    texture, texture_params = fit_texture_model(textures, space, components=config.texture_components,
                                                variance=config.texture_variance)
    sadm, selection = fit_sadm(shape_params, texture_params, shape.pca.sigmas, texture.pca.sigmas,
                               config.regressor, poses=poses if config.pose_input else None)
    neutral_index = int(np.argmin(((shape_params / shape.pca.sigmas) ** 2).sum(axis=1)))
    neutral_pose = poses[neutral_index]
    neutral_landmarks = shape.to_image(neutral_pose, shape_params[neutral_index])
    height, width = frames.shape[1:3]
    mesh = FrameMesh.build(neutral_landmarks, neutral_pose, width, height)
    bands = np.stack([apply_pose(mesh.band_reference, pose) for pose in poses])
    plate = background_plate(frames, bands, frames[neutral_index])
    data = TrainingData(poses=poses, shape_params=shape_params, texture_params=texture_params, textures=textures)
    model = FaceModel(shape=shape, texture=texture, sadm=sadm, neutral_frame=frames[neutral_index].copy(),
                      neutral_landmarks=neutral_landmarks, neutral_pose=neutral_pose, plate=plate,
                      frame_mesh=mesh,
                      fps=fps, meta=dict(meta or {}, regressor=sadm.kind), training=data)
    report = TrainReport(frames=len(frames), shape_components=shape.n_components,
                         shape_variance_kept=shape.pca.variance_kept, texture_components=texture.n_components,
                         texture_variance_kept=texture.pca.variance_kept, regressor=sadm.kind,
                         selection=selection, neutral_index=neutral_index,
                         seconds=time.perf_counter() - started)
    return model, report, data
