"""What a conversion did to each mission: frames read, kept, and dropped or noted by reason."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field


@dataclass
class MissionReport:
    """What happened to one mission: frames read, kept, and drops / notes by reason."""

    mission: str
    split: str
    frames_read: int = 0
    frames_kept: int = 0
    episodes: int = 0
    dropped: Counter = field(default_factory=Counter)
    notes: Counter = field(default_factory=Counter)
    #: source times (s) of what a note counts, where the reader knows them (the first few per reason)
    times: dict[str, list[float]] = field(default_factory=dict)
    error: str | None = None

    def to_dict(self) -> dict:
        return {
            "mission": self.mission,
            "split": self.split,
            "frames_read": self.frames_read,
            "frames_kept": self.frames_kept,
            "episodes": self.episodes,
            "dropped": dict(self.dropped),
            "notes": dict(self.notes),
            "times": {k: list(v) for k, v in self.times.items()},
            "error": self.error,
        }


#: The error of a mission that read no key-camera image.
NO_KEY_IMAGES = "no key-camera images in the mission"


def check_frames_read(
    frames_read: int, expected: int | None, error: str | None, notes: Counter, key_camera: str
) -> str | None:
    """A mission's error once its reading is over, given the key images its recording's index lists
    (``expected``; None: not known). Never fewer frames than the recording holds with nothing said: a
    different count is noted in ``notes`` (the reader names its own reasons beside it); a mission that read
    none has the error `NO_KEY_IMAGES`."""
    if error is None and expected is not None and frames_read != expected:
        notes[f"{key_camera} images listed by the recording's index: {expected}, read: {frames_read}"] += 1
    if frames_read == 0 and error is None:
        return NO_KEY_IMAGES
    return error


def format_summary(reports: list[MissionReport]) -> str:
    """A human-readable table of frames read / kept / dropped (with reasons) per mission."""
    lines = []
    total_read = total_kept = 0
    for r in reports:
        total_read += r.frames_read
        total_kept += r.frames_kept
        status = f"ERROR: {r.error}" if r.error else f"{r.episodes} episode(s)"
        lines.append(f"{r.mission} [{r.split}]: read {r.frames_read}, kept {r.frames_kept}, {status}")
        for reason, n in sorted(r.dropped.items(), key=lambda kv: -kv[1]):
            lines.append(f"    dropped {n:6d}: {reason}")
        for reason, n in sorted(r.notes.items(), key=lambda kv: -kv[1]):
            lines.append(f"    note    {n:6d}: {reason}")
            if r.times.get(reason):
                shown = ", ".join(f"{t:.3f}" for t in r.times[reason])
                more = " ..." if n > len(r.times[reason]) else ""
                lines.append(f"                  at source time {shown}{more} s")
    lines.append(f"total: read {total_read} frames, kept {total_kept}, dropped {total_read - total_kept}")
    return "\n".join(lines)
