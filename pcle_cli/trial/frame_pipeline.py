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
bytes with the worker and without it (``tests/test_frame_pipeline.py``). The inputs, the scores
and the image go through a ring of slots in shared memory, without a system call per frame.

A thread instead of a process was measured and rejected: the GIL's hand-overs between the two
threads' many short Python steps made a simulated second 1.7x *slower* in wall time (149 against
85 ms, 2.2x the CPU; ``sys.setswitchinterval`` from 5 ms to 50 us did not help).

Worker or not is a property of the machine, not of the simulation, so it is not in the profile:
``pcle run``, ``pcle register``, ``pcle bench`` and studies run one job at a time (``--jobs 1``)
use it when the process may use two or more CPUs (:func:`frame_worker_default`); the workers of
a pool of trial processes (``--jobs N``, a Dask cluster, ``pcle stress``) do not, since their
siblings already keep the CPUs busy.
"""

from __future__ import annotations

import math
import mmap
import multiprocessing as mp
import os
import platform
import signal
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from pcle_cli.focus.cr import cr as cr_score
from pcle_cli.focus.metrics import cpbd as cpbd_score
from pcle_cli.focus.metrics import mbm as mbm_score

#: Frames on which CPBD and MBM are computed (about 10 ms each): every Nth frame (2 Hz at 60 Hz).
QUALITY_EVERY_FRAMES = 30
#: Quality frames whose CPBD and MBM a trial making its frames in its own process scores together
#: (assumption, measured in issue 15's twelfth round: in the loop a quality frame's two scores
#: cost about 1.7 ms, the caches cold from the control tick; 16 of them back to back about 1.0 ms
#: each). 16 frames are 8 simulated seconds and about 2 MB of images held.
QUALITY_BATCH_N = 16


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
    #: A quality frame whose CPBD and MBM are still to be scored (:func:`quality_scores`; ``cpbd``
    #: and ``mbm`` are NaN until then): see :class:`QualityBatch`.
    quality_pending: bool = False


def quality_scores(img: np.ndarray) -> tuple[float, float]:
    """``(CPBD, MBM)`` of a frame: the two image-quality metrics a trial records on its quality frames."""
    return cpbd_score(img), mbm_score(img)


def take_frame(imager: Any, inputs: tuple[Any, ...], t_s: float, injector: Any, monitor: Any,
               quality: bool, defer_quality: bool = False) -> TakenFrame | None:
    """Render a frame from its inputs and score it (``None``: an injected stall, no frame arrives).

    ``imager.render(*inputs)`` makes the pixels, ``injector.frame`` applies the image faults,
    then CR (the pipeline's score), the monitor's
    :meth:`~pcle_cli.control.safety.SafetyMonitor.frame_statistics` and, when ``quality``, CPBD
    and MBM (or, with ``defer_quality``, a frame marked ``quality_pending`` for its recorder to
    score later). Reads nothing that the loop changes.
    """
    img = injector.frame(t_s, imager.render(*inputs))
    if img is None:
        return None
    cr = cr_score(img)
    frame_sum, flags = monitor.frame_statistics(img)
    cp = mb = math.nan
    if quality:
        if defer_quality:
            return TakenFrame(img, cr, frame_sum, flags, cp, mb, True)
        cp, mb = quality_scores(img)
    return TakenFrame(img, cr, frame_sum, flags, cp, mb)


class QualityBatch:
    """CPBD and MBM of a trial's quality frames, scored :data:`QUALITY_BATCH_N` at a time.

    Nothing a controller, the operator or the safety monitor sees depends on them: they go to
    ``frames.csv`` alone. A trial that makes its frames in its own process (a study's, a stress
    run's) therefore leaves them out of the frame (:func:`take_frame` with ``defer_quality``) and
    hands the frame's record row and image here; :meth:`score` fills the rows' ``cpbd`` and
    ``mbm`` entries (the same function of the same image: the same values) back to back, while
    the metrics' code and buffers stay in the caches, and the recorder calls it before anyone reads
    its frame table. A frame worker on the second CPU scores them as it makes the frames instead.
    """

    def __init__(self, cpbd_col: int, mbm_col: int, batch_n: int = QUALITY_BATCH_N) -> None:
        self._cols = (int(cpbd_col), int(mbm_col))
        self._batch_n = int(batch_n)
        self._pending: list[tuple[list[float], np.ndarray]] = []

    def add(self, row: list[float], img: np.ndarray) -> None:
        """Keep a quality frame's record row and image; score the batch once it is full."""
        self._pending.append((row, img))
        if len(self._pending) >= self._batch_n:
            self.score()

    def score(self) -> None:
        """Fill every kept row's CPBD and MBM (idempotent)."""
        pending, self._pending = self._pending, []
        c_cp, c_mb = self._cols
        for row, img in pending:
            row[c_cp], row[c_mb] = quality_scores(img)

    def __len__(self) -> int:
        return len(self._pending)


#: Whether this process may start frame workers; pools of trial processes switch it off in their
#: workers (:func:`disable_frame_workers`), whose siblings already keep the CPUs busy.
_workers_allowed = True


def disable_frame_workers() -> None:
    """Make the frames in this process from now on (an initializer of a pool of trial processes)."""
    global _workers_allowed
    _workers_allowed = False


#: Shortest run that forks a frame worker [simulated s] (assumption, measured: the fork and the
#: worker's start cost a 0.01 s run 75 ms of CPU, 1.39 against 1.31 s, and the worker saves about
#: 20 ms of wall time per simulated second, so it pays after a few simulated seconds).
FRAME_WORKER_MIN_S = 5.0


def frame_worker_default(duration_s: float | None = None) -> bool:
    """Whether a trial here (of ``duration_s`` simulated seconds, when known) should make its frames in a worker.

    When this process runs its trials one at a time (not a worker of a pool: see
    :func:`disable_frame_workers`; not a daemonic process, which may not fork), on x86-64, with
    fork and two CPUs of its own, on Linux, and the run lasts at least :data:`FRAME_WORKER_MIN_S`.
    x86-64 because the worker and the loop hand frames over through shared memory without locks,
    which relies on its ordering of stores (see :func:`_worker_main`).
    """
    if duration_s is not None and duration_s < FRAME_WORKER_MIN_S:
        return False
    return (_workers_allowed and not mp.current_process().daemon and not _in_dask_worker() and _worker_possible()
            and len(_cpus()) >= 2)


def _in_dask_worker() -> bool:
    """Whether this code runs in a task of a Dask worker (one started without a nanny is not daemonic)."""
    import sys

    distributed = sys.modules.get("distributed")
    if distributed is None:
        return False
    try:
        distributed.get_worker()
    except (ValueError, AttributeError):
        return False
    return True


def _worker_possible() -> bool:
    """Linux on x86-64 (fork is unsafe on macOS with its system frameworks loaded; the hand-over needs x86's store order)."""
    return (platform.system() == "Linux" and platform.machine().lower() in ("x86_64", "amd64")
            and "fork" in mp.get_all_start_methods())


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


#: The worker's and a waiting loop's poll period [s] (assumption: a frame is needed two frame
#: periods after it is taken, 1.7 ms of wall time at 20x real time; a sleep of 50 us wakes after
#: about 0.1 ms with Linux's default timer slack).
POLL_S = 50e-6
#: Poll period once the worker has had nothing to do for :data:`IDLE_AFTER_S` [s], and that
#: wait (assumption, measured: polling every 50 us, a worker with nothing to do used about a fifth
#: of a CPU; but a back-off after 2 ms made a 20x loop wait for its frames, the waits slowed the
#: loop, the longer gaps kept the worker backed off, and a simulated second took 56-92 ms
#: against 35-44. At 50 ms no loop running at real time or faster, 16.7 ms a frame, backs it off:
#: only a paused or finished loop does).
POLL_IDLE_S = 1e-3
IDLE_AFTER_S = 0.05
#: How often an idle worker checks that its parent still lives [s] (assumption).
PARENT_CHECK_S = 0.25
#: How long the loop waits for a frame before it calls the worker wedged [s] (assumption).
WAIT_LIMIT_S = 60.0

# The shared block: a header of int64 counters, then per slot a request, a reply and an image.
_H_SENT, _H_DONE, _H_STOP = 0, 1, 2
_REQ_N = 8  # distance, x, y, roll, vx, vy, t_s, quality
_REP_N = 9  # status, cr, frame_sum, blank, saturated, cpbd, mbm, rows, columns
_OK, _STALLED, _FAILED = 1.0, 2.0, 3.0


def _views(shared: mmap.mmap, slots_n: int, slot_floats: int) -> tuple[np.ndarray, ...]:
    """The header, requests, replies and images in the shared block (the same layout in both processes)."""
    hdr = np.frombuffer(shared, dtype=np.int64, count=4)
    off = hdr.nbytes
    req = np.frombuffer(shared, dtype=np.float64, count=slots_n * _REQ_N, offset=off).reshape(slots_n, _REQ_N)
    off += req.nbytes
    rep = np.frombuffer(shared, dtype=np.float64, count=slots_n * _REP_N, offset=off).reshape(slots_n, _REP_N)
    off += rep.nbytes
    img = np.frombuffer(shared, dtype=np.float32, count=slots_n * slot_floats, offset=off).reshape(slots_n, slot_floats)
    return hdr, req, rep, img


def _block_bytes(slots_n: int, slot_floats: int) -> int:
    return 4 * 8 + slots_n * (_REQ_N + _REP_N) * 8 + slots_n * slot_floats * 4


def _worker_main(imager: Any, injector: Any, monitor: Any, shared: mmap.mmap, slots_n: int, slot_floats: int,
                 conn: Any, parent_end: Any, parent_pid: int) -> None:
    """The worker's loop: take each request in order, write its reply and image, publish it; until told to stop.

    Requests and replies go through the shared block, so that neither side makes a system call
    per frame (a pipe's write, which wakes the other process, cost the loop about 60 us a frame
    on this machine): the worker polls the request counter every :data:`POLL_S` (every
    :data:`POLL_IDLE_S` once it has waited :data:`IDLE_AFTER_S` for work, as a paused loop makes it). A reply is
    written before the done counter that publishes it, and x86-64 keeps stores in order
    (:func:`frame_worker_default` offers the worker on x86-64 only). An exception goes over the
    pipe. The worker stops when told, or when its parent has gone.
    """
    parent_end.close()  # the fork copied the parent's end
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    hdr, req, rep, img = _views(shared, slots_n, slot_floats)
    job = 0
    sleep, clock = time.sleep, time.monotonic
    idle_since = checked = clock()
    while not hdr[_H_STOP]:
        if job >= hdr[_H_SENT]:
            now = clock()
            if now - checked > PARENT_CHECK_S:
                if os.getppid() != parent_pid:
                    break
                checked = now
            sleep(POLL_S if now - idle_since < IDLE_AFTER_S else POLL_IDLE_S)
            continue
        k = job % slots_n
        distance, x, y, roll, vx, vy, t_s, quality = req[k].tolist()
        inputs = (distance, np.array([x, y]), roll, np.array([vx, vy]), t_s)
        try:
            taken = take_frame(imager, inputs, t_s, injector, monitor, quality != 0.0)
            if taken is None:
                rep[k, 0] = _STALLED
            else:
                frame = np.ascontiguousarray(taken.image, dtype=np.float32)
                if frame.size > slot_floats or frame.ndim != 2:
                    raise RuntimeError(f"a frame of shape {frame.shape} does not fit the shared slot of {slot_floats} px")
                img[k, :frame.size] = frame.ravel()
                rep[k, 1:] = (taken.cr, taken.frame_sum, taken.flags[0], taken.flags[1], taken.cpbd, taken.mbm,
                              frame.shape[0], frame.shape[1])
                rep[k, 0] = _OK
        except Exception as exc:  # the parent raises it when it asks for this frame
            rep[k, 0] = _FAILED
            try:
                conn.send(exc)
            except Exception:  # an exception that does not pickle
                conn.send(RuntimeError(f"frame worker: {exc!r}"))
        job += 1
        hdr[_H_DONE] = job  # publishes the reply written above
        idle_since = clock()
    conn.close()


class FramePipeline:
    """Makes frames with :func:`take_frame`, in order: in a forked worker process, or in this one (``worker=False``).

    ``imager``, ``injector`` and ``monitor`` are the arguments of :func:`take_frame`; the worker
    is forked at the first :meth:`submit` (so after every frame rendered before the loop) and
    uses its inherited copies. ``max_in_flight`` bounds the frames submitted and not yet
    collected (the latency in frames, plus one); the shared ring has two slots more. Where the
    worker cannot run (not x86-64, or no fork) the frames are made in this process whatever
    ``worker`` says.

    In this process the frames are made in batches: when a frame's result is first asked for
    (at its arrival), every frame submitted until then is made, one after another, in
    submission order. With two frame periods of latency that is three frames at a time, made
    while the renderer's buffers, the texture's rows and the kernels' code are still in the
    caches (measured: about a tenth less CPU for the frames than one frame per acquisition
    tick, hybrid teleop, 20 s, three pairs). The order of the frames is the order they were taken in,
    so the imager's noise stream and its at-rest reuse see the same sequence and a run is the same
    bytes either way. A frame that fails raises when its result is asked for, as from the worker.
    Frames that nobody asks for (dropped ones, during an injected image stall) are made once as
    many are waiting as the ring has slots, so that a long stall does not end in a long batch.
    """

    def __init__(self, imager: Any, injector: Any, monitor: Any, worker: bool, max_in_flight: int = 4,
                 max_frame_px: int = 512, defer_quality: bool = False) -> None:
        self.worker = bool(worker) and _worker_possible()
        self._args = (imager, injector, monitor)
        self._slots_n = max(2, int(max_in_flight) + 2)
        self._slot_floats = int(max_frame_px) ** 2
        self._proc: Any = None
        self._sent = 0
        self._got = 0
        self._replies: dict[int, TakenFrame | None | BaseException] = {}
        self._dropped: set[int] = set()
        #: Frames submitted and not yet made in this process (no worker): (job, inputs, t_s, quality).
        self._pending: list[tuple[int, tuple[Any, ...], float, bool]] = []
        #: Made here, a quality frame comes back ``quality_pending`` (its owner scores it later:
        #: :class:`QualityBatch`); the worker scores them itself.
        self.defer_quality = bool(defer_quality)

    def submit(self, inputs: tuple[Any, ...], t_s: float, quality: bool, keep: bool = True) -> FrameJob:
        """Start the frame of ``inputs`` (:meth:`World.frame_inputs`) taken at ``t_s``.

        ``keep=False``: the frame is made (the imager's frame count moves on) and dropped unread.
        """
        job = self._sent
        if not keep:
            self._dropped.add(job)
        if self.worker and self._proc is None:
            self._start()  # may find that the frames must be made here after all (self.worker = False)
        if not self.worker:
            self._sent = job + 1
            self._pending.append((job, inputs, t_s, quality))
            if len(self._pending) >= self._slots_n:  # frames nobody asks for (an image stall): make them now
                self._make_pending()
            return FrameJob(self, job)
        while self._sent - self._got >= self._slots_n - 1:  # the ring is full: collect the oldest first
            self._receive()
        distance, xy, roll, v, _ = inputs
        self._req[job % self._slots_n] = (float(distance), float(xy[0]), float(xy[1]), float(roll), float(v[0]),
                                          float(v[1]), float(t_s), 1.0 if quality else 0.0)
        self._sent = job + 1
        self._hdr[_H_SENT] = self._sent  # publishes the request written above
        return FrameJob(self, job)

    def _start(self) -> None:
        """Fork the worker; where that fails (a daemonic process may not have children) make the frames at once.

        Not while OpenCV runs on more than one thread (``pcle bench --threads N``): its thread pool
        does not survive a fork, and a worker's first OpenCV call waited forever for pool threads
        that were not copied (measured: ``trial_second`` hung until :data:`WAIT_LIMIT_S`). pcle
        runs OpenCV on one thread (``focus/metrics.py``), in the loop and in the worker alike.
        """
        import cv2

        if cv2.getNumThreads() != 1:
            self.worker = False
            return
        ctx = mp.get_context("fork")
        self._shared = mmap.mmap(-1, _block_bytes(self._slots_n, self._slot_floats))  # anonymous, shared across the fork
        self._hdr, self._req, self._rep, self._img = _views(self._shared, self._slots_n, self._slot_floats)
        self._conn, child = ctx.Pipe(duplex=False)
        # No CPU pinning: cdcfca2 pinned the worker and the loop to separate CPUs against the
        # scheduler's wake-affine placement; measured again here (hybrid-teleop, 20 s, twice each)
        # it made no difference (39.0 / 44.1 ms against 40.0 / 41.8 ms per simulated second), and a
        # pinned process suffers when another job holds its CPU.
        proc = ctx.Process(target=_worker_main, name="pcle-frames", daemon=True,
                           args=(*self._args, self._shared, self._slots_n, self._slot_floats, child, self._conn,
                                 os.getpid()))
        try:
            proc.start()
        except (AssertionError, OSError):  # "daemonic processes are not allowed to have children", no memory
            self.worker = False  # nothing was submitted yet: the same frames, made here
            self._conn.close()
        else:
            self._proc = proc
        finally:
            child.close()

    def _wait(self, job: int) -> None:
        """Wait until the worker has published ``job``: spin for a moment, then poll, checking that it lives."""
        hdr = self._hdr
        t0 = time.perf_counter()
        spin_until = t0 + 2e-3
        while hdr[_H_DONE] <= job:
            now = time.perf_counter()
            if now < spin_until:
                continue
            if not self._proc.is_alive():
                raise RuntimeError(f"the frame worker stopped (exit code {self._proc.exitcode})")
            if now - t0 > WAIT_LIMIT_S:
                raise RuntimeError(f"the frame worker gave no frame in {WAIT_LIMIT_S:g} s")
            time.sleep(POLL_S)

    def _receive(self) -> None:
        job = self._got
        if self._hdr[_H_DONE] <= job:
            self._wait(job)
        self._got = job + 1
        k = job % self._slots_n
        status, cr, frame_sum, blank, saturated, cp, mb, rows, cols = self._rep[k].tolist()
        if status == _FAILED:
            got: TakenFrame | None | BaseException = self._conn.recv()
        elif status == _STALLED:
            got = None
        else:
            n = int(rows) * int(cols)
            image = self._img[k, :n].reshape(int(rows), int(cols)).copy()
            got = TakenFrame(image, cr, frame_sum, (blank != 0.0, saturated != 0.0), cp, mb)
        self._keep(job, got)

    def _keep(self, job: int, got: TakenFrame | None | BaseException) -> None:
        """Keep a made frame's result for :meth:`_result`, or forget it if the frame was dropped."""
        if job in self._dropped:
            self._dropped.discard(job)
        else:
            self._replies[job] = got

    def _make_pending(self) -> None:
        """Make every frame submitted and not yet made, in submission order (no worker)."""
        imager, injector, monitor = self._args
        pending, self._pending = self._pending, []
        for job, inputs, t_s, quality in pending:
            try:
                got: TakenFrame | None | BaseException = take_frame(imager, inputs, t_s, injector, monitor, quality,
                                                                    self.defer_quality)
            except Exception as exc:  # raised when this frame's result is asked for, as from the worker
                got = exc
            self._keep(job, got)
        self._got = self._sent

    def _result(self, job: int) -> TakenFrame | None:
        if not self.worker and job not in self._replies:
            self._make_pending()
        while self._got <= job:
            self._receive()
        got = self._replies.pop(job)
        if isinstance(got, BaseException):
            raise got
        return got

    def close(self) -> None:
        """Stop the worker after the frame it is making (idempotent)."""
        if self._proc is None:
            return
        self._hdr[_H_STOP] = 1
        self._proc.join(timeout=5.0)
        if self._proc.is_alive():  # pragma: no cover - a wedged worker
            self._proc.kill()
            self._proc.join()
        self._proc = None
        self._conn.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # pragma: no cover - interpreter shutdown
            pass
