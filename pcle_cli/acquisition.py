"""pCLE frame acquisition: a frame exposed from one imaging tick is delivered at the next.

A camera's frame integrates light over its exposure and reaches the computer after it: the
loop models that with one frame period of latency. At imaging tick ``k`` the loop hands the
source the imaging inputs of that instant (distance, tissue point, roll, lateral velocity:
the exposure's start) and gets back the frame exposed from tick ``k - imaging_every``,
stamped with its exposure time (:meth:`FrameSource.exchange`). The frame's scores (CR, mean
intensity, and CPBD and MBM on every :data:`QUALITY_EVERY_FRAMES`-th frame) travel with it.

Two sources give the same frames, bit for bit, in the same order:

- :class:`InlineFrameSource` renders in this process when the exposure starts;
- :class:`WorkerFrameSource` renders in a forked worker process (the acquisition computer
  of a real pCLE) while the loop simulates the frame period; the exchange waits for it.

The worker inherits the imager (its texture, noise bank and frame counter) at fork time, so
it must be started after every frame rendered before the loop (the operator's
familiarisation frame). It never touches PyBullet.
"""

from __future__ import annotations

import dataclasses
import math
import mmap
import multiprocessing as mp
import os
import signal
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from pcle_cli.focus.cr import cr as cr_score
from pcle_cli.focus.metrics import cpbd as cpbd_score
from pcle_cli.focus.metrics import mbm as mbm_score

#: Frames on which CPBD and MBM are computed (about 10 ms each): every Nth rendered frame (2 Hz at 60 Hz).
QUALITY_EVERY_FRAMES = 30


@dataclass(frozen=True)
class Exposure:
    """What the imager needs for one frame, taken at the start of its exposure."""

    index: int
    t_s: float
    distance_m: float
    tissue_xy_m: tuple[float, float]
    roll_rad: float
    lateral_velocity_m_s: tuple[float, float]


@dataclass(frozen=True)
class Frame:
    """A rendered frame with its scores; ``cpbd``/``mbm`` are ``nan`` off the quality frames."""

    index: int
    t_s: float
    image: np.ndarray
    cr: float
    intensity: float
    cpbd: float
    mbm: float


def score(index: int, t_s: float, image: np.ndarray) -> Frame:
    """A frame with its scores (the quality metrics on every :data:`QUALITY_EVERY_FRAMES`-th index)."""
    cp = mb = math.nan
    if index % QUALITY_EVERY_FRAMES == 0:
        cp, mb = cpbd_score(image), mbm_score(image)
    return Frame(index, t_s, image, cr_score(image), float(image.mean()), cp, mb)


def _render(imager: Any, e: Exposure) -> Frame:
    img = imager.render(e.distance_m, e.tissue_xy_m, e.roll_rad, e.lateral_velocity_m_s, e.t_s)
    return score(e.index, e.t_s, img)


class FrameSource(Protocol):
    """Where the loop's frames come from."""

    def exchange(self, exposure: Exposure) -> Frame | None:
        """Start ``exposure`` and return the frame of the one before it (``None`` at the first)."""

    def close(self) -> None:
        """Release the source (idempotent)."""


class InlineFrameSource:
    """Renders in this process when a frame's exposure starts."""

    def __init__(self, imager: Any) -> None:
        self.imager = imager
        self._pending: Frame | None = None

    def exchange(self, exposure: Exposure) -> Frame | None:
        """Render ``exposure`` now and hand out the frame rendered at the previous call."""
        frame, self._pending = self._pending, _render(self.imager, exposure)
        return frame

    def close(self) -> None:
        """Nothing to release."""
        self._pending = None


#: Frames in the shared buffer: the worker writes one while the parent copies the other.
_SLOTS = 2


def _worker_main(imager: Any, conn: Any, parent_end: Any, shared: mmap.mmap, slot_floats: int,
                 cpu: int | None) -> None:
    """The worker's loop: one exposure in, one frame out, until the pipe closes or says ``None``.

    The image goes into slot ``index % _SLOTS`` of the shared buffer; the pipe carries the
    frame with an empty image and the image's shape.
    """
    parent_end.close()  # the fork copied the parent's end: without this, the parent's exit is no EOF here
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    slots = np.frombuffer(shared, dtype=np.float32).reshape(_SLOTS, slot_floats)
    while True:
        try:
            exposure = conn.recv()
        except (EOFError, OSError):
            break
        if exposure is None:
            break
        try:
            frame = _render(imager, exposure)
            img = np.ascontiguousarray(frame.image, dtype=np.float32)
            if img.size > slot_floats:
                raise RuntimeError(f"frame of {img.size} px does not fit the shared slot of {slot_floats}")
            slots[exposure.index % _SLOTS, :img.size] = img.ravel()
            reply: Any = (dataclasses.replace(frame, image=np.empty(0, np.float32)), img.shape)
        except Exception as exc:  # the parent raises it at the exchange
            reply = exc
        try:
            conn.send(reply)
        except (BrokenPipeError, OSError):
            break
    conn.close()


class WorkerFrameSource:
    """Renders in a forked worker process while the loop runs on."""

    def __init__(self, imager: Any, max_frame_px: int) -> None:
        import cv2

        # OpenCV's thread pool does not survive a fork (a forked child waits for workers that
        # do not exist): the parent, and so the child, run OpenCV on one thread. The two
        # processes already keep two CPUs busy.
        cv2.setNumThreads(1)
        ctx = mp.get_context("fork")
        self._slot_floats = int(max_frame_px) ** 2
        self._shared = mmap.mmap(-1, _SLOTS * self._slot_floats * 4)  # anonymous and shared across the fork
        self._slots = np.frombuffer(self._shared, dtype=np.float32).reshape(_SLOTS, self._slot_floats)
        self._conn, child = ctx.Pipe(duplex=True)
        # One CPU for the worker, the others for the loop: left to itself, the scheduler wakes
        # the worker on the loop's CPU (wake-affine), and the loop waits for its render.
        self._affinity = _cpus()
        cpu = max(self._affinity) if len(self._affinity) >= 2 else None
        self._proc: Any = ctx.Process(target=_worker_main, args=(imager, child, self._conn, self._shared, self._slot_floats,
                                                                 cpu), daemon=True, name="pcle-frames")
        self._proc.start()
        if cpu is not None:
            os.sched_setaffinity(0, self._affinity - {cpu})
        child.close()
        self._in_flight = 0

    def exchange(self, exposure: Exposure) -> Frame | None:
        """Send ``exposure`` to the worker, then wait for the frame of the one before it."""
        self._conn.send(exposure)
        self._in_flight += 1
        if self._in_flight < 2:
            return None
        self._in_flight -= 1
        try:
            got = self._conn.recv()
        except EOFError:
            raise RuntimeError(f"the frame worker stopped (exit code {self._proc.exitcode})") from None
        if isinstance(got, BaseException):
            raise got
        frame, shape = got
        n = int(np.prod(shape))
        image = self._slots[frame.index % _SLOTS, :n].reshape(shape).copy()
        return dataclasses.replace(frame, image=image)

    def close(self) -> None:
        """Stop the worker (it has at most one frame to finish)."""
        if self._proc is None:
            return
        try:
            for _ in range(self._in_flight):
                self._conn.recv()
            self._in_flight = 0
            self._conn.send(None)
        except (OSError, EOFError):
            pass
        self._conn.close()
        if len(self._affinity) >= 2:
            os.sched_setaffinity(0, self._affinity)
        self._proc.join(timeout=5.0)
        if self._proc.is_alive():  # pragma: no cover - a wedged worker
            self._proc.kill()
            self._proc.join()
        self._proc = None

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # pragma: no cover - interpreter shutdown
            pass


#: Whether this process may start frame workers (pools of trial processes switch it off:
#: their processes already keep the CPUs busy). See :func:`disable_frame_workers`.
_workers_allowed = True


def disable_frame_workers() -> None:
    """Render inline in this process from now on (a ``ProcessPoolExecutor`` initializer)."""
    global _workers_allowed
    _workers_allowed = False


def _cpus() -> set[int]:
    """The CPUs this process may run on."""
    return set(os.sched_getaffinity(0))


def worker_available() -> bool:
    """Whether a frame worker can run beside the loop: fork and CPU affinity exist, and a second CPU is ours."""
    if not _workers_allowed or "fork" not in mp.get_all_start_methods() or not hasattr(os, "sched_setaffinity"):
        return False
    return len(_cpus()) >= 2


def make_frame_source(imager: Any, worker: bool | None = None) -> InlineFrameSource | WorkerFrameSource:
    """A frame source: a worker process when ``worker`` (``None``: when one is available)."""
    if worker is None:
        worker = worker_available()
    if not worker:
        return InlineFrameSource(imager)
    return WorkerFrameSource(imager, int(imager.cfg.frame_px))  # raw output is the largest frame
