"""What limo-infer reads: camera images (a file, a folder, or an image topic of a ROS1/ROS2 bag), the
camera's model (from the bag's CameraInfo and TF, or given), and the goals for each image.

Every bad input is an ``InputError`` whose message names the file, topic or field and what was expected.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")
BAG_SUFFIXES = (".bag", ".mcap", ".db3")
IMAGE_MSG_TYPES = ("sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/Image")
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"
# sensor_msgs/Image encodings LiMo can take (colour, 8 bit); channel count and whether the order is BGR.
COLOUR_ENCODINGS = {
    "rgb8": (3, False),
    "bgr8": (3, True),
    "rgba8": (4, False),
    "bgra8": (4, True),
    "8uc3": (3, True),
}


class InputError(ValueError):
    """A bad input of limo-infer: the message says which one and what was expected."""


@dataclass
class CameraImage:
    """One image to plan on: RGB (H, W, 3) uint8, a name for the outputs, where it came from."""

    name: str
    rgb: np.ndarray
    source: str
    timestamp_s: float | None = None


# --------------------------------------------------------------------------------------------------------
# Images


def is_bag(path: Path) -> bool:
    """A ROS1 .bag, a rosbag2 file (.mcap/.db3) or a rosbag2 folder (with its metadata.yaml)."""
    return path.suffix.lower() in BAG_SUFFIXES or (path.is_dir() and (path / "metadata.yaml").is_file())


def decode_colour_image(data: bytes | np.ndarray, where: str) -> np.ndarray:
    """RGB uint8 (H, W, 3) from encoded bytes; an InputError for anything that is not a colour image."""
    buffer = np.frombuffer(data, dtype=np.uint8) if isinstance(data, bytes | bytearray | memoryview) else data
    image = cv2.imdecode(np.asarray(buffer, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InputError(f"{where} is not a readable image (expected a JPEG, PNG or other OpenCV image file)")
    return _to_rgb(image, where, bgr=True)


def _to_rgb(image: np.ndarray, where: str, bgr: bool) -> np.ndarray:
    if image.dtype != np.uint8:
        raise InputError(
            f"{where} is a {image.dtype} image with {1 if image.ndim == 2 else image.shape[2]} channel(s) "
            "(a depth or thermal map?); LiMo needs an 8-bit colour camera image"
        )
    if image.ndim == 2 or image.shape[2] == 1:
        raise InputError(f"{where} is a single-channel (grey) image; LiMo needs an 8-bit colour camera image")
    colour = image[..., :3]
    return np.ascontiguousarray(colour[..., ::-1] if bgr else colour)


def read_image_file(path: Path) -> CameraImage:
    try:
        data = path.read_bytes()
    except OSError as err:
        raise InputError(f"cannot read image {path}: {err.strerror or err}") from None
    return CameraImage(path.name, decode_colour_image(data, str(path)), str(path))


def image_files(folder: Path) -> list[Path]:
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise InputError(f"--images={folder} holds no image files (looked for {', '.join(IMAGE_SUFFIXES)})")
    return files


def output_stems(names: list[str]) -> dict[str, str]:
    """A distinct file stem for every image name (the pictures' names): the name's stem, or, where two
    names share it (``x.jpeg`` and ``x.png``, also differing only in case), the whole name with its dots
    made underscores (``x_jpeg``, ``x_png``); a clash left after that gets a ``_<n>`` suffix."""
    by_stem: dict[str, int] = {}
    for name in names:
        key = Path(name).stem.casefold()
        by_stem[key] = by_stem.get(key, 0) + 1
    out: dict[str, str] = {}
    taken: set[str] = set()
    for name in names:
        stem = Path(name).stem
        candidate = stem if by_stem[stem.casefold()] == 1 else name.replace(".", "_")
        unique, n = candidate, 1
        while unique.casefold() in taken:
            unique, n = f"{candidate}_{n}", n + 1
        taken.add(unique.casefold())
        out[name] = unique
    return out


class ImageSource:
    """The images of ``--images``: a file, a folder (sorted by name) or a bag's image topic.

    Opening checks the source (it exists, is of a known kind, a bag has the topic) before any model loads;
    ``bag`` is the :class:`BagImages` of a bag source (CameraInfo, TF), else None.
    """

    def __init__(self, path: str | Path, topic: str | None = None):
        self.path = Path(path)
        self.bag: BagImages | None = None
        self.files: list[Path] = []
        if not self.path.exists():
            raise InputError(f"--images={self.path} does not exist")
        if is_bag(self.path):
            self.bag = BagImages(self.path, topic)
            return
        if topic:
            raise InputError(
                f"--topic={topic} is for bags, but --images={self.path} is not a bag (.bag, .mcap, .db3 or a "
                "rosbag2 folder)"
            )
        if self.path.is_dir():
            self.files = image_files(self.path)
        elif self.path.suffix.lower() in IMAGE_SUFFIXES:
            self.files = [self.path]
        else:
            raise InputError(
                f"--images={self.path} is neither an image ({', '.join(IMAGE_SUFFIXES)}), a folder of images, "
                f"nor a bag ({', '.join(BAG_SUFFIXES)} or a rosbag2 folder)"
            )

    def output_stems(self) -> dict[str, str]:
        """Distinct picture names of the image files (`output_stems`); bag images are 000000, ... already."""
        return output_stems([p.name for p in self.files])

    @property
    def count(self) -> int:
        return self.bag.count if self.bag is not None else len(self.files)

    def images(self, stride: int = 1, max_images: int | None = None) -> Iterator[CameraImage]:
        """Every ``stride``-th image, at most ``max_images`` of them."""
        stream = self.bag.images() if self.bag is not None else (read_image_file(p) for p in self.files)
        yielded = 0
        for index, image in enumerate(stream):
            if index % stride:
                continue
            if max_images is not None and yielded >= max_images:
                return
            yielded += 1
            yield image


class BagImages:
    """An image topic of a ROS1 bag or rosbag2 (sqlite3/mcap), with its CameraInfo and TF if present."""

    def __init__(self, path: Path, topic: str | None):
        from converters import ros_types

        self.path = Path(path)
        self._ros2 = self.path.suffix.lower() != ".bag"
        self._typestore = ros_types.ros2_typestore() if self._ros2 else ros_types.ros1_typestore()
        with self._reader() as reader:
            self._topics = {name: info.msgtype for name, info in reader.topics.items()}
            counts = {name: int(info.msgcount) for name, info in reader.topics.items()}
        image_topics = sorted(t for t, kind in self._topics.items() if kind in IMAGE_MSG_TYPES)
        if not topic:
            if len(image_topics) != 1:
                raise InputError(
                    f"{self.path} has {len(image_topics)} image topics; pick one with --topic "
                    f"(image topics: {image_topics or 'none'})"
                )
            topic = image_topics[0]
        if topic not in self._topics:
            raise InputError(
                f"topic {topic} is not in {self.path}; its image topics: {image_topics or 'none'}"
            )
        if self._topics[topic] not in IMAGE_MSG_TYPES:
            raise InputError(
                f"topic {topic} in {self.path} is {self._topics[topic]}, not an image "
                f"({' or '.join(IMAGE_MSG_TYPES)}); image topics: {image_topics or 'none'}"
            )
        self.topic = topic
        self.count = counts[topic]

    def _reader(self):
        from rosbags.highlevel import AnyReader

        try:
            reader = AnyReader([self.path], default_typestore=self._typestore)
            reader.open()
        except Exception as err:  # rosbags raises several types for unreadable files
            raise InputError(f"cannot open bag {self.path}: {err}") from None
        return _Closing(reader)

    def _messages(self, topics: list[str]) -> Iterator[tuple[str, int, object]]:
        with self._reader() as reader:
            connections = [c for c in reader.connections if c.topic in topics]
            for conn, t_ns, raw in reader.messages(connections=connections):
                try:
                    msg = reader.deserialize(raw, conn.msgtype)
                except Exception as err:
                    raise InputError(
                        f"{self.path}: message on {conn.topic} at bag time {t_ns * 1e-9:.3f} s cannot be "
                        f"decoded as {conn.msgtype}: {err}"
                    ) from None
                yield conn.topic, t_ns, msg

    def images(self) -> Iterator[CameraImage]:
        from converters import ros_types

        compressed = self._topics[self.topic].endswith("CompressedImage")
        for index, (_, t_ns, msg) in enumerate(self._messages([self.topic])):
            stamp_ns = ros_types.stamp_to_ns(msg.header.stamp) or t_ns
            where = f"{self.path} topic {self.topic} message {index} (t={stamp_ns * 1e-9:.3f} s)"
            rgb = decode_colour_image(bytes(msg.data), where) if compressed else raw_image_rgb(msg, where)
            yield CameraImage(f"{index:06d}", rgb, f"{self.path}:{self.topic}", stamp_ns * 1e-9)

    def camera_info(self, info_topic: str | None = None):
        """The first CameraInfo of ``info_topic`` (default: ``<image topic's namespace>/camera_info``), or
        None when the bag has none."""
        if not info_topic:
            base = self.topic.rsplit("/", 1)[0]
            candidates = [f"{base}/camera_info", f"{base.rsplit('/', 1)[0]}/camera_info"]
            info_topic = next((t for t in candidates if self._topics.get(t) == CAMERA_INFO_TYPE), None)
            if info_topic is None:
                return None
        elif info_topic not in self._topics:
            infos = sorted(t for t, kind in self._topics.items() if kind == CAMERA_INFO_TYPE)
            raise InputError(
                f"camera_info topic {info_topic} is not in {self.path}; CameraInfo topics: {infos or 'none'}"
            )
        for _, _, msg in self._messages([info_topic]):
            return msg
        return None

    def static_transform(
        self, parent: str, child: str, tf_static_topic: str = "/tf_static"
    ) -> np.ndarray | None:
        """``T_parent_child`` from the bag's static TF, or None."""
        from converters import ros_types
        from lerobot_limo.transforms import TfTree, matrix_from_pose

        if tf_static_topic not in self._topics:
            return None
        tree = TfTree()
        for _, _, msg in self._messages([tf_static_topic]):
            for tr in msg.transforms:
                t, q = tr.transform.translation, tr.transform.rotation
                tree.add(
                    tr.header.frame_id,
                    tr.child_frame_id,
                    ros_types.stamp_to_ns(tr.header.stamp) * 1e-9,
                    matrix_from_pose(np.array([t.x, t.y, t.z]), np.array([q.x, q.y, q.z, q.w])),
                    is_static=True,
                )
        return tree.static_transform(parent, child)


class _Closing:
    def __init__(self, reader):
        self.reader = reader

    def __enter__(self):
        return self.reader

    def __exit__(self, *exc):
        self.reader.close()


def raw_image_rgb(msg, where: str) -> np.ndarray:
    """RGB uint8 (H, W, 3) of a sensor_msgs/Image; an InputError for non-colour encodings."""
    encoding = str(msg.encoding).lower()
    if encoding not in COLOUR_ENCODINGS:
        raise InputError(
            f"{where} has encoding {msg.encoding!r}; LiMo needs an 8-bit colour image "
            f"(one of {sorted(COLOUR_ENCODINGS)})"
        )
    channels, bgr = COLOUR_ENCODINGS[encoding]
    data = np.asarray(msg.data, dtype=np.uint8)
    if data.size < msg.height * msg.step or msg.step < msg.width * channels:
        raise InputError(f"{where} holds {data.size} bytes, too few for {msg.width}x{msg.height} {encoding}")
    rows = data[: msg.height * msg.step].reshape(msg.height, msg.step)
    return _to_rgb(rows[:, : msg.width * channels].reshape(msg.height, msg.width, channels), where, bgr)


# --------------------------------------------------------------------------------------------------------
# Goals


def _numbers(value):
    """Nested lists of floats; numbers written as text ('NaN', '1e400' after a YAML reader) are read as
    numbers (and then judged as such), anything else (true, names, null) is a TypeError."""
    if isinstance(value, list | tuple):
        return [_numbers(v) for v in value]
    if isinstance(value, bool) or value is None:
        raise TypeError(value)
    if isinstance(value, str):
        return float(value)
    if isinstance(value, int | float):
        return float(value)
    raise TypeError(value)


def _as_goal_array(value, where: str) -> np.ndarray:
    try:
        goals = np.asarray(_numbers(value), dtype=np.float32)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"{where}: goals must be numbers [x, y, yaw] or a list of them") from None
    if goals.ndim == 1:
        goals = goals[None]
    if goals.ndim != 2 or goals.shape[1] != 3 or not len(goals):
        raise InputError(
            f"{where}: goals must be [x, y, yaw] or a list of [x, y, yaw], got shape {goals.shape}"
        )
    if not np.isfinite(goals).all():
        raise InputError(f"{where}: goals must be finite numbers")
    return goals


@dataclass
class Goals:
    """The goals of every image: one set for all (``shared``) or one per image name (``per_image``)."""

    shared: np.ndarray | None = None
    per_image: dict[str, np.ndarray] | None = None

    def for_image(self, name: str) -> np.ndarray | None:
        if self.shared is not None:
            return self.shared
        assert self.per_image is not None
        stem = Path(name).stem
        found = self.per_image.get(name, self.per_image.get(stem))
        if found is None and stem.isdigit():  # bag images 000001 named 1 (YAML reads 000001 as a number)
            found = next((v for k, v in self.per_image.items() if k.isdigit() and int(k) == int(stem)), None)
        return found


GOALS_HINT = "--goals='[[4,1,0],[3,-2,0.5]]' (x, y in m, yaw in rad), a CSV or a JSON file"


def goals_flag_verbatim(argv: list[str]) -> list[str]:
    """``argv`` with the value of ``--goals`` quoted as a YAML string, so draccus hands it over unchanged.

    draccus reads every flag value as YAML and gives a string field the Python text of what it read:
    ``[[NaN,0,0]]`` becomes ``[['NaN', 0, 0]]``, ``{a.png: [1,0,0]}`` becomes ``{'a.png': [1, 0, 0]}`` and a
    malformed value is a multi-line YAML error. Quoted, the value reaches `parse_goals` as typed.
    """
    out = list(argv)
    for i, arg in enumerate(out):
        if arg.startswith("--goals="):
            out[i] = "--goals=" + _yaml_single_quoted(arg[len("--goals=") :])
        elif arg == "--goals" and i + 1 < len(out):
            out[i + 1] = _yaml_single_quoted(out[i + 1])
    return out


def _yaml_single_quoted(value: str) -> str:
    return "'" + value.replace("'", "''") + "'"


def goals_document(text: str, where: str):
    """The JSON (or YAML flow, e.g. ``{a.png: [[1,0,0]]}`` or a Python-style ``[['NaN', 0, 0]]`` from a
    config file) value of a goals text; one parser for inline goals and goal files."""
    try:
        return json.loads(text)
    except json.JSONDecodeError as json_err:
        import yaml

        try:
            return yaml.safe_load(text)
        except yaml.YAMLError:
            raise InputError(
                f"{where} is not valid JSON ({json_err}); expected [[x, y, yaw], ...] or {{image: goals}}, "
                f"quoted for the shell: {GOALS_HINT}"
            ) from None


def parse_goals(spec: str) -> Goals:
    """``--goals``: inline JSON ``[x, y, yaw]`` / ``[[x, y, yaw], ...]`` / ``{image name: goals}``, a CSV
    file (columns x, y, yaw, and an optional ``image`` column for per-image goals) or a JSON file (a list of
    goals for every image, or ``{image name: goals}``). Non-finite goals (NaN, inf) are refused."""
    spec = spec.strip()
    if not spec:
        raise InputError(f"give the goals: {GOALS_HINT}")
    if spec[0] in "[{":
        return _goals_from_json(goals_document(spec, "--goals"), "--goals")
    path = Path(spec)
    if not path.is_file():
        raise InputError(
            f"--goals={spec} is neither inline JSON ([[x, y, yaw], ...]) nor an existing CSV/JSON file"
        )
    if path.suffix.lower() == ".json":
        try:
            text = path.read_text()
        except (OSError, UnicodeDecodeError) as err:
            raise InputError(f"goals file {path} is not readable: {err}") from None
        return _goals_from_json(goals_document(text, f"goals file {path}"), str(path))
    return _goals_from_csv(path)


def _goals_from_json(value, where: str) -> Goals:
    if not isinstance(value, dict | list):
        raise InputError(f"{where}: expected [[x, y, yaw], ...] or {{image name: goals}}, got {value!r}")
    if isinstance(value, dict):
        if not value:
            raise InputError(f"{where}: the per-image goals are empty")
        return Goals(per_image={str(k): _as_goal_array(v, f"{where}[{k!r}]") for k, v in value.items()})
    return Goals(shared=_as_goal_array(value, where))


def _goals_from_csv(path: Path) -> Goals:
    try:
        rows = list(csv.reader(path.read_text().splitlines()))
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"goals file {path} is not a readable CSV: {err}") from None
    rows = [r for r in rows if r and any(c.strip() for c in r)]
    if not rows:
        raise InputError(f"goals file {path} is empty")
    header = [c.strip().lower() for c in rows[0]]
    if {"x", "y", "yaw"} <= set(header):
        columns, rows = header, rows[1:]
    elif len(header) == 3:
        columns = ["x", "y", "yaw"]
    else:
        raise InputError(
            f"goals file {path}: expected columns x, y, yaw (and optionally image), got {rows[0]}"
        )
    per_image: dict[str, list] = {}
    for line, row in enumerate(rows, start=2 if columns is header else 1):
        record = dict(zip(columns, (c.strip() for c in row), strict=False))
        try:
            goal = [float(record[k]) for k in ("x", "y", "yaw")]
        except (KeyError, ValueError):
            raise InputError(f"goals file {path} line {line}: x, y, yaw must be numbers, got {row}") from None
        per_image.setdefault(record.get("image", ""), []).append(goal)
    if "image" in columns:
        return Goals(per_image={k: _as_goal_array(v, f"{path} image {k}") for k, v in per_image.items()})
    return Goals(shared=_as_goal_array(per_image[""], str(path)))
