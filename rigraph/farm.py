"""Farm runs: frames of one or several rigs evaluated in chunks on a dask.distributed cluster,
every output bitwise what the serial run (``rigraph run`` without ``--workers``) writes.

``rigraph run RIG... --workers N`` starts a ``LocalCluster`` of N worker processes (one task at a
time each, BLAS on one thread, numba's threads the cores shared out: the processes are the
parallelism);
``--scheduler tcp://HOST:PORT`` uses a running cluster. From Python::

    from dask.distributed import Client
    import rigraph.farm
    with Client("tcp://farm:8786") as client:
        rigraph.farm.run(["shots/a.yaml", "shots/b.yaml"], out="out/{rig}.####.obj", client=client)

How a run goes, per rig (tasks are plain functions of their inputs, so dask may run any of them
again on another worker after a fault):

1. **Bind, once.** One task loads the rig on a worker and evaluates its first frame (plus the
   bind-time inputs of deformers switched off there but keyframed on later) with a recording
   persistent cache. Its result holds every output that does not vary with the frame, and the
   ``Inputs.memo`` entries that the engine keeps between processes (those that took at least
   ``rigraph.cache.PERSIST_SECONDS``), keyed by hash. Dask hands it to each worker once (peer to
   peer) and keeps it in their memory for the run; every task loads the rig with it as its
   persistent cache, so it reads the binds instead of computing them (``RigRun.reads`` counts
   the reads). Faster memo entries (the skin's compact influences, a few ms) are rebuilt by each
   task. The bind task also reads and feeds the user's own persistent cache (``RIGRAPH_CACHE``
   on the worker) unless ``persistent=False``.
2. **States.** For a rig with stateful nodes (``curve_dynamics``), a chain of small tasks
   simulates them chunk after chunk, pulling only the stateful nodes and what lies upstream of
   them (skinning, wrapped curves; not the resculpted meshes downstream), and exports their
   states at the frame before each chunk (:meth:`rigraph.Graph.export_states`; the first link
   simulates from the nodes' start frames, a pre-roll before the run's frames included, once);
   chunk ``k`` imports them (:meth:`rigraph.Graph.import_states`) and continues from there
   exactly as the serial run does. The chain runs at a higher priority than the chunks, so
   a chunk starts as soon as its states are known.
3. **Chunks** of consecutive frames load the rig (its text travels with the task; the files it
   names must be readable by the workers at the same paths), check that its outputs' hashes are
   the client's (the same definition and input files), evaluate their frames and write them with
   the output format's own writer into a hidden staging folder beside the output
   (:func:`rigraph.formats.staging_folder`): OBJ frames each atomically, USD as one part file per
   chunk.
4. **Assembly**, on the client once every chunk of the rig is written: the format's
   :class:`~rigraph.formats.Assembler` renames OBJ frames into place, or merges the USD parts
   into one file, atomically; then the staging folder goes.

Faults: a worker that dies (even by SIGKILL) loses no frame: dask runs its tasks again elsewhere
(a chunk rewrites its part files from scratch). A task whose worker died more than
``distributed.scheduler.allowed-failures`` times fails the run with :class:`FarmError`. A
compute error stops the run with the serial run's error: chunks after the failing frame stop
before their next frame (they look at most every ``ABORT_POLL_SECONDS``), chunks before it finish (so the error reported is the earliest, as in the
serial run), rigs before the failing one are written as the serial run would have written them,
and no output of the failing rig or later ones is written.
"""
from __future__ import annotations

import contextlib
import math
import os
import pickle
import secrets
import shutil
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

from distributed import KilledWorker, WorkerPlugin

from .cache import MISSING, open_disk_cache
from .errors import ComputeError, RigError
from .formats import assembler_for, open_writer, staging_folder, write_frames
from .node import Deformer

#: Environment of LocalCluster workers: BLAS and OpenMP on one thread in each process (numba's
#: threads are the machine's cores shared out between the workers: see :func:`local_client`).
WORKER_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
#: A running chunk looks at most this often (seconds) whether the run was stopped.
ABORT_POLL_SECONDS = 0.2
#: Chunks per worker that the default chunk size aims at (several, so a lost or slow worker's
#: share is spread over the others, and stateful rigs' chunks start early).
CHUNKS_PER_WORKER = 4
MAX_CHUNK_FRAMES = 64
#: Per-frame values a task's rig keeps (each frame is evaluated once, as in ``rigraph run``).
TASK_FRAME_CACHE_BYTES = 64 << 20


class FarmError(RigError):
    """A farm run failed for another reason than a compute error (a task whose workers kept
    dying, a worker that sees another rig than the client); the message says which and how to fix."""

    exit_status = 1  # for the rigraph command


@dataclass
class RigRun:
    """What a farm run did for one rig. ``counts``/``seconds``/``reads`` are per graph node,
    summed over every task of the rig on every worker (computes, time in computes, outputs read
    from the shipped bind or a persistent cache); ``task_seconds`` is the tasks' time in all,
    ``bind_bytes`` what the bind weighs as it travels, ``assemble_seconds`` the client's
    assembly of the output."""

    path: str
    out: str | None
    frames: list[int]
    chunks: list[list[int]]
    counts: dict[str, int] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)
    reads: dict[str, int] = field(default_factory=dict)
    bind_seconds: float = 0.0
    bind_entries: int = 0
    bind_bytes: int = 0
    task_seconds: float = 0.0
    tasks: int = 0
    assemble_seconds: float = 0.0


@dataclass
class FarmRun:
    """What :func:`run` returns: one :class:`RigRun` per rig, the wall time and the workers."""

    rigs: list[RigRun]
    seconds: float
    workers: int


# ----------------------------------------------------------------------------------------------
# Clusters


@contextlib.contextmanager
def local_client(workers: int):
    """A ``Client`` of a new ``LocalCluster`` of ``workers`` processes running one task at a time
    each, BLAS quiet (:data:`WORKER_ENV`) and numba's parallel kernels on the cores shared out
    (``NUMBA_NUM_THREADS``: one each with as many workers as cores, as serially with one worker),
    closed on leaving the block."""
    import logging

    from distributed import Client, LocalCluster

    if workers < 1:
        raise ValueError(f"--workers {workers}: give at least one worker")
    env = dict(WORKER_ENV, NUMBA_NUM_THREADS=str(max(1, (os.cpu_count() or 1) // workers)))
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                           scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},  # its HTTP routes: any free port
                           silence_logs=logging.ERROR, env=env)
    try:
        with Client(cluster) as client:
            yield client
    finally:
        cluster.close()


@contextlib.contextmanager
def scheduler_client(address: str, timeout: float = 30.0):
    """A ``Client`` of the running cluster at ``address`` (``tcp://HOST:PORT``)."""
    from distributed import Client

    try:
        client = Client(address, timeout=timeout)
    except OSError as error:
        raise FarmError(f"--scheduler {address}: cannot reach the scheduler ({error}); start one with "
                        f"`dask scheduler` and workers with `dask worker {address} --nthreads 1`") from None
    with client:
        yield client


# ----------------------------------------------------------------------------------------------
# The run


def run(rigs, out: str | None = None, client=None, frames: tuple[int, int] | None = None,
        chunk_frames: int | None = None, persistent: bool = True,
        progress: Callable[[int, int], None] | None = None) -> FarmRun:
    """Evaluate ``rigs`` (rig file paths) on the cluster of ``client`` (default: dask's current
    client) and write ``out``; see the module docstring for how.

    - ``out``: as ``rigraph run --out`` (``x.####.obj``, ``x.usda``...); ``{rig}`` in it becomes
      each rig file's name without suffix, and is needed with several rigs. None evaluates only.
    - ``frames``: ``(first, last)`` for every rig (default: each rig's own range).
    - ``chunk_frames``: frames per chunk (default: about ``CHUNKS_PER_WORKER`` chunks per
      worker thread over all rigs, at most ``MAX_CHUNK_FRAMES``).
    - ``persistent``: let the bind tasks use the workers' persistent cache (``RIGRAPH_CACHE``).
    - ``progress(done, total)``: called as frames are done on any worker.

    Raises :class:`~rigraph.errors.RigFileError` for a bad rig file (before anything runs), the
    worker's :class:`~rigraph.errors.ComputeError` as it came (node, plug, frame, message) with
    its attribute ``rig`` set to the client's :class:`~rigraph.Rig` it belongs to (for
    :meth:`~rigraph.Rig.where`), a format's ``ValueError`` as the serial run would, or
    :class:`FarmError`.
    """
    from distributed import Variable, get_client

    client = client if client is not None else get_client()
    started = time.perf_counter()
    paths = [rigs] if isinstance(rigs, (str, os.PathLike)) else list(rigs)
    if not paths:
        raise ValueError("no rig to run")
    jobs = [_Job.prepare(index, path, frames, out, len(paths)) for index, path in enumerate(paths)]
    _check_outputs_differ(jobs)
    workers = max(1, sum(client.nthreads().values()))
    size = chunk_frames or _default_chunk(sum(len(job.frames) for job in jobs), workers)
    if size < 1:
        raise ValueError(f"chunk_frames must be at least 1, got {size}")
    token = secrets.token_hex(6)
    client.register_plugin(_WorkerSetup(), name="rigraph-worker-setup")
    stop = Variable(f"rigraph-stop-{token}", client=client)
    stop.set(None)
    topic = f"rigraph-progress-{token}"
    done_frames: set = set()
    total = sum(len(job.frames) for job in jobs)
    lock = threading.Lock()
    finished = threading.Event()

    def on_event(event):
        with lock:
            done_frames.add(tuple(event[1]))
            count = len(done_frames)
        if progress is not None and not finished.is_set():
            progress(min(count, total), total)

    client.subscribe_topic(topic, on_event)
    runs = [RigRun(str(job.path), job.out, list(job.frames), _chunks(job.frames, size)) for job in jobs]
    stagings: list[Path | None] = []
    plan: list = []
    try:
        for job, rig_run in zip(jobs, runs):
            job.token, job.topic, job.stop = token, topic, stop.name
            staging = staging_folder(job.out) if job.out else None
            stagings.append(staging)
            assembler = assembler_for(job.out) if job.out else None
            parts = [str(assembler.part(staging, Path(job.out), k)) if assembler else None
                     for k in range(len(rig_run.chunks))]
            plan.append(_submit(client, job, rig_run.chunks, parts, persistent))
        errors = _gather(plan, runs, stop)
        first_error = min(errors, key=lambda found: found[0]) if errors else None
        failed_at = first_error[0][0] if errors else len(jobs)
        for job, rig_run, (_, _, parts) in zip(jobs, runs, plan):
            if job.index < failed_at and job.out:
                assembling = time.perf_counter()
                assembler_for(job.out).assemble(Path(job.out), [Path(p) for p in parts], rig_run.chunks, job.fps)
                rig_run.assemble_seconds = time.perf_counter() - assembling
        if first_error is not None:
            raise _client_error(first_error, jobs)
    except BaseException:
        _stop_everything(stop, [future for futures, _, _ in plan for future in _flat(futures)])
        raise
    finally:
        finished.set()
        client.unsubscribe_topic(topic)
        for staging in stagings:
            if staging is not None:
                shutil.rmtree(staging, ignore_errors=True)
        with contextlib.suppress(Exception):
            stop.delete()
    if progress is not None:
        progress(total, total)
    return FarmRun(runs, time.perf_counter() - started, workers)


def _flat(futures):
    bind_info, steps, chunk_futures = futures
    return [bind_info, *steps, *chunk_futures]


def _stop_everything(stop, futures) -> None:
    """Tell running chunks to stop and wait (a little) until they did, so that nothing writes
    into a staging folder after it is removed."""
    from distributed import wait

    if all(future.done() for future in futures):
        return
    with contextlib.suppress(Exception):
        stop.set([-1, -math.inf])
        wait(futures, timeout=30)
    with contextlib.suppress(Exception):
        for future in futures:
            future.cancel()


def _default_chunk(total_frames: int, workers: int) -> int:
    return max(1, min(MAX_CHUNK_FRAMES, math.ceil(total_frames / (CHUNKS_PER_WORKER * workers))))


def _chunks(frames: Sequence[int], size: int) -> list[list[int]]:
    return [list(frames[k:k + size]) for k in range(0, len(frames), size)]


def _check_outputs_differ(jobs) -> None:
    seen = {}
    for job in jobs:
        if job.out is None:
            continue
        target = os.path.abspath(job.out)
        if target in seen:
            raise ValueError(f"{seen[target]} and {job.path} would both write {job.out}: put {{rig}} in --out "
                             f"(it becomes each rig file's name)")
        seen[target] = job.path


def _submit(client, job: "_Job", chunks, parts, persistent):
    """Submit one rig's tasks: bind, the state chain (stateful rigs) and the chunks."""
    name = f"{Path(job.path).stem}-{job.token}-{job.index}"
    bind = client.submit(_bind_task, job, persistent, key=f"rigraph-bind-{name}", priority=20)
    bind_info = client.submit(_bind_summary, bind, key=f"rigraph-bind-info-{name}", priority=20)
    steps = []  # steps[k]: the states at the frame before chunk k (the first simulates any pre-roll)
    if job.stateful:
        previous = None
        for k, chunk in enumerate(chunks):
            previous = client.submit(_state_task, job, bind, previous, chunk[0] - 1, key=f"rigraph-state-{name}-{k}",
                                     priority=10)
            steps.append(previous)
    chunk_futures = []
    for k, chunk in enumerate(chunks):
        chunk_futures.append(client.submit(_chunk_task, job, bind, steps[k] if steps else None, chunk, parts[k],
                                           key=f"rigraph-chunk-{name}-{k}", priority=0))
    return (bind_info, steps, chunk_futures), chunks, parts


def _gather(plan, runs, stop) -> list:
    """Wait for every task; sum their statistics into ``runs``; return the errors as
    ``((rig index, frame), error)``, telling running chunks to stop past the earliest one."""
    from distributed import as_completed

    owner = {}
    for index, ((bind_info, steps, chunk_futures), chunks, _) in enumerate(plan):
        owner[bind_info.key] = (index, chunks[0][0])
        for k, future in enumerate(steps):
            owner[future.key] = (index, chunks[k][0] - 1)
        for k, future in enumerate(chunk_futures):
            owner[future.key] = (index, chunks[k][0])
    futures = [future for futures, _, _ in plan for future in _flat(futures)]
    errors = []
    earliest = None
    for future in as_completed(futures):
        index, first = owner[future.key]
        if future.status == "error":
            error = future.exception()
            frame = error.frame if isinstance(error, ComputeError) and error.frame is not None else first
            errors.append(((index, float(frame)), error))
            if earliest is None or (index, float(frame)) < earliest:
                earliest = (index, float(frame))
                stop.set([index, float(frame)])
            continue
        if future.status != "finished":
            continue
        result = future.result()
        if result is not None:
            result.add_to(runs[index])
    return errors


def _client_error(found, jobs):
    (index, _), error = found
    if isinstance(error, ComputeError):
        error.rig = jobs[index].client_rig
        return error
    if isinstance(error, KilledWorker):
        return FarmError(f"{jobs[index].path}: workers kept dying while running its tasks ({error}); look at the "
                         f"workers' logs (out of memory?)")
    return error


# ----------------------------------------------------------------------------------------------
# What travels to the workers


@dataclass
class _Job:
    """One rig of a run, as the workers receive it: its text (so every task sees the rig the
    client loaded), where it was read from, the frames, and its outputs' hashes to check."""

    index: int
    path: str
    text: str
    base: str
    frames: tuple[int, ...]
    fps: float
    out: str | None
    hashes: tuple[str, ...]
    stateful: bool
    token: str = ""
    topic: str = ""
    stop: str = ""
    client_rig: object = field(default=None, repr=False, compare=False)

    @classmethod
    def prepare(cls, index, path, frames, out, count) -> "_Job":
        from .rig import load

        path = Path(path)
        rig = load(path, persistent=False)  # checks the file; nothing is computed
        first, last = frames if frames is not None else rig.frame_range
        if last < first:
            raise ValueError(f"the frame range {first}-{last} is inverted: give start <= end")
        target = None
        if out is not None:
            if count > 1 and "{rig}" not in str(out):
                raise ValueError(f"--out {out}: {count} rigs would write one file; put {{rig}} in it (it becomes "
                                 f"each rig file's name)")
            target = str(out).replace("{rig}", path.stem)
            assembler_for(target)  # a format that can be written in chunks, before anything runs
        graph = rig.graph
        return cls(index=index, path=str(path), text=path.read_text(encoding="utf-8"), base=str(path.resolve().parent),
                   frames=tuple(range(int(first), int(last) + 1)), fps=rig.fps, out=target,
                   hashes=tuple(graph.output_hash(plug) for plug in rig.outputs.values()),
                   stateful=any(type(graph.node(name)).stateful for name in graph.node_names), client_rig=rig)

    def __getstate__(self):
        state = dict(self.__dict__)
        state["client_rig"] = None  # the client's own Rig stays on the client
        return state

    def load(self, persistent):
        """The rig on a worker, with ``persistent`` as its persistent cache; :class:`FarmError`
        when it is not the rig the client loaded."""
        from .rig import loads

        rig = loads(self.text, base=self.base, filename=self.path, persistent=persistent,
                    frame_cache_bytes=TASK_FRAME_CACHE_BYTES)
        hashes = tuple(rig.graph.output_hash(plug) for plug in rig.outputs.values())
        if hashes != self.hashes:
            raise FarmError(f"{self.path}: the rig a worker loaded differs from the client's (a file it reads "
                            f"changed during the run, or the worker sees other files or another rigraph or node "
                            f"library); run again with the same files and packages everywhere")
        return rig


class _Recorder:
    """The bind task's persistent cache: keeps every entry the engine writes or reads, passing
    both on to the user's persistent cache when there is one."""

    def __init__(self, backing):
        self.backing = backing
        self.entries: dict[str, object] = {}

    def get(self, key):
        value = self.backing.get(key) if self.backing is not None else MISSING
        if value is not MISSING:
            self.entries[key] = value
        return value

    def put(self, key, value) -> bool:
        if not self.keep(key, value):
            return False
        if self.backing is not None:
            self.backing.put(key, value)
        return True

    def keep(self, key, value) -> bool:
        """Keep ``value`` for the workers, unless it cannot travel (not picklable)."""
        if key in self.entries:
            return True
        try:  # out-of-band buffers: the arrays are not copied
            pickle.dumps(value, protocol=5, buffer_callback=lambda buffer: None)
        except Exception:
            return False
        self.entries[key] = value
        return True


class _Shipped:
    """A worker's persistent cache: the bind task's entries, read-only."""

    def __init__(self, entries):
        self.entries = entries

    def get(self, key):
        return self.entries.get(key, MISSING)

    def put(self, key, value) -> bool:
        return False


@dataclass
class _Stats:
    """Statistics of one task, summed into its rig's :class:`RigRun` on the client."""

    counts: dict
    seconds: dict
    reads: dict
    task_seconds: float
    bind_seconds: float = 0.0
    bind_entries: int = 0
    bind_bytes: int = 0

    @classmethod
    def of(cls, rig, started, **extra) -> "_Stats":
        graph = rig.graph
        counts = {k: v for k, v in graph.compute_counts().items() if v}
        return cls(counts, {k: graph.compute_seconds()[k] for k in counts},
                   {k: v for k, v in graph.read_counts().items() if v}, time.perf_counter() - started, **extra)

    def add_to(self, rig_run: RigRun) -> None:
        for name, count in self.counts.items():
            rig_run.counts[name] = rig_run.counts.get(name, 0) + count
            rig_run.seconds[name] = rig_run.seconds.get(name, 0.0) + self.seconds[name]
        for name, count in self.reads.items():
            rig_run.reads[name] = rig_run.reads.get(name, 0) + count
        rig_run.task_seconds += self.task_seconds
        rig_run.tasks += 1
        rig_run.bind_seconds += self.bind_seconds
        rig_run.bind_entries += self.bind_entries
        rig_run.bind_bytes += self.bind_bytes


@dataclass
class _Bind:
    entries: dict
    stats: _Stats


@dataclass
class _StateStep:
    states: dict
    stats: _Stats

    def add_to(self, rig_run: RigRun) -> None:
        self.stats.add_to(rig_run)


# ----------------------------------------------------------------------------------------------
# Tasks (run on the workers)


class _WorkerSetup(WorkerPlugin):
    """A dask worker plugin: BLAS on one thread and the node plugins loaded, on every worker
    (including those that start or restart during the run)."""

    name = "rigraph-worker-setup"

    def setup(self, worker):
        from threadpoolctl import threadpool_limits

        from .registry import load_plugins

        threadpool_limits(1, user_api="blas")  # as the rigraph command does (see rigraph.cli)
        load_plugins()


def _bind_task(job: _Job, persistent: bool) -> _Bind:
    started = time.perf_counter()
    recorder = _Recorder(open_disk_cache(persistent))
    rig = job.load(recorder)
    rig.evaluate(job.frames[0])
    _pull_switched_binds(rig, job.frames[0])
    _keep_static_outputs(rig, job.frames[0], recorder)
    stats = _Stats.of(rig, started, bind_entries=len(recorder.entries), bind_bytes=_pickled_bytes(recorder.entries))
    stats.bind_seconds = stats.task_seconds
    return _Bind(recorder.entries, stats)


def _pickled_bytes(value) -> int:
    buffers = []
    head = pickle.dumps(value, protocol=5, buffer_callback=buffers.append)
    return len(head) + sum(buffer.raw().nbytes for buffer in buffers)


def _bind_summary(bind: _Bind) -> _Stats:
    return bind.stats


def _keep_static_outputs(rig, frame, recorder) -> None:
    """Every output that does not vary with the frame and that the bind task computed or read,
    however fast (the engine's persistent cache keeps only the slow ones), under the key the
    engine asks a persistent cache for."""
    graph = rig.graph
    counts, reads = graph.compute_counts(), graph.read_counts()
    for name in graph.node_names:
        if not (counts[name] or reads[name]) or graph.is_varying(name):
            continue
        plugs = [f"{name}.{output}" for output in type(graph.node(name)).outputs]
        for plug, value in zip(plugs, graph.pull_many(plugs, frame)):
            recorder.keep(graph.output_hash(plug), value)


def _pull_switched_binds(rig, frame) -> None:
    """The bind-time work of deformers whose switches (``enabled``, ``envelope``) are keyframed
    or connected: one that is off at the first frame is on later, and its binds must be in the
    bind too, not computed by every chunk that reaches it."""
    from .animation import Animated

    graph = rig.graph
    for name in graph.node_names:
        if not isinstance(graph.node(name), Deformer):
            continue
        switches = [f"{name}.enabled", f"{name}.envelope"]
        if not any(graph.source(plug) or isinstance(graph.value(plug), Animated) for plug in switches):
            continue
        for upstream in sorted(graph.upstream(name)):
            if not graph.is_varying(upstream):
                graph.pull_many([f"{upstream}.{output}" for output in type(graph.node(upstream)).outputs], frame)


def _state_task(job: _Job, bind: _Bind, before: _StateStep | None, last: int) -> _StateStep:
    started = time.perf_counter()
    rig = job.load(_Shipped(bind.entries))
    if before is not None:
        rig.graph.import_states(before.states)
    states = rig.graph.export_states(last)
    return _StateStep(states, _Stats.of(rig, started))


def _chunk_task(job: _Job, bind: _Bind, before: _StateStep | None, frames: list[int], part: str | None):
    """Evaluate ``frames`` and write them to ``part``; None when the run was stopped."""
    from distributed import Variable, get_worker

    started = time.perf_counter()
    stop = Variable(job.stop)
    if _stopped(stop, job.index, frames[0]):
        return None
    rig = job.load(_Shipped(bind.entries))
    if before is not None:
        rig.graph.import_states(before.states)
    worker = get_worker()
    looked = [time.perf_counter()]

    def after(done, frame):
        worker.log_event(job.topic, [job.index, frame])
        if done < len(frames) and time.perf_counter() - looked[0] > ABORT_POLL_SECONDS:
            looked[0] = time.perf_counter()
            if _stopped(stop, job.index, frames[done]):
                raise _Stop

    try:
        write_frames(rig, frames, open_writer(part, job.frames, rig.fps, rig) if part else None, after)
    except _Stop:
        return None
    return _Stats.of(rig, started)


class _Stop(Exception):
    """A chunk stops: the run stopped before its next frame."""


def _stopped(stop, index: int, frame: float) -> bool:
    """Whether the run stopped at a point before (rig ``index``, ``frame``)."""
    try:
        where = stop.get(timeout=5)
    except Exception:  # the run is over and the variable gone
        return True
    return where is not None and (where[0], where[1]) < (index, float(frame))


__all__ = ["FarmError", "FarmRun", "RigRun", "WORKER_ENV", "local_client", "run", "scheduler_client"]
