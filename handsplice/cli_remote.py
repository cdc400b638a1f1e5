"""`handsplice submit` and `handsplice batch`: the command line of the service's client.

Exit status as the local commands: 0 on success, 2 when the input is refused (by us, or by the
service: one line on stderr with its code and message), 1 otherwise (the service unreachable or
failing, a job that failed for another reason, a timeout)."""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from handsplice.errors import OptionsError

EXIT_OK, EXIT_FAILURE, EXIT_BAD_INPUT = 0, 1, 2
COMMANDS = ("submit", "batch")

# Job error codes that are not about the input: the service or its machine failed.
NOT_INPUT_ERRORS = {"timeout", "internal_error", "worker_lost", "worker_crashed", "storage_error"}


def add_parsers(sub) -> None:
    def common(p):
        p.add_argument("--url", default=os.environ.get("HANDSPLICE_URL"),
                       help="the service, e.g. http://host:8000 (default: $HANDSPLICE_URL)")
        p.add_argument("--api-key", default=os.environ.get("HANDSPLICE_API_KEY"),
                       help="API key, sent as a bearer token (default: $HANDSPLICE_API_KEY)")

    submit = sub.add_parser("submit", help="submit BODY and HAND to a handsplice service")
    submit.add_argument("body", type=Path, help="body clip")
    submit.add_argument("hand", type=Path, help="hand clip")
    common(submit)
    submit.add_argument("--constraints", type=Path, help="constraints JSON file")
    submit.add_argument("--options", help="options as JSON, e.g. '{\"side\": \"right\"}' (or a JSON file)")
    submit.add_argument("--metadata", help="metadata as a JSON object (or a JSON file)")
    submit.add_argument("--notify", help='webhook as JSON, e.g. \'{"url": "https://ci.example/hook"}\'')
    submit.add_argument("--idempotency-key", help="a repeat with the same key returns the first job")
    submit.add_argument("--wait", action="store_true", help="wait for the job to end (implied by -o/--alignment)")
    submit.add_argument("--timeout", type=float, help="with --wait: give up after this many seconds (exit 1)")
    submit.add_argument("-o", "--output", type=Path, help="write the spliced result here (waits)")
    submit.add_argument("--alignment", type=Path, help="write the alignment JSON here (waits)")

    batch = sub.add_parser("batch", help="submit every take of a CSV manifest, download results, write a summary")
    batch.add_argument("manifest", type=Path, help="CSV with columns body,hand and optionally "
                       "take,constraints,options,metadata (paths relative to the manifest)")
    common(batch)
    batch.add_argument("-o", "--output", type=Path, required=True, help="folder for results and summary.csv")
    batch.add_argument("--poll", type=float, default=1.0, help="seconds between status checks")


def run(args) -> int:
    if not args.url:
        raise OptionsError("no service given: pass --url http://host:8000 or set HANDSPLICE_URL", where="--url")
    from handsplice.client import ApiError, InputRejected

    try:
        return _submit(args) if args.command == "submit" else _batch(args)
    except InputRejected as e:
        _say(f"{e.code}: {e.message}")
        return EXIT_BAD_INPUT
    except ApiError as e:
        _say(f"{e.code}: {e.message} (HTTP {e.status})")
        return EXIT_FAILURE
    except _http_errors() as e:
        _say(f"cannot reach the service at {args.url}: {type(e).__name__}: {e}")
        return EXIT_FAILURE


def _http_errors():
    import httpx

    return (httpx.TransportError,)


def _say(line: str) -> None:
    print(f"handsplice: {line}".replace("\n", " "), file=sys.stderr)


def _json_value(text: str | None, what: str, base: Path | None = None) -> Any:
    """Inline JSON, or the path of a JSON file (relative to `base`)."""
    if text is None or not text.strip():
        return None
    text = text.strip()
    if text[0] not in "{[":
        path = Path(text) if base is None or Path(text).is_absolute() else base / text
        try:
            text = path.read_text()
        except OSError as e:
            raise OptionsError(f"{what}: neither JSON nor a readable file: {e.strerror}", where=str(path)) from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise OptionsError(f"{what}: not JSON: {e.msg} at line {e.lineno} column {e.colno}") from None


# ------------------------------------------------------------------ submit

def _submit(args) -> int:
    from handsplice.client import Client

    for path in (args.body, args.hand):
        if not path.is_file():
            raise OptionsError("no such file", where=str(path))
    constraints = _json_value(str(args.constraints), "--constraints") if args.constraints else None
    options = _json_value(args.options, "--options")
    metadata = _json_value(args.metadata, "--metadata")
    notify = _json_value(args.notify, "--notify")
    wait = args.wait or args.output is not None or args.alignment is not None
    with Client(args.url, api_key=args.api_key) as hs:
        job = hs.submit(args.body, args.hand, constraints=constraints, options=options, metadata=metadata,
                        notify=notify, idempotency_key=args.idempotency_key)
        if wait:
            job = _wait(hs, job.id, args.timeout)
            if job is None:
                return EXIT_FAILURE
            if job.status == "succeeded":
                if args.output:
                    hs.download_result(job.id, args.output)
                if args.alignment:
                    hs.download_alignment(job.id, args.alignment)
        print(job.model_dump_json())
    if job.status == "failed":
        _say(f"job {job.id} failed: {job.error.code}: {job.error.message}" if job.error else f"job {job.id} failed")
        return EXIT_FAILURE if job.error is None or job.error.code in NOT_INPUT_ERRORS else EXIT_BAD_INPUT
    if job.status == "canceled":
        _say(f"job {job.id} was canceled")
        return EXIT_FAILURE
    return EXIT_OK


def _wait(hs, job_id: str, timeout: float | None):
    """The finished job, with the job's stage and progress as a bar on a terminal; None on timeout."""
    from handsplice.client import WaitTimeout
    from handsplice.progress import StageBar

    with StageBar("job") as bar:
        def show(job):
            if job.status == "running" and job.progress is not None:
                bar(job.stage or "running", job.progress)

        try:
            return hs.wait(job_id, timeout=timeout, on_poll=show)
        except WaitTimeout as e:
            _say(str(e))
            return None


# ------------------------------------------------------------------ batch

SUMMARY_FIELDS = ["take", "status", "job_id", "pass1_cost", "pass2_cost", "low_confidence", "error_code",
                  "error_message", "result", "alignment"]
STATE_FILE = ".handsplice-batch.json"


@dataclass
class Take:
    name: str
    line: int
    body: Path
    hand: Path
    constraints: Any = None
    options: Any = None
    metadata: Any = None
    key: str = ""
    state: dict[str, Any] = field(default_factory=dict)  # job_id, status, costs, ... (what the summary shows)


def _file_digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(1 << 20):
            h.update(chunk)
    return h.hexdigest()


def idempotency_key(body: Path, hand: Path, constraints: Any, options: Any, metadata: Any) -> str:
    """Derived from what the row means: both files' bytes and the JSON parts, canonicalised, so
    the same row always maps to the same job and an edited file or option to a new one."""
    canon = json.dumps([_file_digest(body), _file_digest(hand), constraints, options, metadata],
                       sort_keys=True, separators=(",", ":"))
    return "handsplice-batch-" + hashlib.sha256(canon.encode()).hexdigest()[:40]


def read_manifest(path: Path) -> list[Take]:
    """The manifest's rows, checked here (files exist, JSON parses): one bad row stops the batch
    before anything is sent, naming the line."""
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as e:
        raise OptionsError(f"cannot read the manifest: {e.strerror}", where=str(path)) from None
    reader = csv.DictReader(text.splitlines())
    columns = [c.strip() for c in reader.fieldnames or []]
    missing = [c for c in ("body", "hand") if c not in columns]
    if missing:
        raise OptionsError(f"the header must have columns body,hand (and optionally take,constraints,options,"
                           f"metadata); missing {', '.join(missing)}", where=f"{path} line 1")
    base, takes, names = path.parent, [], {}
    for i, row in enumerate(reader, start=2):
        row = {(k or "").strip(): (v or "").strip() for k, v in row.items()}
        if not any(row.values()):
            continue
        where = f"{path} line {i}"
        files = {}
        for part in ("body", "hand"):
            if not row.get(part):
                raise OptionsError(f"{part}: empty", where=where)
            p = Path(row[part])
            files[part] = p if p.is_absolute() else base / p
            if not files[part].is_file():
                raise OptionsError(f"{part}: no such file {files[part]}", where=where)
        try:
            parts = {k: _json_value(row.get(k), k, base) for k in ("constraints", "options", "metadata")}
        except OptionsError as e:
            raise OptionsError(str(e), where=where) from None
        name = row.get("take") or files["body"].stem
        names[name] = names.get(name, 0) + 1
        if names[name] > 1:
            name = f"{name}_{names[name]}"
        take = Take(name, i, files["body"], files["hand"], **parts)
        take.key = idempotency_key(take.body, take.hand, take.constraints, take.options, take.metadata)
        takes.append(take)
    if not takes:
        raise OptionsError("no takes in the manifest", where=str(path))
    return takes


class _Batch:
    """Submits every take, polls them, downloads each result as it finishes, keeps a state file in
    the output folder so a rerun skips finished takes and picks up the running ones."""

    def __init__(self, hs, takes: list[Take], out: Path, poll_s: float):
        from handsplice.progress import counter_bar

        self.hs, self.takes, self.out, self.poll_s = hs, takes, out, poll_s
        self.state_path = out / STATE_FILE
        self.bar = counter_bar(len(takes), "batch")
        saved = self._load_state()
        for t in takes:
            old = saved.get(t.name)
            if old and old.get("key") == t.key:
                t.state = old

    def _load_state(self) -> dict[str, Any]:
        try:
            return json.loads(self.state_path.read_text()).get("takes", {})
        except (OSError, ValueError, AttributeError):
            return {}

    def _save_state(self) -> None:
        tmp = self.state_path.with_suffix(".tmp")
        tmp.write_text(json.dumps({"takes": {t.name: {**t.state, "key": t.key} for t in self.takes}}, indent=1))
        os.replace(tmp, self.state_path)

    def _paths(self, t: Take) -> tuple[Path, Path]:
        return self.out / f"{t.name}.bvh", self.out / f"{t.name}_alignment.json"

    def _done(self, t: Take) -> bool:
        result, alignment = self._paths(t)
        return t.state.get("status") == "succeeded" and result.is_file() and alignment.is_file()

    def _finished(self, t: Take, line: str) -> None:
        self.bar.update(1)
        self.bar.write(f"{t.name}: {line}", file=sys.stderr)
        self._save_state()

    def _submit(self, t: Take) -> None:
        from handsplice.client import InputRejected, NotFound

        old_id = t.state.get("job_id")
        if old_id and t.state.get("status") in ("failed", "canceled", "rejected"):
            try:  # a finished job frees its idempotency key once deleted: the retry is a new job
                self.hs.cancel(old_id)
            except NotFound:
                pass
        elif old_id:
            try:
                job = self.hs.get(old_id)
                t.state.update(job_id=job.id, status=job.status)
                return
            except NotFound:
                pass  # past retention or deleted: submit again
        try:
            job = self.hs.submit(t.body, t.hand, constraints=t.constraints, options=t.options,
                                 metadata=t.metadata, idempotency_key=t.key)
        except InputRejected as e:
            t.state = {"status": "rejected", "error_code": e.code, "error_message": e.message}
            self._finished(t, f"refused: {e.code}: {e.message}")
            return
        t.state = {"job_id": job.id, "status": job.status}
        self._save_state()

    def _collect(self, t: Take) -> None:
        """Poll one active take; on its end, download what it made."""
        job = self.hs.get(t.state["job_id"])
        t.state["status"] = job.status
        if job.status not in ("succeeded", "failed", "canceled"):
            return
        if job.status == "succeeded":
            result, alignment = self._paths(t)
            self.hs.download_result(job.id, result)
            self.hs.download_alignment(job.id, alignment)
            costs = (self.hs.report(job.id).get("costs") or {}).get("pass_costs") or {}
            low = json.loads(alignment.read_text()).get("low_confidence") or []
            t.state.update(pass1_cost=costs.get("pass1"), pass2_cost=costs.get("pass2"),
                           low_confidence=" ".join(f"{a}-{b}" for a, b in low),
                           result=result.name, alignment=alignment.name)
            self._finished(t, f"succeeded (job {job.id})")
        else:
            err = job.error
            t.state.update(error_code=err.code if err else None, error_message=err.message if err else None)
            self._finished(t, f"{job.status} (job {job.id})" + (f": {err.code}: {err.message}" if err else ""))

    def _show(self) -> None:
        counts: dict[str, int] = {}
        for t in self.takes:
            s = t.state.get("status", "waiting")
            counts[s] = counts.get(s, 0) + 1
        self.bar.set_postfix_str(", ".join(f"{n} {s}" for s, n in sorted(counts.items())), refresh=True)

    def run(self) -> list[Take]:
        pending = [t for t in self.takes if not self._done(t)]
        skipped = len(self.takes) - len(pending)
        if skipped:
            self.bar.update(skipped)
            self.bar.write(f"{skipped} take(s) already done in {self.out}, skipped", file=sys.stderr)
        active: list[Take] = []
        last_poll = 0.0
        while pending or active:
            if pending:  # one upload at a time, polling in between, so early results come down early
                t = pending.pop(0)
                self._submit(t)
                if t.state.get("job_id") and t.state.get("status") != "rejected":
                    active.append(t)
            elif time.monotonic() - last_poll < self.poll_s:
                time.sleep(max(self.poll_s - (time.monotonic() - last_poll), 0.0))
            if time.monotonic() - last_poll >= self.poll_s or not pending:
                last_poll = time.monotonic()
                for t in list(active):
                    self._collect(t)
                    if t.state["status"] in ("succeeded", "failed", "canceled"):
                        active.remove(t)
            self._show()
        self.bar.close()
        return self.takes


def write_summary(takes: list[Take], path: Path) -> None:
    tmp = path.with_suffix(".tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=SUMMARY_FIELDS)
        w.writeheader()
        for t in takes:
            row = {k: t.state.get(k) for k in SUMMARY_FIELDS}
            w.writerow({**row, "take": t.name})
    os.replace(tmp, path)


def _batch(args) -> int:
    from handsplice.client import Client

    takes = read_manifest(args.manifest)
    args.output.mkdir(parents=True, exist_ok=True)
    with Client(args.url, api_key=args.api_key) as hs:
        batch = _Batch(hs, takes, args.output, args.poll)
        try:
            batch.run()
        finally:
            batch._save_state()
            write_summary(takes, args.output / "summary.csv")
    ok = sum(t.state.get("status") == "succeeded" for t in takes)
    _say(f"batch: {ok} of {len(takes)} take(s) succeeded; summary in {args.output / 'summary.csv'}")
    return EXIT_OK if ok == len(takes) else EXIT_FAILURE
