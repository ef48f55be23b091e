"""Time-window shards (``--executor.shard_s``): a long mission cut into windows that convert on their own.

A window is a range of whole cells of the writer's episode grid (`converters.mission.time_cell`, cells of
``--writer.max_episode_frames / --writer.fps`` seconds): the writer never lets an episode span a grid line,
so every episode of a one-process run lies inside one window and a window's shard holds exactly those
episodes, whatever frames are dropped. The windows are planned on the launching node from each mission's
time span (its recording's index or metadata, no image read, :meth:`converters.mission.Mission.time_span`);
the first window starts at minus infinity and the last ends at plus infinity, so an approximate span only
changes how the work is balanced, never which frames are written.

What a window reads (`converters.mission.assemble_frames` with a window): the whole pose track (small; the
teleop goals of frames near the window's end look up to several seconds past it, and the track's end
decides which goals are valid), and the record stream from the mission's start to the window's end plus
the pairing tolerance, of which only the window's own key images become frames. Every window thus puts
the stream in order as a one-process run does; reading what lies before the window costs I/O only (no
image is decoded outside the window).

What the merge needs besides the shards: each mission's report is the sum of its windows' (frames read,
kept, dropped, notes), except the reader's own notes (damaged or undecodable messages, invalid pose
samples), which every window reads again: those are the last window's, which reads the whole stream.
"""

from __future__ import annotations

import copy
import json
import logging
from collections import Counter
from pathlib import Path

from converters.mission import MissionError, TimeWindow, grid_origin, time_cell
from converters.reports import NO_KEY_IMAGES, check_frames_read
from lerobot_limo.io_utils import LIMO_META_FILE, write_json

logger = logging.getLogger(__name__)

#: more windows than this for one mission means its index holds a bad time (a stamp of 0, say)
MAX_WINDOWS = 100_000


def cells_per_window(shard_s: float, cell_s: float) -> int:
    """Whole episode-grid cells per window for ``--executor.shard_s`` (rounded to the nearest, at least 1)."""
    return max(1, round(shard_s / cell_s))


def plan_windows(
    shard_s: float, cell_s: float, span: tuple[float, float] | None, fps: float
) -> list[TimeWindow]:
    """The windows of a mission spanning ``span`` (seconds, :meth:`Mission.time_span`; the episode grid
    starts at `converters.mission.grid_origin`); one whole window when ``shard_s`` is 0 or the span is
    unknown."""
    if shard_s <= 0 or span is None:
        return [TimeWindow(cell_s)]
    per = cells_per_window(shard_s, cell_s)
    origin = grid_origin(span, fps)
    count = time_cell(span[1], cell_s, origin) // per + 1
    if not 1 <= count <= MAX_WINDOWS:
        raise MissionError(
            f"the recording's index spans {span[0]:.3f} to {span[1]:.3f} s: {count} windows of {per * cell_s:g} s "
            f"(at most {MAX_WINDOWS}); check the recording's times or raise --executor.shard_s"
        )
    edges = [None] + [k * per for k in range(1, count)] + [None]
    return [TimeWindow(cell_s, edges[k], edges[k + 1], origin) for k in range(count)]


def mission_span(opener, key_camera: str) -> tuple[float, float] | None:
    """A mission's key-camera time span from its index or metadata (the mission is opened and closed)."""
    mission = opener()
    try:
        return mission.time_span(key_camera)
    finally:
        mission.close()


# ---- one mission's report from its windows'


def combined_counts(windows: list[tuple[dict, dict | None]], key_camera: str = "front") -> dict:
    """A mission's report (``MissionReport.to_dict()``) from its windows', in order: each window's counts and
    its writer's ``window`` record (reader notes, expected frames; None for a whole-mission shard)."""
    if len(windows) == 1 and windows[0][1] is None:
        return windows[0][0]
    last_counts, last_window = windows[-1]
    reader_notes = Counter((last_window or {}).get("reader_notes", {}))
    out = copy.deepcopy(last_counts)
    dropped, notes = Counter(), Counter()
    for counts, window in windows:
        for reason, n in counts.get("dropped", {}).items():
            dropped[reason] += n
        read_again = (window or {}).get("reader_notes", {})
        for reason, n in counts.get("notes", {}).items():
            if reason not in read_again:  # the window's own notes (a reason counted 0 times is kept)
                notes[reason] += n
    for reason, n in reader_notes.items():
        notes[reason] += n
    out["frames_read"] = sum(c.get("frames_read", 0) for c, _ in windows)
    out["frames_kept"] = sum(c.get("frames_kept", 0) for c, _ in windows)
    out["episodes"] = sum(c.get("episodes", 0) for c, _ in windows)
    errors = [c.get("error") for c, _ in windows if c.get("error")]
    errors = [e for e in errors if e != NO_KEY_IMAGES]  # a window may read none of its own
    expected = (last_window or {}).get("expected_frames")
    out["error"] = check_frames_read(
        out["frames_read"], expected, errors[0] if errors else None, notes, key_camera
    )
    out["dropped"], out["notes"] = dict(dropped), dict(notes)
    return out


def merge_window_metadata(target: Path, shard_roots: list[tuple[str, Path]], key_camera: str) -> None:
    """Give the merged ``meta/limo.json`` the one-process run's mission records: each mission's entry with
    its windows' counts combined, and the episodes' ``segment`` numbered along the mission.

    ``shard_roots``: ``(mission, shard folder)`` in dataset order (the merge keeps the last window's entry).
    """
    entries: dict[str, list[dict]] = {}
    for mission, root in shard_roots:
        meta = json.loads((Path(root) / LIMO_META_FILE).read_text())
        entries.setdefault(mission, []).append(meta["missions"][mission])
    if all(len(e) == 1 and "window" not in e[0] for e in entries.values()):
        return
    meta_file = Path(target) / LIMO_META_FILE
    meta = json.loads(meta_file.read_text())
    for mission, windows in entries.items():
        entry = {k: v for k, v in windows[-1].items() if k != "window"}
        entry["counts"] = combined_counts([(w["counts"], w.get("window")) for w in windows], key_camera)
        meta["missions"][mission] = entry
    segments: Counter = Counter()
    for episode in meta["episodes"]:
        episode["segment"] = segments[episode["mission"]]
        segments[episode["mission"]] += 1
    write_json(meta_file, meta)
