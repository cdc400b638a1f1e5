"""Start RQ workers: `handsplice worker [--burst] [-n N]`, or `python -m worker`.

The numba kernels are compiled (or loaded from the cache) once, in the parent, before any fork:
RQ's Worker forks a work horse per job, and the horses inherit the compiled code, so no job pays
for compilation. With -n N, N worker processes are forked from that warm parent, which starts
one again if it dies."""

from __future__ import annotations

import faulthandler
import logging
import multiprocessing as mp
import multiprocessing.connection
import os
import resource
import signal
import socket
import sys
import time

import psutil
import redis
from rq import Worker
from rq import scheduler as rq_scheduler
from rq.utils import now

from api_schema.jobs import JobError
from lifecycle import attempts, logs
from lifecycle.jobs import records_for
from lifecycle.settings import LifecycleSettings, get_settings
from lifecycle.supervise import Supervised, die_with



def connect(url: str) -> redis.Redis:
    return redis.Redis.from_url(url)


def warm_up() -> float:
    from handsplice.align.dtw import warm_up as dtw_warm_up

    t0 = time.perf_counter()
    dtw_warm_up()
    import handsplice.pipeline  # noqa: F401  (import cost paid once, before forking)
    import handsplice.report  # noqa: F401
    _warm_matplotlib()
    return time.perf_counter() - t0


def _warm_matplotlib() -> None:
    """Fonts and the Agg canvas are set up on the first savefig; do it here, so every forked
    work horse inherits them instead of paying for it in each job's report."""
    import io

    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(2, 2))
    ax.imshow([[0.0, 1.0], [1.0, 0.0]])
    ax.plot([0, 1], [0, 1])
    ax.set_title("warm-up")
    ax.set_xlabel("x")
    fig.colorbar(ax.images[0])
    fig.savefig(io.BytesIO(), format="png")
    plt.close(fig)


def _limit_memory(limit_mb: int) -> None:
    """In the work horse: the address space may grow by `limit_mb` over what the warm parent
    mapped; beyond it allocations fail with MemoryError (the job fails with `limit_exceeded`)."""
    extra = limit_mb * 1024 * 1024
    limit = psutil.Process().memory_info().vms + extra
    _, hard = resource.getrlimit(resource.RLIMIT_AS)
    if hard != resource.RLIM_INFINITY:
        limit = min(limit, hard)
    resource.setrlimit(resource.RLIMIT_AS, (limit, hard))


def _attempt(job) -> tuple[str, str | None]:
    """(job id, attempt token) of an RQ delivery (see lifecycle.jobs.push_attempt)."""
    args = list(job.args or ())
    return (args + [None, None])[0], (args + [None, None])[1]


class _Scheduler(rq_scheduler.RQScheduler):
    """RQ's scheduler process, killed with the worker that forked it. It inherits the worker's
    Redis sockets; outliving a SIGKILLed worker, it kept the socket of the worker's pending BLMOVE
    open, so Redis handed the next job to that dead worker: moved to the intermediate queue and
    never run."""

    def start(self):
        self._status = self.Status.STARTED
        self._connection = None  # as RQ's own: a Redis client does not cross the fork
        self._process = mp.get_context("fork").Process(target=_run_scheduler, args=(self, os.getpid()),
                                                       name="Scheduler")
        self._process.start()
        return self._process


def _run_scheduler(scheduler: _Scheduler, worker_pid: int) -> None:
    die_with(worker_pid, signal.SIGKILL)
    rq_scheduler.run(scheduler)


class HandspliceWorker(Worker):
    """RQ's worker, with the job's lifecycle held by the parent while the horse works: it renews
    the attempt's lease every `beat_s`, kills the horse at the job's timeout (numba code never
    sees RQ's alarm), and reports a horse that died (crash), was killed at the timeout, or was
    stopped by a shutdown, to the attempt state machine. A Redis outage never kills the worker."""

    def __init__(self, *args, settings: LifecycleSettings, holds_attempts: bool = True, **kwargs):
        super().__init__(*args, job_monitoring_interval=settings.beat_s, **kwargs)
        self.settings, self.holds_attempts = settings, holds_attempts  # False: plain RQ (webhook deliveries)
        self.records = records_for(settings, self.connection)
        self._ending: str | None = None  # why we killed the current horse: "timeout" | "interrupted"
        self._job = None  # the delivery being executed

    def main_work_horse(self, job, queue):
        die_with(os.getppid(), signal.SIGKILL)
        if self.holds_attempts:
            _limit_memory(self.settings.job_max_memory_mb)
        super().main_work_horse(job, queue)

    def execute_job(self, job, queue):
        self._ending, self._job = None, job
        try:
            super().execute_job(job, queue)
        except (redis.ConnectionError, redis.TimeoutError) as e:
            # RQ's bookkeeping after the horse ended; the attempt's own state is in the record.
            self.log.error("Worker %s: redis unavailable after job %s: %s", self.name, job.id, e)
        finally:
            self._ending, self._job = None, None

    def maintain_heartbeats(self, job, execution):
        try:
            super().maintain_heartbeats(job, execution)
        except redis.RedisError as e:
            self.log.warning("Worker %s: heartbeat not saved (%s)", self.name, e)
        if not self.holds_attempts:
            return
        job_id, token = _attempt(job)
        if token:
            try:
                attempts.renew(self.settings, self.records, job_id, token)
            except redis.RedisError as e:
                self.log.warning("Worker %s: lease of job %s not renewed (%s)", self.name, job_id, e)
        if self._ending:
            return
        running_s = (now() - job.started_at).total_seconds() if job.started_at else 0.0
        if running_s > self.settings.job_timeout_s:
            self._kill_horse_for("timeout", job)
        elif self._stop_requested and self._shutdown_requested_date and \
                (now() - self._shutdown_requested_date).total_seconds() > self.settings.shutdown_grace_s:
            self._kill_horse_for("interrupted", job)

    def _kill_horse_for(self, why: str, job) -> None:
        self.log.warning("Worker %s: stopping job %s (%s)", self.name, job.id, why)
        self._ending = why
        self.kill_horse(signal.SIGKILL)

    def handle_work_horse_killed(self, job, retpid, ret_val, rusage):
        """The horse ended without reporting (killed by us, by the kernel, or crashed)."""
        job_id, token = _attempt(job)
        if not token or not self.holds_attempts:
            return
        s = self.settings
        try:
            if self._ending == "timeout":
                rec = self.records.get(job_id)
                stage = self.records.progress(rec)[0] if rec else None
                attempts.patiently(lambda: attempts.finish(self.records, job_id, token, "failed", error=JobError(
                    code="timeout", message=f"the job ran longer than its {s.job_timeout_s} s timeout (stage: {stage})")),
                    s.lease_s)
            elif self._ending == "interrupted":
                attempts.patiently(lambda: attempts.end_attempt(s, self.records, job_id, token, "interrupted", "worker_lost",
                                                                "the worker was stopped before the job ended"), s.lease_s)
            else:
                sig = f"signal {os.WTERMSIG(ret_val)}" if ret_val and os.WIFSIGNALED(ret_val) else f"wait status {ret_val}"
                attempts.patiently(lambda: attempts.end_attempt(s, self.records, job_id, token, "crash", "worker_crashed",
                                                                f"the process running the job died ({sig})"), s.lease_s)
        except redis.RedisError as e:  # the lease lapses and the monitor takes over
            self.log.error("Worker %s: could not record the end of job %s: %s", self.name, job_id, e)

    def request_force_stop(self, signum, frame):
        """Cold shutdown (a second stop signal): the running attempt is re-queued at once rather
        than left for the monitor."""
        job = self._job if self.horse_pid else None
        try:
            super().request_force_stop(signum, frame)
        except SystemExit:
            if job is not None:
                self._ending = self._ending or "interrupted"
                self.handle_work_horse_killed(job, None, None, None)
            raise

    def _start_scheduler(self, burst: bool = False, logging_level: str | None = "INFO", date_format=None,
                         log_format=None):
        """RQ's, with a scheduler that dies with this worker (_Scheduler)."""
        kwargs = {k: v for k, v in (("date_format", date_format), ("log_format", log_format)) if v is not None}
        self.scheduler = _Scheduler(self.queues, connection=self.connection,
                                    logging_level=logging_level if logging_level is not None else self.log.level,
                                    serializer=self.serializer, job_class=self.job_class,
                                    queue_class=self.queue_class, **kwargs)
        self.scheduler.acquire_locks()
        if self.scheduler.acquired_locks:
            if burst:
                try:
                    self.scheduler.register_birth()
                    self.scheduler.enqueue_scheduled_jobs()
                finally:
                    self.scheduler.release_locks()
                    self.scheduler.register_death()
            else:
                self.scheduler.start()

    def subscribe(self):
        """As RQ's, with a 1 s pubsub poll instead of 60 s: once unsubscribed, redis-py's pubsub
        thread sleeps out that timeout and stop() joins it, so a worker told to stop right
        after starting (or between jobs) could hang for up to a minute."""
        self.log.info("Worker %s: subscribing to channel %s", self.name, self.pubsub_channel_name)
        self.pubsub = self.connection.pubsub()
        self.pubsub.subscribe(**{self.pubsub_channel_name: self.handle_payload})
        self.pubsub_thread = self.pubsub.run_in_thread(
            sleep_time=1, daemon=True, exception_handler=self._pubsub_exception_handler)

    def _install_signal_handlers(self):
        super()._install_signal_handlers()
        if _EARLY_STOP:  # the work loop checks this first and stops cleanly
            self.log.info("Worker %s: stop signal received while starting; stopping", self.name)
            self._stop_requested = True


def _work(burst: bool, webhooks: bool = False) -> bool:
    from lifecycle.webhooks import queue_name

    settings = get_settings()
    conn = connect(settings.redis_url)
    queue = queue_name(settings) if webhooks else settings.queue
    w = HandspliceWorker([queue], connection=conn, settings=settings, holds_attempts=not webhooks)
    return w.work(burst=burst, with_scheduler=True, logging_level=settings.log_level.upper())


_EARLY_STOP: list[int] = []  # stop signals that came before RQ installed its handlers


def _remember_stop(signum, frame):
    _EARLY_STOP.append(signum)


def _stop_before_rq_listens() -> None:
    """A stop signal that arrives while the worker registers and starts its scheduler (RQ
    installs its handlers only after both) is kept, and honoured as a warm stop once RQ listens:
    docker stop and `serve` shutdown can come at any time."""
    signal.signal(signal.SIGINT, _remember_stop)
    signal.signal(signal.SIGTERM, _remember_stop)


def _child(burst: bool, webhooks: bool, parent_pid: int) -> None:
    _stop_before_rq_listens()
    die_with(parent_pid, signal.SIGTERM)  # stop warm
    _work(burst, webhooks)


def run(n: int = 1, burst: bool = False, webhooks: bool = False) -> int:
    """Run n workers on REDIS_URL until stopped (or, with burst, until the queue is empty). With
    `webhooks`, they deliver webhooks (their own queue) instead of splicing: no numba to warm."""
    settings = get_settings()
    logs.configure(settings.log_level)  # JSON lines
    faulthandler.register(signal.SIGUSR1, all_threads=True)  # `kill -USR1 PID`: every thread's stack on stderr
    if not settings.redis_url:
        print("handsplice worker: REDIS_URL is not set. Point it at the Redis the API uses, "
              "e.g. REDIS_URL=redis://host:6379/0 (`handsplice serve` starts its own workers).", file=sys.stderr)
        return 2
    try:
        connect(settings.redis_url).ping()
    except redis.RedisError as e:
        print(f"handsplice worker: cannot reach Redis at {settings.redis_url}: {e}", file=sys.stderr)
        return 1
    if webhooks:
        from lifecycle.webhooks import queue_name

        print(f"handsplice worker: {n} webhook worker(s) on queue '{queue_name(settings)}' at {settings.redis_url}",
              flush=True)
    else:
        seconds = warm_up()
        print(f"handsplice worker: {n} worker(s) on queue '{settings.queue}' at {settings.redis_url}, "
              f"data in {settings.data_dir} (numba ready in {seconds:.1f} s)", flush=True)
    if n <= 1:
        _stop_before_rq_listens()
        _work(burst, webhooks)
        return 0
    ctx = mp.get_context("fork")
    parent = os.getpid()

    def start(i: int):
        p = ctx.Process(target=_child, args=(burst, webhooks, parent), name=f"handsplice-worker-{i}")
        p.start()
        return p

    # Burst workers end when the queue is empty; otherwise a worker that dies is started again.
    slots = [Supervised(f"handsplice-worker-{i}", lambda i=i: start(i), lambda p: p.exitcode) for i in range(n)]
    stops = 0

    def forward(signum, frame):
        # First signal: warm shutdown (finish the current job); second: cold (RQ kills the horse).
        nonlocal stops
        stops += 1
        for s in slots:
            if s.running():
                os.kill(s.process.pid, signal.SIGTERM if stops > 1 else signum)

    signal.signal(signal.SIGINT, forward)
    signal.signal(signal.SIGTERM, forward)
    while not stops and (not burst or any(s.running() for s in slots)):
        if not burst:
            for s in slots:
                s.check()
        mp.connection.wait([s.process.sentinel for s in slots if s.running()], timeout=1.0)
    for s in slots:
        s.process.join()
    return max((s.process.exitcode or 0) for s in slots) if not stops else 0


def healthcheck() -> int:
    """0 if a worker of this host is registered with a fresh heartbeat (Docker HEALTHCHECK)."""
    settings = get_settings()
    try:
        conn = connect(settings.redis_url)
        host = socket.gethostname()
        alive = [w for w in Worker.all(connection=conn)
                 if w.hostname == host and w.last_heartbeat is not None]
    except (redis.RedisError, TypeError) as e:
        print(f"unhealthy: {e}", file=sys.stderr)
        return 1
    if not alive:
        print(f"unhealthy: no worker registered for host {host}", file=sys.stderr)
        return 1
    print(f"ok: {len(alive)} worker(s)")
    return 0
