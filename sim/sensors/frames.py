"""Render a mission's planned sensor frames, in parallel worker processes.

Frames are independent once the ground-truth poses are known (each draws from its own stream,
``SensorSuite.frame``), so ``workers`` processes render them while the caller writes the
recording. Each worker builds its own copy of the ray-cast world once (open3d's
``RaycastingScene`` cannot be pickled) from the same inputs and seed as the caller's suite;
frames come back in plan order, a bounded number ahead, so memory stays small however fast
the workers are. The workers fork from a fresh server process that has imported the sensor
modules once (``forkserver``): cheaper than importing open3d in every worker, and safe
whatever threads the caller's own open3d has started.
"""

from __future__ import annotations

import multiprocessing
from collections import deque
from collections.abc import Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor

import numpy as np

from landmarks.types import LandmarkMap
from sim.layout import Seabed, stream
from sim.sensors.suite import FrameTask, SensorFrame, SensorSuite
from slam.config import InfraslamConfig

AHEAD_PER_WORKER = 4  # frames submitted ahead of the one being written, per worker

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


def _context() -> multiprocessing.context.BaseContext:
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(["sim.sensors.suite"])
    return context


def render_frames(
    suite: SensorSuite,
    tasks: Sequence[FrameTask],
    workers: int,
    world: tuple[LandmarkMap, Seabed, InfraslamConfig, int],
) -> Iterator[SensorFrame]:
    """The frames of ``tasks`` (from ``suite.schedule``) in order, each accounted in
    ``suite`` (statistics, previews). ``world`` is ``(gt_map, seabed, config, seed)``, the
    inputs ``suite`` was built from with ``stream(seed, "sensors")``; ``workers`` <= 1
    renders in this process with ``suite`` itself (the same frames, byte for byte)."""
    if workers <= 1 or len(tasks) < 2:
        for task in tasks:
            yield suite.absorb(suite.frame(task))
        return
    pending: deque[Future] = deque()
    with ProcessPoolExecutor(
        workers, mp_context=_context(), initializer=_start_worker, initargs=world
    ) as pool:
        try:
            for task in tasks:
                pending.append(pool.submit(_render_in_worker, task))
                if len(pending) >= AHEAD_PER_WORKER * workers:
                    yield suite.absorb(pending.popleft().result())
            while pending:
                yield suite.absorb(pending.popleft().result())
        finally:
            for future in pending:  # the caller stopped early (an error): do not wait for them
                future.cancel()
