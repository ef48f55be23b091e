"""Where a conversion's time goes: every thread's sampled Python stacks and its CPU time.

Usage::

    nice -n 10 .venv/bin/python benchmarks/convert_profile.py <GrandTour bag folder> <output folder>

Converts one mission with the writer's defaults (or ``--vcodec`` / ``--video_preset``) (as ``benchmarks/convert.py``'s ``elevation`` config) while
a sampler thread records each thread's Python stack every ``--interval_s`` seconds (wall-clock samples: a
thread blocked on a queue shows as ``threading.py:wait``) and a poller reads each thread's CPU time from
``/proc/self/task`` (threads that Python does not know, SVT-AV1's, are summed as native). Prints the CPU
per thread, then per thread the functions most often at the top of the stack and anywhere in it.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import sys
import threading
import time
from pathlib import Path


def _thread_cpu() -> dict[str, float]:
    out = {}
    for tid in os.listdir("/proc/self/task"):
        try:
            stat = Path(f"/proc/self/task/{tid}/stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2 :].split()
        out[tid] = (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("mission", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--interval_s", type=float, default=0.005)
    parser.add_argument("--top", type=int, default=15)
    parser.add_argument("--vcodec", default="libsvtav1", help="--writer.vcodec of the conversion")
    parser.add_argument("--video_preset", default=None, help="--writer.video_preset of the conversion")
    args = parser.parse_args()
    leaf, anywhere, samples = collections.Counter(), collections.Counter(), collections.Counter()
    cpu, names = {}, {}
    stop = threading.Event()

    def name_of(thread: threading.Thread) -> str:
        return thread.name.split("_")[0].rstrip("0123456789-") or thread.name

    def sampler() -> None:
        me = threading.get_ident()
        while not stop.is_set():
            threads = {t.ident: name_of(t) for t in threading.enumerate()}
            for ident, frame in sys._current_frames().items():
                if ident == me:
                    continue
                name = threads.get(ident, str(ident))
                samples[name] += 1
                seen, top = set(), True
                while frame is not None:
                    key = (name, f"{Path(frame.f_code.co_filename).name}:{frame.f_code.co_name}")
                    if top:
                        leaf[key] += 1
                        top = False
                    if key not in seen:
                        anywhere[key] += 1
                        seen.add(key)
                    frame = frame.f_back
            time.sleep(args.interval_s)

    def poller() -> None:  # threads that end early are gone from /proc: read it often
        while not stop.is_set():
            names.update({str(t.native_id): name_of(t) for t in threading.enumerate() if t.native_id})
            cpu.update(_thread_cpu())
            time.sleep(0.2)

    from converters.grandtour_bags import GrandTourBagMission
    from converters.to_lerobot import LimoDatasetWriter, WriterConfig

    for target in (sampler, poller):
        threading.Thread(target=target, daemon=True, name=f"profiler-{target.__name__}").start()
    wall, process_cpu = time.perf_counter(), time.process_time()
    with LimoDatasetWriter(
        "bench/profile",
        args.out,
        WriterConfig(vcodec=args.vcodec, video_preset=args.video_preset),
        overwrite=True,
        show_progress=False,
    ) as w:
        report = w.add_mission(GrandTourBagMission(args.mission))
    wall, process_cpu = time.perf_counter() - wall, time.process_time() - process_cpu
    stop.set()
    frames = report.frames_kept
    print(json.dumps({"frames": frames, "wall_s": wall, "cpu_s": process_cpu, "timings_s": dict(w.timings)}))
    by_thread = collections.Counter()
    for tid, seconds in cpu.items():
        by_thread[names.get(tid, "native (codec threads)")] += seconds
    print("\nCPU per thread: seconds, ms per frame")
    for name, seconds in by_thread.most_common():
        print(f"  {name:40s} {seconds:8.2f} {1e3 * seconds / max(frames, 1):7.2f}")
    for name in sorted(samples):
        if name.startswith("profiler"):
            continue
        print(f"\n== {name} ({samples[name]} samples): top of the stack")
        rows = sorted(((k, v) for k, v in leaf.items() if k[0] == name), key=lambda kv: -kv[1])
        for (_, where), n in rows[: args.top]:
            print(f"  {100 * n / samples[name]:5.1f}%  {where}")
        print(f"-- {name}: anywhere in the stack")
        rows = sorted(((k, v) for k, v in anywhere.items() if k[0] == name), key=lambda kv: -kv[1])
        for (_, where), n in rows[: 2 * args.top]:
            print(f"  {100 * n / samples[name]:5.1f}%  {where}")


if __name__ == "__main__":
    main()
