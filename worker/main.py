"""Start RQ workers: `handsplice worker [--burst] [-n N]`, or `python -m worker`.

The numba kernels are compiled (or loaded from the cache) once, in the parent, before any fork:
RQ's Worker forks a work horse per job, and the horses inherit the compiled code, so no job pays
for compilation. With -n N, N worker processes are forked from that warm parent."""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import socket
import sys
import time

import redis
from rq import Worker

from lifecycle import logs
from lifecycle.settings import get_settings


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


class HandspliceWorker(Worker):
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
    from worker.tasks import on_horse_killed

    settings = get_settings()
    conn = connect(settings.redis_url)
    queue = queue_name(settings) if webhooks else settings.queue
    w = HandspliceWorker([queue], connection=conn, work_horse_killed_handler=None if webhooks else on_horse_killed)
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


def _child(burst: bool, webhooks: bool = False) -> None:
    _stop_before_rq_listens()
    _work(burst, webhooks)


def run(n: int = 1, burst: bool = False, webhooks: bool = False) -> int:
    """Run n workers on REDIS_URL until stopped (or, with burst, until the queue is empty). With
    `webhooks`, they deliver webhooks (their own queue) instead of splicing: no numba to warm."""
    settings = get_settings()
    logs.configure(settings.log_level)  # JSON lines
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
    procs = [ctx.Process(target=_child, args=(burst, webhooks), name=f"handsplice-worker-{i}") for i in range(n)]
    for p in procs:
        p.start()

    stops = 0

    def forward(signum, frame):
        # First signal: warm shutdown (finish the current job); second: cold (RQ kills the horse).
        nonlocal stops
        stops += 1
        for p in procs:
            if p.is_alive():
                os.kill(p.pid, signal.SIGTERM if stops > 1 else signum)

    signal.signal(signal.SIGINT, forward)
    signal.signal(signal.SIGTERM, forward)
    for p in procs:
        p.join()
    return max((p.exitcode or 0) for p in procs) if not stops else 0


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
