"""One job runner for every multi-trial command: local processes, a Dask LocalCluster, or a running cluster.

A *task* is a plain, picklable description of one unit of work (a trial, a registration
scan, a stress trial, a calibration sweep) and the module-level function that does it:
``fn(payload, *results_of_needs) -> result``. A task may need the results of other tasks
(a hybrid trial needs the prior from its participant's registration scan); those results
are passed to it as arguments, so no backend assumes a shared filesystem. A task may also
come ``after`` others without taking their results: their work is left where the task finds it
when it shares their machine (a participant's texture, drawn once into the disk cache), and is
only done again where it does not. The client
receives every result through ``on_result`` and writes it where it belongs.

Three backends sit behind :func:`run_tasks`, chosen by a :class:`RunnerSpec`:

- ``--jobs 1``: inline, in this process;
- ``--jobs N``: N local worker processes (:class:`concurrent.futures.ProcessPoolExecutor`);
- ``--cluster local[:N]``: a Dask ``LocalCluster`` of N single-threaded worker processes;
- ``--scheduler tcp://HOST:PORT``: the workers of a running Dask scheduler.

Scheduling is longest chain first: a task's rank is its own cost estimate plus the largest
rank among the tasks that need it, and ready tasks start in decreasing rank (Dask gets the
rank as its ``priority``). Results never depend on the backend, the number of workers or
the order in which tasks finish: every task is self-contained and seeded by its payload.

Faults. A task that raises is tried again (``attempts`` times in all, two by default). A
local worker process that dies breaks the pool: the pool is rebuilt and the tasks that were
in flight are tried again, each alone in the pool, so that a death is charged only to the task
that was running when it happened (as Dask's scheduler marks tasks "suspicious"). On Dask, the scheduler moves the work of a
dead worker to another one by itself; a task whose workers died more than the scheduler's
``distributed.scheduler.allowed-failures`` times (3 by default) fails with ``KilledWorker``.
Dask assigns a few tasks to each worker ahead of time, and all of them count a death, which is
why pcle keeps Dask's tolerance instead of cutting it to one. A task that fails for good is
reported as a :class:`Failure` with its name and seed, the tasks that need it are reported as
not run, and everything else still finishes. Every result reaches ``on_result`` exactly once.
"""

from __future__ import annotations

import heapq
import os
import re
import socket
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from pcle_cli.errors import PcleInputError

#: Engine names of the backends (the ``engine`` field of the timing block).
ENGINES: tuple[str, ...] = ("inline", "processes", "dask-local", "dask-scheduler")
#: Seconds to wait for a scheduler to answer before giving up (exit 2, one line). assumption:
#: a scheduler on the same network answers within milliseconds; 5 s leaves room for a slow link.
CONNECT_TIMEOUT_S = 5.0
#: Attempts per task before it is reported as failed (the issue: "a job that fails twice").
DEFAULT_ATTEMPTS = 2
#: Packages whose versions must match between the client and every worker for identical bytes.
RESULT_PACKAGES: tuple[str, ...] = ("pcle", "numpy", "scipy", "opencv-python-headless", "pybullet", "daqp",
                                    "qpsolvers")
INSTALL_HINT = "pip install 'pcle[cluster]'"

_SCHEDULER_RE = re.compile(r"^(tcp|tls|ws|wss)://[^\s/:]+:\d{1,5}$")


# --------------------------------------------------------------------------- the spec


@dataclass(frozen=True)
class RunnerSpec:
    """Where tasks run: ``jobs`` local processes, a Dask LocalCluster, or a running scheduler."""

    jobs: int = 1
    #: ``"local"`` or ``"local:N"`` (N workers; default: ``jobs``, or the CPU count when jobs is 1).
    cluster: str | None = None
    #: Address of a running Dask scheduler, ``tcp://HOST:PORT``.
    scheduler: str | None = None
    attempts: int = DEFAULT_ATTEMPTS

    @property
    def engine(self) -> str:
        """One of :data:`ENGINES`."""
        if self.scheduler is not None:
            return "dask-scheduler"
        if self.cluster is not None:
            return "dask-local"
        return "inline" if self.jobs == 1 else "processes"

    def local_workers(self) -> int:
        """Worker count of ``--cluster local[:N]``."""
        assert self.cluster is not None
        _, _, n = self.cluster.partition(":")
        if n:
            return int(n)
        return self.jobs if self.jobs > 1 else max(1, os.cpu_count() or 1)


def runner_spec(jobs: int = 1, cluster: str | None = None, scheduler: str | None = None) -> RunnerSpec:
    """Validate the runner options (one line per problem) and check that Dask is there if asked for."""
    if jobs < 1:
        raise PcleInputError(f"--jobs must be >= 1, got {jobs}")
    if cluster is not None and scheduler is not None:
        raise PcleInputError("--cluster and --scheduler exclude each other: start a local cluster or use a running one")
    if cluster is not None:
        name, sep, n = cluster.strip().partition(":")
        if name != "local" or (sep and not (n.isdigit() and 1 <= int(n) <= 1024)):
            raise PcleInputError(f"--cluster {cluster!r}: give 'local' or 'local:N' with N workers (1-1024), "
                                 "or --scheduler tcp://HOST:PORT for a running cluster")
        cluster = cluster.strip()
    if scheduler is not None:
        scheduler = scheduler.strip()
        if "://" not in scheduler:
            scheduler = f"tcp://{scheduler}"
        if not _SCHEDULER_RE.match(scheduler) or not 0 < int(scheduler.rsplit(":", 1)[1]) < 65536:
            raise PcleInputError(f"--scheduler {scheduler!r}: give the scheduler's address as tcp://HOST:PORT")
    if scheduler is not None:
        probe(scheduler)  # first: a dead address is refused before Dask is even imported
    if cluster is not None or scheduler is not None:
        require_dask("--cluster" if cluster is not None else "--scheduler")
    return RunnerSpec(jobs=jobs, cluster=cluster, scheduler=scheduler)


def probe(address: str, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
    """Refuse a scheduler address that nothing listens on, quickly and in one line (a plain TCP connect)."""
    host, port = address.split("://", 1)[1].rsplit(":", 1)
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s):
            pass
    except OSError as exc:
        why = exc.strerror or type(exc).__name__
        raise PcleInputError(f"--scheduler {address}: nothing answers there ({why}); start a scheduler with "
                             "'dask scheduler' or check the address") from None


def as_spec(runner: RunnerSpec | int | None) -> RunnerSpec:
    """A :class:`RunnerSpec` from a spec, a process count (the old ``n_jobs``) or None (inline)."""
    if runner is None:
        return RunnerSpec()
    if isinstance(runner, RunnerSpec):
        return runner
    return runner_spec(jobs=int(runner))


def require_dask(option: str) -> None:
    """Refuse ``option`` with the install line when Dask distributed is absent."""
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise PcleInputError(f"{option} needs Dask distributed, which is not installed: {INSTALL_HINT}") from None


# --------------------------------------------------------------------------- tasks and reports


@dataclass(frozen=True)
class Task:
    """One unit of work: ``fn(payload, *results of needs)``; ``fn`` must be a module-level function."""

    name: str
    fn: Callable[..., Any]
    payload: Any
    seed: int | None = None
    #: Relative cost estimate (e.g. expected simulated seconds); orders the work, nothing else.
    cost: float = 1.0
    #: Names of the tasks whose results are passed to ``fn`` after the payload, in this order.
    needs: tuple[str, ...] = ()
    #: Names of tasks that must finish first but whose results are not passed (work they leave
    #: behind, such as a drawn texture in the disk cache); a failure of one stops this task as a
    #: failed need does.
    after: tuple[str, ...] = ()


@dataclass(frozen=True)
class Failure:
    """A task that failed every attempt (``attempts`` > 0) or was not run because a need failed (0)."""

    name: str
    seed: int | None
    error: str
    attempts: int

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "seed": self.seed, "error": self.error, "attempts": self.attempts}


@dataclass(frozen=True)
class Output:
    """What a worker sends back: the task's result and how long it took there."""

    value: Any
    wall_s: float
    cpu_s: float
    worker: str


@dataclass(frozen=True)
class RunStatus:
    """Progress of a run, handed to ``on_status`` after every change."""

    total: int
    done: int
    running: int
    failed: int
    retried: int
    elapsed_s: float
    #: Wall-clock estimate of the rest, from the cost estimates and the pace so far (None at first).
    eta_s: float | None
    last: str | None = None


@dataclass
class RunReport:
    """Which tasks finished, which failed, and the (non-deterministic) timing of the run."""

    engine: str
    workers: int
    done: list[str] = field(default_factory=list)
    failures: list[Failure] = field(default_factory=list)
    wall_s: float = 0.0
    timings: dict[str, dict[str, Any]] = field(default_factory=dict)
    retried: int = 0

    @property
    def cpu_s(self) -> float:
        """CPU seconds of the tasks (measured in the workers; the client's own time is not counted)."""
        return float(sum(t["cpu_s"] for t in self.timings.values()))

    def timing(self) -> dict[str, Any]:
        """The timing block: engine, workers, wall and CPU seconds, per-task timings. Not deterministic."""
        return {"engine": self.engine, "workers": self.workers, "wall_s": round(self.wall_s, 3),
                "cpu_s": round(self.cpu_s, 3), "tasks": len(self.timings), "retried": self.retried,
                "failed": len([f for f in self.failures if f.attempts > 0]),
                "jobs": {k: self.timings[k] for k in sorted(self.timings)}}


def _without_after(wrapped: tuple[Callable[..., Any], Any, int], *values: Any) -> Any:
    """Call a task's own ``fn`` with the results of its ``needs`` only (the ``after`` results dropped)."""
    fn, payload, n_needs = wrapped
    return fn(payload, *values[:n_needs])


def _as_needs(tasks: Sequence[Task]) -> tuple[list[Task], dict[str, Task]]:
    """The backends' view of ``tasks``: each ``after`` appended to the needs, its result dropped in the call.

    Returns the tasks to run and, by name, the task each one stands for.
    """
    out = []
    for t in tasks:
        if t.after:
            t = Task(t.name, _without_after, (t.fn, t.payload, len(t.needs)), t.seed, t.cost, (*t.needs, *t.after))
        out.append(t)
    return out, {t.name: t for t in tasks}


def call_task(fn: Callable[..., Any], payload: Any, *needs: Output) -> Output:
    """Run one task where it was sent and time it (module-level, so every backend can pickle it)."""
    wall0, cpu0 = time.perf_counter(), time.process_time()
    value = fn(payload, *(n.value for n in needs))
    return Output(value, time.perf_counter() - wall0, time.process_time() - cpu0,
                  f"{socket.gethostname()}:{os.getpid()}")


def ranks(tasks: Sequence[Task]) -> dict[str, float]:
    """Longest chain from each task to the end of the run: its cost plus the largest rank of its dependents."""
    by = {t.name: t for t in tasks}
    dependents: dict[str, list[str]] = {t.name: [] for t in tasks}
    for t in tasks:
        for n in t.needs:
            if n not in by:
                raise ValueError(f"task {t.name!r} needs {n!r}, which is not in the run")
            dependents[n].append(t.name)
    out: dict[str, float] = {}

    def rank(name: str, trail: tuple[str, ...] = ()) -> float:
        if name in trail:
            raise ValueError(f"tasks need each other in a cycle: {' -> '.join((*trail, name))}")
        if name not in out:
            out[name] = float(by[name].cost) + max((rank(d, (*trail, name)) for d in dependents[name]), default=0.0)
        return out[name]

    for t in tasks:
        rank(t.name)
    return out


class _Tracker:
    """Counts and the pace estimate behind :class:`RunStatus`."""

    def __init__(self, tasks: Sequence[Task], on_status: Callable[[RunStatus], None] | None) -> None:
        self.cost = {t.name: max(float(t.cost), 1e-9) for t in tasks}
        self.total = len(tasks)
        self.done_cost = 0.0
        self.left_cost = sum(self.cost.values())
        self.done = self.failed = self.retried = self.running = 0
        self.last: str | None = None
        self.t0 = time.perf_counter()
        self.on_status = on_status

    def finished(self, name: str, ok: bool, emit: bool = True) -> None:
        if ok:
            self.done += 1
            self.done_cost += self.cost[name]
        else:
            self.failed += 1
        self.left_cost -= self.cost[name]
        self.last = name
        if emit:
            self.emit(name)

    def emit(self, last: str | None = None) -> None:
        if self.on_status is None:
            return
        elapsed = time.perf_counter() - self.t0
        eta = elapsed * max(self.left_cost, 0.0) / self.done_cost if self.done_cost > 0 else None
        self.on_status(RunStatus(self.total, self.done, self.running, self.failed, self.retried, elapsed, eta, last))


class Runner:
    """An open backend: ``with Runner(spec) as r: r.run(tasks, ...)``.

    Opening connects to the Dask scheduler or starts the LocalCluster (and checks that every
    worker has the client's versions of the packages that shape results), so a command can do
    that before it writes anything; several runs can share one open runner.
    """

    def __init__(self, spec: RunnerSpec | int | None = None) -> None:
        self.spec = as_spec(spec)
        self.client: Any = None
        self.cluster: Any = None

    def __enter__(self) -> Runner:
        if self.spec.engine.startswith("dask") and self.client is None:
            self.client, self.cluster = connect(self.spec)
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        """Close the client and stop the LocalCluster this runner started."""
        if self.client is not None:
            self.client.close()
            self.client = None
        if self.cluster is not None:
            self.cluster.close()
            self.cluster = None

    def run(self, tasks: Sequence[Task], *, on_result: Callable[[Task, Any], None] | None = None,
            on_status: Callable[[RunStatus], None] | None = None, given: dict[str, Any] | None = None) -> RunReport:
        """Run ``tasks``; hand every result to ``on_result`` on this process (see :func:`run_tasks`)."""
        given = dict(given or {})
        names = [t.name for t in tasks]
        if len(set(names)) != len(names):
            raise ValueError("task names must be unique")
        known = set(names)
        for t in tasks:
            for n in (*t.needs, *t.after):
                if n not in known and n not in given:
                    raise ValueError(f"task {t.name!r} needs {n!r}, which is neither in the run nor given")
        tasks, original = _as_needs(tasks)
        deliver = on_result
        if on_result is not None and any(t.after for t in original.values()):
            client_on_result = on_result

            def deliver(task: Task, result: Any) -> None:  # the client sees its own task
                client_on_result(original[task.name], result)
        tracker = _Tracker(tasks, on_status)
        if self.spec.engine in ("inline", "processes"):
            report = _run_local(tasks, self.spec, given, deliver, tracker)
        else:
            opened_here = self.client is None
            self.__enter__()
            try:
                report = _run_dask(tasks, self.spec, self.client, given, deliver, tracker)
            finally:
                if opened_here:
                    self.close()
        report.wall_s = time.perf_counter() - tracker.t0
        report.retried = tracker.retried
        return report


def run_tasks(tasks: Sequence[Task], runner: Runner | RunnerSpec | int | None = None, *,
              on_result: Callable[[Task, Any], None] | None = None,
              on_status: Callable[[RunStatus], None] | None = None,
              given: dict[str, Any] | None = None) -> RunReport:
    """Run ``tasks`` on ``runner`` (an open :class:`Runner`, a spec, or a process count).

    ``given`` holds results already known (e.g. read back from the files of an interrupted run)
    for needs that are not among ``tasks``. Results are not kept: ``on_result`` writes or
    collects them. A spec is opened for this call only; an open runner stays open.
    """
    if isinstance(runner, Runner):
        return runner.run(tasks, on_result=on_result, on_status=on_status, given=given)
    with Runner(runner) as r:
        return r.run(tasks, on_result=on_result, on_status=on_status, given=given)


def _rank_key(rank: dict[str, float], order: dict[str, int], name: str) -> tuple[float, int]:
    return (-rank[name], order[name])


def _graph_ranks(tasks: Sequence[Task], given: dict[str, Any]) -> dict[str, float]:
    internal = [Task(t.name, t.fn, None, t.seed, t.cost, tuple(n for n in t.needs if n not in given)) for t in tasks]
    return ranks(internal)


# --------------------------------------------------------------------------- local backends


class _InlineExecutor:
    """The ``submit`` of an executor that runs the call at once in this process."""

    def submit(self, fn: Callable[..., Any], *args: Any) -> Any:
        from concurrent.futures import Future

        fut: Future[Any] = Future()
        try:
            fut.set_result(fn(*args))
        except (KeyboardInterrupt, SystemExit):
            raise
        except BaseException as exc:  # a failed task is reported, not raised
            fut.set_exception(exc)
        return fut

    def shutdown(self, wait: bool = True, cancel_futures: bool = False) -> None:
        return None


def _run_local(tasks: Sequence[Task], spec: RunnerSpec, given: dict[str, Any],
               on_result: Callable[[Task, Any], None] | None, tracker: _Tracker) -> RunReport:
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    from pcle_cli.trial.frame_pipeline import disable_frame_workers

    by = {t.name: t for t in tasks}
    order = {t.name: i for i, t in enumerate(tasks)}
    rank = _graph_ranks(tasks, given)
    workers = 1 if spec.engine == "inline" else max(1, min(spec.jobs, len(tasks)))
    report = RunReport(spec.engine, workers)
    outputs: dict[str, Output] = {n: Output(v, 0.0, 0.0, "given") for n, v in given.items()}
    waiting = {t.name: {n for n in t.needs if n not in given} for t in tasks}
    dependents: dict[str, list[str]] = {t.name: [] for t in tasks}
    for t in tasks:
        for n in waiting[t.name]:
            dependents[n].append(t.name)
    tries = {t.name: 0 for t in tasks}
    ready: list[tuple[tuple[float, int], str]] = []
    for name, w in waiting.items():
        if not w:
            heapq.heappush(ready, (_rank_key(rank, order, name), name))

    def new_pool() -> Any:
        if workers == 1:
            return _InlineExecutor()
        # no frame workers in the pool's processes: their siblings keep the CPUs busy
        return ProcessPoolExecutor(max_workers=workers, initializer=disable_frame_workers)

    def settled(name: str) -> None:  # forget a need's result once every task that needs it has settled
        for n in by[name].needs:
            if n in outputs and n not in given and all(d in report.timings or d in failed for d in dependents[n]):
                outputs.pop(n)

    failed: set[str] = set()

    def fail(name: str, error: str, attempts: int) -> None:
        report.failures.append(Failure(name, by[name].seed, error, attempts))
        failed.add(name)
        tracker.finished(name, ok=False, emit=False)  # shown with the tasks that replace it
        settled(name)
        for d in dependents[name]:
            if waiting[d] is not None:
                waiting[d] = None  # type: ignore[assignment]
                fail(d, f"not run: {name} failed", 0)

    pool = new_pool()
    in_flight: dict[Any, str] = {}
    suspects: set[str] = set()  # in flight when a worker died: each runs alone until it has a verdict
    try:
        while ready or in_flight:
            while ready and len(in_flight) < workers:
                name = ready[0][1]
                alone = any(in_flight[f] in suspects for f in in_flight)
                if alone or (name in suspects and in_flight):
                    break
                heapq.heappop(ready)
                task = by[name]
                tries[name] += 1
                tracker.running += 1
                fut = pool.submit(call_task, task.fn, task.payload, *(outputs[n] for n in task.needs))
                in_flight[fut] = name
            # one status a round, once the finished tasks' places are filled: "running" is what runs
            tracker.emit(tracker.last)
            done, _ = wait(list(in_flight), return_when=FIRST_COMPLETED)
            if any(isinstance(f.exception(), BrokenProcessPool) for f in done):
                # A worker process died and every task in flight died with the pool. Alone in the
                # pool, a task is charged the attempt; otherwise nobody is, and each one that was
                # in flight runs alone next, so an innocent task never fails for another's death.
                dead = list(in_flight.values())
                for fut in list(in_flight):
                    in_flight.pop(fut)
                    tracker.running -= 1
                for name in dead:
                    if len(dead) > 1:
                        tries[name] -= 1
                        suspects.add(name)
                    if tries[name] < spec.attempts:
                        tracker.retried += 1
                        heapq.heappush(ready, (_rank_key(rank, order, name), name))
                    else:
                        suspects.discard(name)
                        fail(name, "its worker process died", tries[name])
                pool.shutdown(wait=False, cancel_futures=True)
                pool = new_pool()
                continue
            for fut in done:
                name = in_flight.pop(fut)
                tracker.running -= 1
                suspects.discard(name)
                exc = fut.exception()
                if exc is None:
                    out: Output = fut.result()
                    report.timings[name] = _timing(by[name], out, tries[name])
                    if dependents[name]:
                        outputs[name] = out
                    if on_result is not None:
                        on_result(by[name], out.value)
                    report.done.append(name)
                    tracker.finished(name, ok=True, emit=False)
                    settled(name)
                    for d in dependents[name]:
                        w = waiting[d]
                        if w is not None:
                            w.discard(name)
                            if not w:
                                heapq.heappush(ready, (_rank_key(rank, order, d), d))
                elif tries[name] < spec.attempts:
                    tracker.retried += 1
                    heapq.heappush(ready, (_rank_key(rank, order, name), name))
                else:
                    fail(name, _describe(exc), tries[name])
        tracker.emit(tracker.last)  # the last task's end
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    return report


def _timing(task: Task, out: Output, attempts: int | None) -> dict[str, Any]:
    return {"seed": task.seed, "wall_s": round(out.wall_s, 3), "cpu_s": round(out.cpu_s, 3), "worker": out.worker,
            "attempts": attempts}


def _describe(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return f"{type(exc).__name__}: {text}"[:300]


# --------------------------------------------------------------------------- Dask


def _versions() -> dict[str, str | None]:
    """Versions of the packages that shape results, as installed where this runs."""
    from importlib.metadata import PackageNotFoundError, version

    out: dict[str, str | None] = {}
    for p in RESULT_PACKAGES:
        try:
            out[p] = version(p)
        except PackageNotFoundError:
            out[p] = None
    return out


def connect(spec: RunnerSpec) -> tuple[Any, Any]:
    """A Dask client for ``spec`` (and the LocalCluster it started, or None); one-line errors."""
    require_dask("--cluster" if spec.cluster is not None else "--scheduler")
    import logging

    import dask
    from distributed import Client, LocalCluster

    for name in ("distributed", "distributed.nanny", "distributed.worker", "distributed.scheduler"):
        logging.getLogger(name).setLevel(logging.ERROR)  # worker deaths are reported as failures, not log noise
    cluster = None
    if spec.cluster is not None:
        cluster = LocalCluster(n_workers=spec.local_workers(), threads_per_worker=1, processes=True,
                               dashboard_address=":0")
        client = Client(cluster, timeout=f"{CONNECT_TIMEOUT_S}s")
    else:
        try:
            with dask.config.set({"distributed.comm.timeouts.connect": f"{CONNECT_TIMEOUT_S}s"}):
                client = Client(spec.scheduler, timeout=f"{CONNECT_TIMEOUT_S}s")
        except (OSError, TimeoutError) as exc:
            raise PcleInputError(f"--scheduler {spec.scheduler}: no Dask scheduler answered within "
                                 f"{CONNECT_TIMEOUT_S:g} s ({type(exc).__name__}); start one with 'dask scheduler' "
                                 "or check the address (is it a Dask scheduler?)") from None
    try:
        _check_workers(client, spec)
    except BaseException:
        client.close()
        if cluster is not None:
            cluster.close()
        raise
    return client, cluster


def _check_workers(client: Any, spec: RunnerSpec) -> None:
    """Every worker must run the client's versions of the packages that shape the results."""
    mine = _versions()
    try:
        theirs = client.run(_versions)
    except Exception as exc:  # a worker without pcle cannot even unpickle _versions
        raise PcleInputError(f"{spec.scheduler or spec.cluster}: a worker cannot run pcle ({_describe(exc)}); "
                             f"install the same pcle on every worker ({INSTALL_HINT})") from None
    for addr, vers in sorted(theirs.items()):
        diff = [f"{p} {vers.get(p)} (here {mine[p]})" for p in RESULT_PACKAGES if vers.get(p) != mine[p]]
        if diff:
            raise PcleInputError(f"worker {addr} has {', '.join(diff)}; results would differ: install the same "
                                 "versions on every worker")


def _workers(client: Any) -> int:
    info = client.scheduler_info()
    return int(sum(int(w.get("nthreads", 1)) for w in info.get("workers", {}).values()))


def _dask_key(prefix: str, name: str) -> str:
    return f"{prefix}-" + re.sub(r"[^A-Za-z0-9_.-]+", "_", name)


def _run_dask(tasks: Sequence[Task], spec: RunnerSpec, client: Any, given: dict[str, Any],
              on_result: Callable[[Task, Any], None] | None, tracker: _Tracker) -> RunReport:
    import uuid

    from distributed import as_completed

    futures: dict[str, Any] = {}
    try:
        report = RunReport(spec.engine, _workers(client))
        by = {t.name: t for t in tasks}
        rank = _graph_ranks(tasks, given)
        prefix = f"pcle-{uuid.uuid4().hex[:12]}"  # one run's keys never collide with another client's
        consts = {n: Output(v, 0.0, 0.0, "given") for n, v in given.items()}
        pending: set[str] = set(by)

        def submit(name: str) -> Any:
            if name in futures:
                return futures[name]
            task = by[name]
            args = [consts[n] if n in consts else submit(n) for n in task.needs]
            futures[name] = client.submit(call_task, task.fn, task.payload, *args, key=_dask_key(prefix, name),
                                          priority=rank[name], retries=spec.attempts - 1, pure=False)
            return futures[name]

        for t in sorted(tasks, key=lambda t: -rank[t.name]):
            submit(t.name)
        name_of = {f.key: n for n, f in futures.items()}
        ac = as_completed(list(futures.values()))
        last_poll = 0.0
        while pending:
            batch = ac.next_batch(block=False)
            if not batch:
                now = time.perf_counter()
                if now - last_poll > 1.0:
                    last_poll = now
                    tracker.running = _processing(client, set(name_of))
                    tracker.emit()
                time.sleep(0.1)
                continue
            for fut in batch:
                name = name_of[fut.key]
                if name not in pending:
                    continue
                pending.discard(name)
                if fut.status == "finished":
                    out: Output = fut.result()
                    report.timings[name] = _timing(by[name], out, None)  # Dask retries on its own
                    if on_result is not None:
                        on_result(by[name], out.value)
                    report.done.append(name)
                    tracker.finished(name, ok=True)
                else:
                    exc = fut.exception()
                    needs_failed = [n for n in by[name].needs if n in futures and futures[n].status == "error"]
                    if needs_failed:
                        err, attempts = f"not run: {needs_failed[0]} failed", 0
                    else:
                        err, attempts = _describe(exc), spec.attempts
                    report.failures.append(Failure(name, by[name].seed, err, attempts))
                    tracker.finished(name, ok=False)
            # release what nobody needs any more (the scheduler keeps what pending tasks still need)
            for name in [n for n in futures if n not in pending]:
                if all(d not in pending for d in by if name in by[d].needs):
                    futures.pop(name).release()
        report.failures.sort(key=lambda f: f.name)
        return report
    finally:  # an interrupted client cancels what it submitted (a shared scheduler keeps no orphans)
        if futures:
            client.cancel(list(futures.values()))


def _processing(client: Any, keys: set[str]) -> int:
    """Tasks of this run that are running: those assigned to a worker, at most its thread count each."""
    try:
        proc = client.processing()
        threads = {a: int(w.get("nthreads", 1)) for a, w in client.scheduler_info().get("workers", {}).items()}
    except Exception:  # progress only
        return 0
    return int(sum(min(threads.get(a, 1), sum(1 for k in ks if k in keys)) for a, ks in proc.items()))
