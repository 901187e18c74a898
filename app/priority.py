"""CPU priorities of the threads and processes that share the cores with the tracker, the controller and the link.

On a 2-core companion computer the control path (tracking loop, control thread, link sender) runs at the
process's own priority; everything an operator or a recording can add runs nicer, so that under load it is
they that wait: the world's render process, the video recorder thread, the ground station (its own process,
every thread at WEB_NICE; or, as threads here, the web server's event loop and the MJPEG encoder); the
lost-target search's worker thread runs a little nicer than the tracking loop it sits beside. Linux keeps a nice
value per thread, so one thread can be lowered alone. A priority is only ever lowered (that needs no privilege),
never raised back.
"""
from __future__ import annotations

import os
import sys
import threading

RENDER_NICE = 5  # the synthetic world's render process (app/world/process.py)
SEARCH_NICE = 5  # the lost-target search's crops beside the tracking loop (app/pipeline/reacquire.py)
RECORDER_NICE = 10  # the video recorder thread (app/recording.py)
VIDEO_ENCODER_THREADS = 1  # the recorder's H.264 encoder threads (app/recording.py): the tracker has the other core
WEB_NICE = 10  # the ground station: its process (app/gcs/process.py), or the web event loop and MJPEG encoder


_process_lowered = 0  # the increment lower_process_priority gave this whole process (0: the control process)


def lower_process_priority(increment: int) -> int | None:
    """For a child process that is all operator or rendering work (app/gcs/process.py), at its start: lower every
    thread it has by `increment` (the calling one, and those its imports started, such as a BLAS pool); threads
    started afterwards inherit that. Later `lower_thread_priority(n)` calls in this process lower by what is still
    missing (n - increment), so a thread asked to run at WEB_NICE runs at WEB_NICE, not at twice that. The calling
    thread's new value, None where unsupported."""
    global _process_lowered
    value = lower_thread_priority(increment)
    if value is None:
        return None
    try:
        others = [int(tid) for tid in os.listdir("/proc/self/task") if int(tid) != threading.get_native_id()]
    except OSError:  # no /proc: the calling thread (and what it starts) only
        others = []
    for tid in others:
        lower_thread_priority(increment, tid)
    _process_lowered = increment
    return value


def lower_thread_priority(increment: int, native_id: int | None = None) -> int | None:
    """Raise a thread's nice value by `increment` (default: the calling thread; else the thread with this
    `threading.get_native_id()` / `Thread.native_id`) over the control process's; the new value, None where
    unsupported or nothing was left to lower (see lower_process_priority)."""
    increment -= _process_lowered
    if increment <= 0 or not hasattr(os, "setpriority"):
        return None
    try:
        tid = threading.get_native_id() if native_id is None else native_id
        value = min(19, os.getpriority(os.PRIO_PROCESS, tid) + increment)
        os.setpriority(os.PRIO_PROCESS, tid, value)
        return value
    except OSError:
        return None


def cpu_budget(render_process: bool) -> dict[str, object]:
    """What this run shares the cores with, for summary.json: torch threads (when torch is loaded), the OpenMP
    wait policy, the nice increments, the video encoder's threads."""
    torch = sys.modules.get("torch")
    return {
        "cores": os.cpu_count(),
        "torch_threads": torch.get_num_threads() if torch is not None else None,
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", "default"),
        "world_render": "process" if render_process else "thread",
        "render_nice": RENDER_NICE if render_process else None,
        "search_nice": SEARCH_NICE,
        "recorder_nice": RECORDER_NICE,
        "web_nice": WEB_NICE,
        "video_encoder_threads": VIDEO_ENCODER_THREADS,
    }


__all__ = ["RECORDER_NICE", "RENDER_NICE", "SEARCH_NICE", "WEB_NICE", "cpu_budget", "lower_thread_priority"]
