"""The frame pipeline: a frame's pixels and scores, made in a worker process during its latency.

A frame is taken at its acquisition tick (:meth:`~pcle_cli.sim.world.World.frame_inputs` reads
the lens and the eye there) and reaches the controller, the operator and the safety monitor
``imaging.latency_s`` later (``trial/loop.py``). Between the two nothing in the loop looks at
it, so its pixels (the imager's render), the pipeline's score (CR), the safety monitor's image
statistics and, on every :data:`QUALITY_EVERY_FRAMES`-th frame, CPBD and MBM can be made on the
second CPU while the loop steps the control and the physics (issue 15), as a pCLE's own
acquisition computer does. This is the render worker that had to be reverted (``cdcfca2``)
while frames arrived on the tick they were taken (Algorithm 1 judged each step by a frame the
worker had not finished); with the latency it changes nothing that anyone sees.

The worker is a process forked at the first frame of the loop: it inherits the imager (texture,
noise bank, frame count), the fault injector and the monitor's configuration, and never
touches PyBullet. It takes the frames in acquisition order, so the imager's noise stream and
its at-rest reuse see the same sequence as in the loop's own process, and a run is the same
bytes with the worker and without it (``tests/test_frame_pipeline.py``). The inputs go over a
pipe as plain floats; the image comes back through a ring of slots in shared memory.

A thread instead of a process was measured and rejected: the GIL's hand-overs between the two
threads' many short Python steps made a simulated second 1.7x *slower* in wall time (149 against
85 ms, 2.2x the CPU; ``sys.setswitchinterval`` from 5 ms to 50 us did not help).

Worker or not is a property of the machine, not of the simulation, so it is not in the profile:
``pcle run`` and ``pcle bench`` use it when the process may use two or more CPUs
(:func:`frame_worker_default`); pools of trial processes (studies, stress) do not, since their
processes already keep the CPUs busy.
"""

from __future__ import annotations

import math
import mmap
import multiprocessing as mp
import os
import signal
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from pcle_cli.focus.cr import cr as cr_score
from pcle_cli.focus.metrics import cpbd as cpbd_score
from pcle_cli.focus.metrics import mbm as mbm_score

#: Frames on which CPBD and MBM are computed (about 10 ms each): every Nth frame (2 Hz at 60 Hz).
QUALITY_EVERY_FRAMES = 30


@dataclass(frozen=True)
class TakenFrame:
    """A frame as the pipeline has it: the image and what was computed from it when it was taken."""

    image: np.ndarray
    cr: float
    #: The sum of the pixels (float64) and the ``(blank, saturated)`` flags of the image guards.
    frame_sum: float
    flags: tuple[bool, bool]
    cpbd: float
    mbm: float


def take_frame(imager: Any, inputs: tuple[Any, ...], t_s: float, injector: Any, monitor: Any,
               quality: bool) -> TakenFrame | None:
    """Render a frame from its inputs and score it (``None``: an injected stall, no frame arrives).

    ``imager.render(*inputs)`` makes the pixels, ``injector.frame`` applies the image faults,
    then CR (the pipeline's score), the monitor's
    :meth:`~pcle_cli.control.safety.SafetyMonitor.frame_statistics` and, when ``quality``, CPBD
    and MBM. Reads nothing that the loop changes.
    """
    img = injector.frame(t_s, imager.render(*inputs))
    if img is None:
        return None
    cr = cr_score(img)
    frame_sum, flags = monitor.frame_statistics(img)
    cp = mb = math.nan
    if quality:
        cp, mb = cpbd_score(img), mbm_score(img)
    return TakenFrame(img, cr, frame_sum, flags, cp, mb)


def frame_worker_default() -> bool:
    """Whether a lone trial should make its frames in a worker process: fork exists and two CPUs are ours."""
    return "fork" in mp.get_all_start_methods() and len(_cpus()) >= 2


def _cpus() -> set[int]:
    try:
        return set(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not on Linux
        return set(range(os.cpu_count() or 1))


class FrameJob:
    """A submitted frame; :meth:`result` waits for it (and raises what the worker raised)."""

    __slots__ = ("_pipeline", "_job", "_value")

    def __init__(self, pipeline: FramePipeline | None, job: int, value: TakenFrame | None = None) -> None:
        self._pipeline, self._job, self._value = pipeline, job, value

    def result(self) -> TakenFrame | None:
        if self._pipeline is not None:
            self._value = self._pipeline._result(self._job)
            self._pipeline = None
        return self._value


def _plain(inputs: tuple[Any, ...]) -> tuple[Any, ...]:
    """The inputs as plain Python floats (what crosses the pipe; the same float64 values)."""
    distance, xy, roll, v, t = inputs
    return (float(distance), (float(xy[0]), float(xy[1])), float(roll), (float(v[0]), float(v[1])), float(t))


def _worker_main(imager: Any, injector: Any, monitor: Any, conn: Any, parent_end: Any, shared: mmap.mmap,
                 slots_n: int, slot_floats: int) -> None:
    """The worker's loop: one frame's inputs in, its scores out (the image into its slot), until EOF or ``None``."""
    parent_end.close()  # the fork copied the parent's end: without this, the parent's exit is no EOF here
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    slots = np.frombuffer(shared, dtype=np.float32).reshape(slots_n, slot_floats)
    job = 0
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            break
        if msg is None:
            break
        inputs, t_s, quality = msg
        try:
            taken = take_frame(imager, inputs, t_s, injector, monitor, quality)
            if taken is None:
                reply: Any = None
            else:
                img = np.ascontiguousarray(taken.image, dtype=np.float32)
                if img.size > slot_floats:
                    raise RuntimeError(f"frame of {img.size} px does not fit the shared slot of {slot_floats}")
                slots[job % slots_n, :img.size] = img.ravel()
                reply = (img.shape, taken.cr, taken.frame_sum, taken.flags, taken.cpbd, taken.mbm)
        except Exception as exc:  # the parent raises it when it asks for this frame
            reply = exc
        job += 1
        try:
            conn.send(reply)
        except (BrokenPipeError, OSError):
            break
    conn.close()


class FramePipeline:
    """Makes frames with :func:`take_frame`, in order: in a forked worker process, or at once (``worker=False``).

    ``imager``, ``injector`` and ``monitor`` are the arguments of :func:`take_frame`; the worker
    is forked at the first :meth:`submit` (so after every frame rendered before the loop) and
    uses its inherited copies. ``max_in_flight`` bounds the frames submitted and not yet
    collected (the latency in frames, plus one); the shared ring has two slots more.
    """

    def __init__(self, imager: Any, injector: Any, monitor: Any, worker: bool, max_in_flight: int = 4,
                 max_frame_px: int = 512) -> None:
        self.worker = bool(worker)
        self._args = (imager, injector, monitor)
        self._slots_n = max(2, int(max_in_flight) + 2)
        self._slot_floats = int(max_frame_px) ** 2
        self._proc: Any = None
        self._sent = 0
        self._got = 0
        self._replies: dict[int, TakenFrame | None | BaseException] = {}
        self._dropped: set[int] = set()

    def submit(self, inputs: tuple[Any, ...], t_s: float, quality: bool, keep: bool = True) -> FrameJob:
        """Start the frame of ``inputs`` (:meth:`World.frame_inputs`) taken at ``t_s``.

        ``keep=False``: the frame is made (the imager's frame count moves on) and dropped unread.
        """
        if not self.worker:
            imager, injector, monitor = self._args
            return FrameJob(None, -1, take_frame(imager, inputs, t_s, injector, monitor, quality))
        if self._proc is None:
            self._start()
        while self._sent - self._got >= self._slots_n - 1:  # the ring is full: collect the oldest first
            self._receive()
        self._conn.send((_plain(inputs), float(t_s), bool(quality)))
        job = self._sent
        self._sent += 1
        if not keep:
            self._dropped.add(job)
        return FrameJob(self, job)

    def _start(self) -> None:
        ctx = mp.get_context("fork")
        self._shared = mmap.mmap(-1, self._slots_n * self._slot_floats * 4)  # anonymous, shared across the fork
        self._slots = np.frombuffer(self._shared, dtype=np.float32).reshape(self._slots_n, self._slot_floats)
        self._conn, child = ctx.Pipe(duplex=True)
        # No CPU pinning: cdcfca2 pinned the worker and the loop to separate CPUs against the
        # scheduler's wake-affine placement; measured again here (hybrid-teleop, 20 s, twice each)
        # it made no difference (39.0 / 44.1 ms against 40.0 / 41.8 ms per simulated second), and a
        # pinned process suffers when another job holds its CPU.
        self._proc = ctx.Process(target=_worker_main, name="pcle-frames", daemon=True,
                                 args=(*self._args, child, self._conn, self._shared, self._slots_n,
                                       self._slot_floats))
        self._proc.start()
        child.close()

    def _receive(self) -> None:
        try:
            got = self._conn.recv()
        except EOFError:
            raise RuntimeError(f"the frame worker stopped (exit code {self._proc.exitcode})") from None
        job = self._got
        self._got += 1
        if job in self._dropped:
            self._dropped.discard(job)
            return
        if got is None or isinstance(got, BaseException):
            self._replies[job] = got
            return
        shape, cr, frame_sum, flags, cp, mb = got
        n = int(np.prod(shape))
        image = self._slots[job % self._slots_n, :n].reshape(shape).copy()
        self._replies[job] = TakenFrame(image, cr, frame_sum, tuple(flags), cp, mb)  # type: ignore[arg-type]

    def _result(self, job: int) -> TakenFrame | None:
        while self._got <= job:
            self._receive()
        got = self._replies.pop(job)
        if isinstance(got, BaseException):
            raise got
        return got

    def close(self) -> None:
        """Stop the worker after the frames it has (idempotent)."""
        if self._proc is None:
            return
        try:
            self._conn.send(None)
        except OSError:
            pass
        self._conn.close()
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
