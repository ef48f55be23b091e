"""Video codec settings for the converter: encoding CPU per frame, file size, decoding time and fidelity.

The profile of the conversion (RESULTS "Conversion") puts the video encoder first: at LeRobot's defaults
(SVT-AV1, GOP 2, CRF 30) it is about half of a frame's CPU. This benchmark encodes the same frames with
the encoder settings a user can pick through ``--writer.vcodec`` / ``--writer.video_preset`` (LeRobot's own
option mapping, `lerobot.configs.video.RGBEncoderConfig.get_codec_options`), through PyAV as LeRobot's
encoder does, and reports per setting: CPU ms per encoded frame (all threads of the process), the stream
size per frame, the wall ms to decode one random frame (what a training sample costs: seek to the key
frame, decode to the frame) and the PSNR against the source frames.

Usage::

    .venv/bin/python benchmarks/video_codecs.py --video <dataset>/videos/observation.images.front/chunk-000/file-000.mp4 \
        --frames 300
"""

from __future__ import annotations

import argparse
import io
import json
import os
import random
import statistics
import time
from fractions import Fraction

import av
import numpy as np

SETTINGS = {  # name: (vcodec, preset); GOP and CRF stay LeRobot's defaults
    "libsvtav1 (LeRobot's default, preset 12)": ("libsvtav1", None),
    "h264 (x264 preset medium, LeRobot's default for h264)": ("h264", None),
    "h264 veryfast": ("h264", "veryfast"),
    "h264 superfast": ("h264", "superfast"),
    "h264 ultrafast": ("h264", "ultrafast"),
}


def read_frames(path: str, count: int) -> list[np.ndarray]:
    frames = []
    with av.open(path) as container:
        for frame in container.decode(video=0):
            frames.append(frame.to_ndarray(format="rgb24"))
            if len(frames) == count:
                break
    return frames


def encode(frames: list[np.ndarray], vcodec: str, preset, fps: int = 10) -> tuple[bytes, float, float]:
    from lerobot.configs.video import RGBEncoderConfig

    config = RGBEncoderConfig(vcodec=vcodec, preset=preset)
    buffer = io.BytesIO()
    cpu, wall = time.process_time(), time.perf_counter()
    with av.open(buffer, "w", format="mp4") as container:  # as converters/video_encoding.py opens it
        stream = container.add_stream(config.vcodec, fps, options=config.get_codec_options(as_strings=True))
        stream.pix_fmt = config.pix_fmt
        stream.height, stream.width = frames[0].shape[:2]
        stream.time_base = Fraction(1, fps)
        for count, image in enumerate(frames):
            frame = av.VideoFrame.from_ndarray(image, format="rgb24")
            frame.pts, frame.time_base = count, Fraction(1, fps)
            for packet in stream.encode(frame):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return buffer.getvalue(), time.process_time() - cpu, time.perf_counter() - wall


def decode_all(data: bytes) -> list[np.ndarray]:
    with av.open(io.BytesIO(data)) as container:
        return [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]


def random_access_ms(data: bytes, count: int, samples: int, fps: int = 10) -> float:
    """Median wall ms to decode frame i of the stream, seeking to its key frame first (as a sample does)."""
    rng = random.Random(0)
    times = []
    with av.open(io.BytesIO(data)) as container:
        stream = container.streams.video[0]
        for _ in range(samples):
            index = rng.randrange(count)
            start = time.perf_counter()
            target = int(index / fps / stream.time_base)
            container.seek(target, stream=stream, backward=True)
            for frame in container.decode(stream):
                if frame.pts is not None and frame.pts >= target:
                    frame.to_ndarray(format="rgb24")
                    break
            times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times)


def psnr(a: list[np.ndarray], b: list[np.ndarray]) -> float:
    n = min(len(a), len(b))
    mse = np.mean(
        [
            np.mean((x.astype(np.float32) - y.astype(np.float32)) ** 2)
            for x, y in zip(a[:n], b[:n], strict=True)
        ]
    )
    return float(10 * np.log10(255.0**2 / max(mse, 1e-9)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--video", required=True, help="a LiMo dataset's camera video: its frames are encoded"
    )
    parser.add_argument("--frames", type=int, default=300, help="frames to encode per setting")
    parser.add_argument("--repeats", type=int, default=3, help="encodings per setting (median reported)")
    parser.add_argument("--seek_samples", type=int, default=100, help="random frames decoded per setting")
    args = parser.parse_args()
    frames = read_frames(args.video, args.frames)
    print(
        f"{len(frames)} frames of {frames[0].shape[1]} x {frames[0].shape[0]}; load {os.getloadavg()[0]:.1f}"
    )
    rows = []
    for _ in range(args.repeats):  # interleaved: every setting once per repeat
        for name, (vcodec, preset) in SETTINGS.items():
            data, cpu, wall = encode(frames, vcodec, preset)
            rows.append({"setting": name, "bytes": len(data), "cpu_s": cpu, "wall_s": wall, "data": data})
    for name in SETTINGS:
        runs = [r for r in rows if r["setting"] == name]
        data = runs[0]["data"]
        result = {
            "setting": name,
            "encode_cpu_ms_per_frame": round(
                statistics.median(r["cpu_s"] for r in runs) / len(frames) * 1e3, 2
            ),
            "encode_wall_ms_per_frame": round(
                statistics.median(r["wall_s"] for r in runs) / len(frames) * 1e3, 2
            ),
            "kb_per_frame": round(len(data) / len(frames) / 1024, 2),
            "random_frame_decode_ms": round(random_access_ms(data, len(frames), args.seek_samples), 2),
            "psnr_db": round(psnr(frames, decode_all(data)), 2),
        }
        print(json.dumps(result), flush=True)
    print(f"load at the end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
