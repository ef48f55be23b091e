"""limo-infer's library side: a checkpoint, images and goals -> paths (JSON, CSV) and pictures.

Output folder: ``paths.json`` (settings, then per image its goals and paths), ``paths.csv`` (one row per
waypoint) and ``pictures/<image>.png`` (the paths projected into the camera image beside a bird's-eye view).
Paths are (G, 50, 3) [x, y, yaw] in the robot frame at the image time (metres, radians, 0.1 s apart).
"""

from __future__ import annotations

import csv
import logging
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lerobot_limo.camera import (
    EQUIDISTANT_MODELS,
    FRONT_MOUNT_XYZ,
    GROUND_Z_M,
    FisheyeCamera,
    PinholeCamera,
    camera_from_camera_info,
    mount_transform,
)
from lerobot_limo.io_utils import check_overwritable, replace_folder, write_json
from lerobot_limo.planning.config import PlannerConfig
from lerobot_limo.runtime import sources
from lerobot_limo.runtime.pictures import path_picture, write_png
from lerobot_limo.runtime.sources import InputError

logger = logging.getLogger("limo-infer")
PATHS_JSON = "paths.json"
PATHS_CSV = "paths.csv"
PICTURES = "pictures"
CAMERA_MODELS = ("auto", "equidistant", "pinhole", "grandtour")


@dataclass
class PolicyArgs:
    """The checkpoint (LeRobot's ``--policy.*`` flags).

    Args:
        path: pretrained_model folder (or a lerobot-train checkpoint folder holding one) or hub repo id.
        use_amp: reduced precision (bfloat16 on CPU): overrides the checkpoint's own setting when given.
        device: "cpu" or "cuda" (the torch backend).
    """

    path: str = ""
    use_amp: bool | None = None
    device: str = "cpu"


@dataclass
class CameraArgs:
    """How paths are projected into the image (only the pictures use it).

    Args:
        model: "auto" (the bag's CameraInfo, else the GrandTour front fisheye), "equidistant" or "pinhole"
            with ``K``/``D`` below, or "grandtour" (the GrandTour front HDR calibration).
        info_topic: CameraInfo topic of a bag (default: ``camera_info`` beside the image topic).
        K: ``[fx, fy, cx, cy]`` in pixels of a ``calibration_width`` x ``calibration_height`` image.
        D: distortion: equidistant ``[k1, k2, k3, k4]``; pinhole plumb_bob ``[k1, k2, p1, p2, k3]``.
        calibration_width / calibration_height: image size K refers to (default: the image's own).
        xyz: optical centre in the base frame, metres (default: GrandTour front, 0.43 m ahead, 0.17 m up).
        rpy_deg: mount roll, pitch (positive looks down), yaw of the camera against the base's +x, degrees.
        base_frame: base frame name used to look up the camera's pose in a bag's /tf_static; when found it
            replaces xyz/rpy_deg.
        ground_z_m: height of the ground in the base frame, where paths are drawn (ANYmal: -0.57 m).
    """

    model: str = "auto"
    info_topic: str = ""
    K: list[float] = field(default_factory=list)
    D: list[float] = field(default_factory=list)
    calibration_width: int = 0
    calibration_height: int = 0
    xyz: list[float] = field(default_factory=lambda: list(FRONT_MOUNT_XYZ))
    rpy_deg: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    base_frame: str = "base"
    ground_z_m: float = GROUND_Z_M

    def __post_init__(self):
        if self.model not in CAMERA_MODELS:
            raise ValueError(f"--camera.model={self.model!r}; expected one of {CAMERA_MODELS}")
        if self.model in ("equidistant", "pinhole") and len(self.K) != 4:
            raise ValueError(f"--camera.model={self.model} needs --camera.K=[fx,fy,cx,cy] (got {self.K})")
        if self.K and len(self.K) != 4:
            raise ValueError(f"--camera.K must be [fx, fy, cx, cy], got {self.K}")
        if len(self.xyz) != 3 or len(self.rpy_deg) != 3:
            raise ValueError("--camera.xyz and --camera.rpy_deg need three numbers each")


@dataclass
class InferConfig:
    """``limo-infer`` options.

    Args:
        policy: the checkpoint: ``--policy.path=DIR_OR_REPO``, ``--policy.use_amp=true``, ``--policy.device``.
        images: an image file, a folder of images, or a bag (ROS1 .bag, rosbag2 folder, .mcap or .db3).
        topic: the image topic of a bag (sensor_msgs/CompressedImage or Image); may be left out when the bag
            has one image topic.
        goals: goals [x, y, yaw] in the robot frame (m, rad): inline JSON ``'[[4,1,0],[3,-2,0.5]]'``, a CSV
            (x,y,yaw rows; an ``image`` column gives per-image goals) or a JSON file (a list for every image,
            or ``{image name: goals}``; bag images are named 000000, 000001, ...).
        output_dir: folder for paths.json, paths.csv and pictures/.
        backend: "torch" (LimoPolicy) or "onnx" (ONNX Runtime).
        onnx_path: the ONNX model for --backend=onnx (default: model.onnx in the checkpoint folder, else one is
            exported from the checkpoint into output_dir).
        threads: CPU threads (0: the library default): the ONNX Runtime session's; the limo-infer command
            also sets torch's (process-wide, so the library itself never does).
        stride: use every stride-th image (bags hold many).
        max_images: stop after this many images (0: all).
        pictures: write the pictures.
        camera: the camera model for the pictures (``--camera.*``).
        overwrite: replace an output_dir written by an earlier limo-infer run.
    """

    policy: PolicyArgs = field(default_factory=PolicyArgs)
    images: str = ""
    topic: str = ""
    goals: str = ""
    output_dir: Path = Path("outputs/limo_infer")
    backend: str = "torch"
    onnx_path: str = ""
    threads: int = 0
    stride: int = 1
    max_images: int = 0
    pictures: bool = True
    camera: CameraArgs = field(default_factory=CameraArgs)
    overwrite: bool = False

    def __post_init__(self):
        if not self.policy.path:
            raise ValueError("give the checkpoint: --policy.path=<pretrained_model folder or hub repo id>")
        if not self.images:
            raise ValueError("give the images: --images=<image file, folder or bag>")
        if not self.goals:
            raise ValueError(
                "give the goals: --goals='[[4,1,0],[3,-2,0.5]]' (x, y in m, yaw in rad), a CSV or a JSON file"
            )
        from lerobot_limo.runtime.backends import BACKENDS  # torch: not at the top, so --help is quick

        if self.backend not in BACKENDS:
            raise ValueError(f"--backend={self.backend!r}; expected one of {BACKENDS}")
        if self.stride < 1 or self.max_images < 0 or self.threads < 0:
            raise ValueError("--stride must be >= 1, --max_images and --threads >= 0")


# --------------------------------------------------------------------------------------------------------


ASPECT_TOLERANCE = 0.01  # relative aspect-ratio difference taken as rounding, not as another camera


@dataclass
class FittedCamera:
    """The camera model for one image size, and the centred crop of the image it describes.

    ``crop`` is ``(top, left, height, width)`` in the image, or None when the whole image is used.
    """

    camera: FisheyeCamera | PinholeCamera
    crop: tuple[int, int, int, int] | None = None

    def apply(self, rgb: np.ndarray) -> np.ndarray:
        if self.crop is None:
            return rgb
        top, left, h, w = self.crop
        return np.ascontiguousarray(rgb[top : top + h, left : left + w])


def calibrated_camera(
    args: CameraArgs, image_hw: tuple[int, int], bag: sources.BagImages | None
) -> FisheyeCamera | PinholeCamera:
    """The camera model at its own calibration size: flags, else the bag's CameraInfo (and TF), else the
    GrandTour front fisheye (1920 x 1280)."""
    height, width = image_hw
    pose = mount_transform(args.xyz, args.rpy_deg)
    info = None
    if args.model == "auto" and bag is not None:
        info = bag.camera_info(args.info_topic or None)
    if info is not None:
        frame = str(info.header.frame_id)
        tf_pose = bag.static_transform(args.base_frame, frame) if frame else None
        if tf_pose is not None:
            pose = tf_pose
        else:
            logger.info(
                "no static TF from %s to %s in the bag: camera pose from --camera.xyz/rpy_deg",
                args.base_frame,
                frame,
            )
        return camera_from_camera_info(info, pose, name=frame)
    if args.model in ("equidistant", "pinhole"):
        calib_w = args.calibration_width or width
        calib_h = args.calibration_height or height
        cls = FisheyeCamera if args.model in EQUIDISTANT_MODELS else PinholeCamera
        D = tuple(float(d) for d in args.D)
        D = (D + (0.0,) * 4)[:4] if cls is FisheyeCamera else D
        return cls("camera", calib_w, calib_h, tuple(float(k) for k in args.K), D, pose)
    return FisheyeCamera.grandtour_intrinsics("hdr_front", None, pose)


def fit_camera(
    camera: FisheyeCamera | PinholeCamera, image_hw: tuple[int, int], name: str = ""
) -> FittedCamera:
    """The camera model for images of ``image_hw``, never stretched (README "limo-infer").

    Same aspect ratio (within 1 %): the model is scaled to the image. Another aspect ratio: the image's
    largest centred window with the model's aspect ratio is used (cropped left and right for a wider image,
    top and bottom for a taller one), the model scaled uniformly onto it, and a note says so. The crop is
    what the policy sees and what the pictures show.
    """
    height, width = image_hw
    model_aspect = camera.width / camera.height
    aspect = width / height
    crop = None
    if abs(aspect / model_aspect - 1.0) > ASPECT_TOLERANCE:
        if aspect > model_aspect:
            w = max(1, round(height * model_aspect))
            crop = (0, (width - w) // 2, height, w)
        else:
            h = max(1, round(width / model_aspect))
            crop = ((height - h) // 2, 0, h, width)
        logger.warning(
            "note: %s is %dx%d (aspect %.2f) but the camera model is for %dx%d (aspect %.2f): using its "
            "centred %dx%d crop (top %d, left %d), the model scaled uniformly onto it, for the policy and the "
            "pictures; give this camera's calibration with --camera.* to use the whole image",
            name or "the image",
            width,
            height,
            aspect,
            camera.width,
            camera.height,
            model_aspect,
            crop[3],
            crop[2],
            crop[0],
            crop[1],
        )
        height, width = crop[2], crop[3]
    if (camera.height, camera.width) != (height, width):
        camera = camera.resized(height, width)
    return FittedCamera(camera, crop)


def make_camera(
    args: CameraArgs, image_hw: tuple[int, int], bag: sources.BagImages | None
) -> FisheyeCamera | PinholeCamera:
    """The camera model for images of ``image_hw`` (see `fit_camera` for an image of another aspect ratio)."""
    return fit_camera(calibrated_camera(args, image_hw, bag), image_hw).camera


def goal_reach_m(planner: PlannerConfig | None = None) -> float:
    """How far the training distribution's goals reach: the 5 s horizon (50 waypoints, 0.1 s apart) at the
    robot's top planar speed (the planner's upper bound on vx, vy): 5.1 m with the released bounds."""
    planner = planner or PlannerConfig()
    top_speed = float(np.hypot(planner.upper_bound[0], planner.upper_bound[1]))
    return planner.horizon * planner.dt * top_speed


def _make_backend(config: InferConfig, policy, staging: Path):
    from lerobot_limo.runtime.backends import OnnxPaths, TorchPaths

    if config.backend == "torch":
        return TorchPaths(policy, pretrained_path=str(_model_folder(config.policy.path)))
    from lerobot_limo.runtime.export import export_onnx

    onnx_path = (
        Path(config.onnx_path) if config.onnx_path else _model_folder(config.policy.path) / "model.onnx"
    )
    if config.onnx_path and not onnx_path.is_file():
        raise InputError(f"--onnx_path={onnx_path} does not exist (make one with limo-export)")
    if not onnx_path.is_file():
        onnx_path = staging / "model.onnx"
        logger.info("exporting the checkpoint to ONNX: %s", onnx_path)
        export_onnx(policy, onnx_path)
    return OnnxPaths(onnx_path, tuple(policy.config.image_size), threads=config.threads or None)


def _model_folder(path: str) -> Path:
    folder = Path(path)
    if (folder / "pretrained_model" / "config.json").is_file():
        return folder / "pretrained_model"
    return folder


def run_inference(config: InferConfig) -> dict:
    """Plan every image's goals and write the outputs; returns the summary written to paths.json."""
    from tqdm import tqdm

    from lerobot_limo.runtime.backends import load_policy

    output_dir = Path(config.output_dir)
    if output_dir.exists() and not (output_dir.is_dir() and not any(output_dir.iterdir())):
        if not config.overwrite:
            raise FileExistsError(f"--output_dir={output_dir} exists; pass --overwrite=true to replace it")
        check_overwritable(output_dir, marker_files=(PATHS_JSON,))
    goals = sources.parse_goals(config.goals)
    source = sources.ImageSource(config.images, config.topic or None)  # checked before the model loads
    bag = source.bag
    policy = load_policy(config.policy.path, config.policy.device, config.policy.use_amp)
    if len(policy.config.cameras) != 1:
        raise InputError(f"limo-infer feeds one camera; this checkpoint needs {policy.config.cameras}")

    output_dir.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{output_dir.name}.", dir=output_dir.parent))
    try:
        backend = _make_backend(config, policy, staging)
        if config.pictures:
            (staging / PICTURES).mkdir()
        frames, camera, timings = [], None, []
        total = -(-source.count // config.stride)
        if config.max_images:
            total = min(total, config.max_images)
        skipped = []
        reach = goal_reach_m()
        beyond_total = 0
        stems = source.output_stems()
        calibrated, fitted, fitted_hw = None, None, None
        stream = source.images(config.stride, config.max_images or None)
        for image in tqdm(stream, total=total, unit="image", desc="limo-infer"):
            image_goals = goals.for_image(image.name)
            if image_goals is None:
                skipped.append(image.name)
                continue
            if fitted_hw != image.rgb.shape[:2]:  # one model per image size, never stretched
                calibrated = calibrated or calibrated_camera(config.camera, image.rgb.shape[:2], bag)
                fitted_hw = image.rgb.shape[:2]
                fitted = fit_camera(calibrated, fitted_hw, image.name)
            rgb = fitted.apply(image.rgb)
            camera = fitted.camera
            beyond = [int(g) for g in np.flatnonzero(np.hypot(image_goals[:, 0], image_goals[:, 1]) > reach)]
            if beyond:
                beyond_total += len(beyond)
                logger.warning(
                    "note: %s: goal(s) %s lie beyond %.1f m (the 5 s horizon at the robot's top speed), outside "
                    "the training distribution: their paths are flagged in paths.json (goals_beyond_reach)",
                    image.name,
                    beyond,
                    reach,
                )
            start = time.perf_counter()
            paths = backend([rgb], image_goals)
            timings.append(time.perf_counter() - start)
            stem = stems.get(image.name, Path(image.name).stem)
            frames.append(
                {
                    "image": image.name,
                    "source": image.source,
                    "timestamp_s": image.timestamp_s,
                    "crop": fitted.crop,
                    "goals": image_goals,
                    "goals_beyond_reach": beyond,
                    "paths": paths,
                    "picture": f"{PICTURES}/{stem}.png" if config.pictures else None,
                }
            )
            if config.pictures:
                picture = path_picture(rgb, camera, paths, image_goals, config.camera.ground_z_m)
                write_png(staging / PICTURES / f"{stem}.png", picture)
        if not frames:
            hint = (
                f"; per-image goals name {sorted(goals.per_image)[:5]}, images are named like {skipped[:3]}"
                if skipped
                else ""
            )
            raise InputError(f"no image was planned{hint}")
        summary = {
            "policy": config.policy.path,
            "backend": backend.name,
            "use_amp": bool(policy.config.use_amp) and backend.name == "torch",  # ONNX Runtime runs fp32
            "images": config.images,
            "topic": bag.topic if bag is not None else None,
            "camera": None
            if camera is None
            else {
                "model": type(camera).__name__,
                **camera.camera_info(),
                "T_base_camera": camera.T_base_camera,
            },
            "goal_reach_m": reach,
            "num_goals_beyond_reach": beyond_total,
            "num_images": len(frames),
            "skipped_without_goals": skipped,
            "median_ms_per_image": 1e3 * float(np.median(timings)),
            "frames": frames,
        }
        write_json(staging / PATHS_JSON, summary)
        _write_csv(staging / PATHS_CSV, frames)
        replace_folder(staging, output_dir)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return summary


def _write_csv(path: Path, frames: list[dict]) -> None:
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(
            [
                "image",
                "timestamp_s",
                "goal_index",
                "goal_x",
                "goal_y",
                "goal_yaw",
                "waypoint",
                "t_s",
                "x",
                "y",
                "yaw",
                "beyond_reach",
            ]
        )
        for frame in frames:
            beyond = set(frame["goals_beyond_reach"])
            for g, (goal, path_g) in enumerate(zip(frame["goals"], frame["paths"], strict=True)):
                for w, (x, y, yaw) in enumerate(path_g):
                    writer.writerow(
                        [
                            frame["image"],
                            frame["timestamp_s"],
                            g,
                            *(f"{v:.4f}" for v in goal),
                            w,
                            f"{0.1 * (w + 1):.1f}",
                            f"{x:.4f}",
                            f"{y:.4f}",
                            f"{yaw:.4f}",
                            int(g in beyond),
                        ]
                    )
