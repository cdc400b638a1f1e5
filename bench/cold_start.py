"""Cold start: a fresh process's first job, with and without the numba cache, and warm_up().

    python bench/cold_start.py

Each case runs in a new Python process with NUMBA_CACHE_DIR pointing at its own folder:
  cold  an empty folder: warm_up() compiles every kernel (and writes the cache)
  warm  the folder the cold case filled: warm_up() only loads
and, in each, the first job is timed with and without warm_up() before it, then a second job as
the steady-state reference. A job is splice_motions on a real pair (bench/pairs.py, CMU 13_26
wave, 24 s of body at 60 fps, hand at 120 fps), built before any timing. The script also checks
that every numba kernel in handsplice is cache=True, and that a job after warm_up() compiles
nothing new (no new signatures on any kernel).

Then the service as a fresh clone's `make run` starts it: `handsplice serve --workers 1` on a free
port with an empty NUMBA_CACHE_DIR and data folder, timed to its first /readyz 200 (the worker
registers only after warm_up()), and one job through the HTTP API (bench/load.py's pair), timed
from its POST until it succeeded; then again on the cache the first start filled.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def kernels():
    """Every numba dispatcher defined in handsplice modules."""
    import importlib
    import pkgutil

    from numba.core.registry import CPUDispatcher

    import handsplice
    found = {}
    for info in pkgutil.walk_packages(handsplice.__path__, "handsplice."):
        mod = importlib.import_module(info.name)
        for name, obj in vars(mod).items():
            if isinstance(obj, CPUDispatcher) and obj.__module__ == mod.__name__:
                found[f"{mod.__name__}.{name}"] = obj
    return found


def child(warm: bool) -> None:
    t0 = time.perf_counter()
    import numpy as np  # noqa: F401
    sys.path.insert(0, str(ROOT / "bench"))
    sys.path.insert(0, str(ROOT))
    from pairs import make_pair

    from handsplice.align.dtw import warm_up
    from handsplice.pipeline import splice_motions
    imported = time.perf_counter() - t0
    pair = make_pair("cmu_13_26_wave", seed=1)
    out = {"import_s": imported}
    if warm:
        t = time.perf_counter()
        warm_up()
        out["warm_up_s"] = time.perf_counter() - t
    ks = kernels()
    before = {name: len(k.signatures) for name, k in ks.items()}
    for label in ("first_job_s", "second_job_s"):
        t = time.perf_counter()
        splice_motions(pair.body, pair.hand, options={"endpoints": "open"})
        out[label] = time.perf_counter() - t
        if label == "first_job_s":
            out["compiled_during_first_job"] = sorted(n for n, k in ks.items() if len(k.signatures) > before[n])
    out["not_cached"] = sorted(n for n, k in ks.items() if type(k._cache).__name__ == "NullCache")
    out["kernels"] = len(ks)
    print(json.dumps(out))


def spawn(cache_dir: str, warm: bool) -> dict:
    env = {"NUMBA_CACHE_DIR": cache_dir, "PATH": "/usr/bin:/bin"}
    p = subprocess.run([sys.executable, __file__, "--child", "warm" if warm else "cold"], env=env,
                       capture_output=True, text=True, timeout=600, check=False)
    if p.returncode != 0:
        raise SystemExit(p.stderr)
    return json.loads(p.stdout.strip().splitlines()[-1])


def serve_case(cache_dir: str) -> dict:
    """`handsplice serve --workers 1` on `cache_dir`: seconds to the first ready worker, then one job."""
    import httpx

    sys.path.insert(0, str(ROOT / "bench"))
    from load import BODY, HAND, free_port

    port = free_port()
    with tempfile.TemporaryDirectory() as data:
        env = {k: v for k, v in os.environ.items() if not k.startswith("HANDSPLICE_") and k != "REDIS_URL"}
        env.update(NUMBA_CACHE_DIR=cache_dir, HANDSPLICE_DATA_DIR=data, HANDSPLICE_LOG_LEVEL="warning")
        t0 = time.perf_counter()
        proc = subprocess.Popen([str(Path(sys.executable).parent / "handsplice"), "serve", "--port", str(port),
                                 "--workers", "1"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        client = httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=60)
        try:
            while True:
                if proc.poll() is not None or time.perf_counter() - t0 > 600:
                    raise SystemExit("handsplice serve died or was not ready within 600 s")
                try:
                    if client.get("/readyz", timeout=1).status_code == 200:
                        break
                except httpx.HTTPError:
                    pass
                time.sleep(0.1)
            ready = time.perf_counter() - t0
            t = time.perf_counter()
            job = client.post("/v1/jobs", files={"body": (BODY.name, BODY.read_bytes()),
                                                 "hand": (HAND.name, HAND.read_bytes())}).json()
            while job["status"] not in ("succeeded", "failed", "canceled"):
                time.sleep(0.1)
                job = client.get(job["links"]["self"]).json()
            if job["status"] != "succeeded":
                raise SystemExit(f"job {job['status']}: {job.get('error')}")
            return {"ready_s": ready, "job_s": time.perf_counter() - t}
        finally:
            client.close()
            proc.terminate()
            proc.wait(60)


def main() -> None:
    if len(sys.argv) > 2 and sys.argv[1] == "--child":
        child(sys.argv[2] == "warm")
        return
    rows = []
    with tempfile.TemporaryDirectory() as a, tempfile.TemporaryDirectory() as b:
        rows.append(("empty cache, warm_up first", spawn(a, True)))
        rows.append(("warm cache, warm_up first", spawn(a, True)))
        rows.append(("empty cache, no warm_up", spawn(b, False)))
        rows.append(("warm cache, no warm_up", spawn(b, False)))
    print(f"{'case':<28} {'import s':>8} {'warm_up s':>9} {'1st job s':>9} {'2nd job s':>9}  compiled in 1st job")
    for label, r in rows:
        print(f"{label:<28} {r['import_s']:8.2f} {r.get('warm_up_s', float('nan')):9.2f} {r['first_job_s']:9.2f} "
              f"{r['second_job_s']:9.2f}  {len(r['compiled_during_first_job'])} kernels")
    r = rows[0][1]
    print(f"\n{r['kernels']} numba kernels in handsplice; not cache=True: {r['not_cached'] or 'none'}")
    for label, r in rows[:2]:
        if r["compiled_during_first_job"]:
            print(f"  {label}: the first job still compiled {r['compiled_during_first_job']}")
    cold, warm = rows[0][1]["warm_up_s"], rows[1][1]["warm_up_s"]
    print(f"warm_up: compile {cold:.2f} s, load from cache {warm:.2f} s (x{cold / warm:.1f}); first job after "
          f"warm_up vs steady state: {rows[1][1]['first_job_s'] / rows[1][1]['second_job_s']:.2f}x")
    with tempfile.TemporaryDirectory() as c:
        for label in ("empty cache", "warm cache"):
            r = serve_case(c)
            print(f"handsplice serve --workers 1, {label}: first worker ready {r['ready_s']:.1f} s, "
                  f"first job (POST to succeeded) {r['job_s']:.2f} s")


if __name__ == "__main__":
    main()
