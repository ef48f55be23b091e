"""Pictures of predicted paths: projected into the camera image through its camera model, beside a
bird's-eye view of the robot frame (x forward = up, y left = left), one colour per goal."""

from __future__ import annotations

import cv2
import numpy as np

from lerobot_limo.camera import GROUND_Z_M

PANEL_HEIGHT = 480
# Distinct colours (RGB) for goals 0, 1, ...; cycled beyond ten goals.
COLOURS = (
    (230, 25, 75),
    (60, 180, 75),
    (255, 225, 25),
    (0, 130, 200),
    (245, 130, 48),
    (145, 30, 180),
    (70, 240, 240),
    (240, 50, 230),
    (210, 245, 60),
    (250, 190, 190),
)


def colour(index: int) -> tuple[int, int, int]:
    return COLOURS[index % len(COLOURS)]


def ground_points(paths_xy: np.ndarray, ground_z_m: float) -> np.ndarray:
    """(..., 2) robot-frame xy -> (..., 3) points on the ground plane ``z = ground_z_m`` of the base frame."""
    z = np.full(paths_xy.shape[:-1] + (1,), ground_z_m)
    return np.concatenate([paths_xy, z], axis=-1)


def draw_camera_panel(
    rgb: np.ndarray, camera, paths: np.ndarray, goals: np.ndarray, ground_z_m: float = GROUND_Z_M
) -> np.ndarray:
    """The camera image with every path (from the robot, (G, T, 3)) and goal projected onto the ground."""
    canvas = np.ascontiguousarray(rgb.copy())
    thickness = max(2, round(canvas.shape[0] / 240))
    for g, (path, goal) in enumerate(zip(paths, goals, strict=True)):
        xy = np.concatenate([np.zeros((1, 2)), path[:, :2]], axis=0)
        pixels, visible = camera.project_base(ground_points(xy, ground_z_m))
        for a in range(len(xy) - 1):
            if visible[a] and visible[a + 1]:
                p0, p1 = (tuple(int(round(v)) for v in pixels[i]) for i in (a, a + 1))
                cv2.line(canvas, p0, p1, colour(g), thickness, cv2.LINE_AA)
        goal_pixel, goal_visible = camera.project_base(ground_points(goal[None, :2], ground_z_m))
        if goal_visible[0]:
            centre = tuple(int(round(v)) for v in goal_pixel[0])
            cv2.circle(canvas, centre, 3 * thickness, colour(g), thickness, cv2.LINE_AA)
    scale = PANEL_HEIGHT / canvas.shape[0]
    return cv2.resize(
        canvas, (max(1, round(canvas.shape[1] * scale)), PANEL_HEIGHT), interpolation=cv2.INTER_AREA
    )


def draw_birds_eye_panel(paths: np.ndarray, goals: np.ndarray, size: int = PANEL_HEIGHT) -> np.ndarray:
    """Top view of the robot frame: 1 m grid, the robot at the bottom centre, paths and goals (arrows)."""
    extent = np.abs(np.concatenate([paths[..., :2].reshape(-1, 2), goals[:, :2]])).max(initial=1.0)
    span_m = float(np.clip(np.ceil(extent + 1.0), 3.0, 20.0))  # metres ahead shown
    metres_to_px = (size - 40) / span_m
    origin = np.array([size / 2, size - 20])

    def to_px(xy: np.ndarray) -> np.ndarray:
        return np.stack(
            [origin[0] - xy[..., 1] * metres_to_px, origin[1] - xy[..., 0] * metres_to_px], axis=-1
        )

    canvas = np.full((size, size, 3), 255, dtype=np.uint8)
    for metre in range(-int(span_m), int(span_m) + 1):
        u = int(round(origin[0] - metre * metres_to_px))
        v = int(round(origin[1] - metre * metres_to_px))
        cv2.line(canvas, (u, 0), (u, size), (225, 225, 225), 1)
        cv2.line(canvas, (0, v), (size, v), (225, 225, 225), 1)
    cv2.putText(
        canvas, "1 m grid, x forward", (8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (90, 90, 90), 1, cv2.LINE_AA
    )
    robot = to_px(np.array([[0.25, 0.0], [-0.2, 0.15], [-0.2, -0.15]])).round().astype(np.int32)
    cv2.fillPoly(canvas, [robot], (40, 40, 40))
    for g, (path, goal) in enumerate(zip(paths, goals, strict=True)):
        xy = np.concatenate([np.zeros((1, 2)), path[:, :2]], axis=0)
        cv2.polylines(canvas, [to_px(xy).round().astype(np.int32)], False, colour(g), 2, cv2.LINE_AA)
        tip = goal[:2] + 0.4 * np.array([np.cos(goal[2]), np.sin(goal[2])])
        p0, p1 = (tuple(int(round(v)) for v in to_px(p)) for p in (goal[:2], tip))
        cv2.circle(canvas, p0, 5, colour(g), -1, cv2.LINE_AA)
        cv2.arrowedLine(canvas, p0, p1, colour(g), 2, cv2.LINE_AA, tipLength=0.35)
        label = f"{g}: ({goal[0]:.1f}, {goal[1]:.1f}, {goal[2]:.2f})"
        cv2.putText(
            canvas, label, (8, 38 + 16 * g), cv2.FONT_HERSHEY_SIMPLEX, 0.42, colour(g), 1, cv2.LINE_AA
        )
    return canvas


def path_picture(
    rgb: np.ndarray, camera, paths: np.ndarray, goals: np.ndarray, ground_z_m: float = GROUND_Z_M
) -> np.ndarray:
    """RGB picture: the camera panel beside the bird's-eye panel."""
    return np.concatenate(
        [draw_camera_panel(rgb, camera, paths, goals, ground_z_m), draw_birds_eye_panel(paths, goals)], axis=1
    )


def write_png(path, rgb: np.ndarray) -> None:
    if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write {path}")
