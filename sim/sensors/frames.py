"""Render a mission's planned sensor frames, in parallel worker processes.

Frames are independent once the ground-truth poses are known (each draws from its own stream,
``SensorSuite.frame``), so ``workers`` processes render them while the caller writes the
recording. Each worker builds its own copy of the ray-cast world once (open3d's
``RaycastingScene`` cannot be pickled) from the same inputs and seed as the caller's suite,
as soon as the layout exists (``FrameRenderer`` starts them), while the caller flies the
trajectory and simulates the navigation;
frames come back in plan order, a bounded number ahead, so memory stays small however fast
the workers are. The workers fork from a fresh server process that has imported the sensor
modules once (``forkserver``): cheaper than importing open3d in every worker, and safe
whatever threads the caller's own open3d has started.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.forkserver
import os
import threading
import time
from collections import deque
from collections.abc import Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from pathlib import Path

import numpy as np

from landmarks.types import LandmarkMap
from sim.layout import Seabed, stream
from sim.sensors.suite import FrameTask, PreviewJob, SensorFrame, SensorSuite
from slam.config import InfraslamConfig

AHEAD_PER_WORKER = 4  # frames submitted ahead of the one being written, per worker
SINGLE_THREAD_ENVIRONMENT = {
    "OPENBLAS_NUM_THREADS": "1",
    "OMP_NUM_THREADS": "1",
    "OPENCV_FOR_THREADS_NUM": "1",
}

_worker_suite: SensorSuite | None = None  # the world of this worker process


def _start_worker(gt_map: LandmarkMap, seabed: Seabed, cfg: InfraslamConfig, seed: int) -> None:
    global _worker_suite
    _worker_suite = SensorSuite(gt_map, seabed, cfg, stream(seed, "sensors"))
    if not _worker_suite.world.scene.empty:
        # open3d builds Embree's BVH at the first query: build it now, so that the frame
        # timings are rendering only.
        _worker_suite.world.scene.cast(np.zeros(3), np.array([[0.0, 0.0, -1.0]]))


def _render_in_worker(task: FrameTask) -> SensorFrame:
    return _worker_suite.frame(task)


def _preview_in_worker(job: PreviewJob) -> tuple[Path, tuple[int, float]]:
    return _worker_suite.write_preview(job), (os.getpid(), time.process_time())


def _context() -> multiprocessing.context.BaseContext:
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    context = multiprocessing.get_context("forkserver")
    # open3d first: the scene module loads it only when a mesh is added.
    context.set_forkserver_preload(["open3d", "sim.sensors.suite", "sim.sensors.previews"])
    # Each worker is one of about as many processes as cores: thread pools of its own (BLAS,
    # OpenMP, OpenCV) only spin against the other workers (``sim.sensors.vectors``; OpenCV's
    # filters and resizes cost the sonar and the camera about a third more). The libraries
    # size their pools when they load, in the server the workers fork from, so it starts
    # with one thread each (a server already running keeps the pools it has).
    saved = {name: os.environ.get(name) for name in SINGLE_THREAD_ENVIRONMENT}
    os.environ.update(SINGLE_THREAD_ENVIRONMENT)
    try:
        multiprocessing.forkserver.ensure_running()
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name)
            else:
                os.environ[name] = value
    return context


def _ready() -> None:
    """A no-op task: it returns once the worker has built its world."""


class FrameRenderer:
    """``workers`` processes rendering planned frames, started on construction so that they
    import the sensors and build their worlds while the caller plans the mission; a context
    manager (leaving it stops them). ``world`` is ``(gt_map, seabed, config, seed)``, the
    inputs of the caller's ``SensorSuite`` (built with ``stream(seed, "sensors")``);
    ``workers`` <= 1 starts none: frames are rendered in the caller's process with its suite
    (the same frames, byte for byte)."""

    def __init__(
        self, workers: int, world: tuple[LandmarkMap, Seabed, InfraslamConfig, int]
    ) -> None:
        self.workers = workers
        self._pool: ProcessPoolExecutor | None = None
        self._starter: threading.Thread | None = None
        if workers > 1:
            pool = ProcessPoolExecutor(
                workers, mp_context=_context(), initializer=_start_worker, initargs=world
            )
            # The pool starts a process per submission while none is idle, so one no-op each
            # starts them all now rather than at the first frames; from a thread, as starting
            # one waits for the fork server's imports.
            self._starter = threading.Thread(
                target=lambda: [pool.submit(_ready) for _ in range(workers)], daemon=True
            )
            self._starter.start()
            self._pool = pool

    @property
    def in_process(self) -> bool:
        """Whether frames are rendered in the caller's process (with the caller's suite, which
        then needs its meshes)."""
        return self._pool is None

    def __enter__(self) -> FrameRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        if self._pool is not None:
            self._starter.join()
            self._pool.shutdown(wait=True, cancel_futures=True)

    def frames(self, suite: SensorSuite, tasks: Sequence[FrameTask]) -> Iterator[SensorFrame]:
        """The frames of ``tasks`` (from ``suite.schedule``) in order, each accounted in
        ``suite`` (statistics, previews)."""
        if self._pool is None:
            for task in tasks:
                yield suite.absorb(suite.frame(task))
            return
        pending: deque[Future] = deque()
        try:
            for task in tasks:
                pending.append(self._pool.submit(_render_in_worker, task))
                if len(pending) >= AHEAD_PER_WORKER * self.workers:
                    yield suite.absorb(pending.popleft().result())
            while pending:
                yield suite.absorb(pending.popleft().result())
        finally:
            for future in pending:  # the caller stopped early (an error): do not wait for them
                future.cancel()

    def previews(self, suite: SensorSuite, out_dir: Path) -> list[Path]:
        """``suite.previews(out_dir)``, the PNGs drawn by the workers side by side."""
        jobs = suite.preview_jobs(out_dir)
        if self._pool is None:
            return [suite.write_preview(job) for job in jobs]
        written = []
        for path, process in self._pool.map(_preview_in_worker, jobs):
            suite.account_process(process)
            written.append(path)
        return written
