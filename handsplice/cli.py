"""`handsplice splice | serve | worker | submit | batch | keys` (submit and batch: handsplice/cli_remote.py).

Exit status: 0 on success, 2 for bad input (one line on stderr saying where and why), 1 otherwise."""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

from handsplice.errors import HandspliceError, OptionsError

EXIT_OK, EXIT_FAILURE, EXIT_BAD_INPUT = 0, 1, 2


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse's own exit status is 2 as well; keep the message to one line
        self.print_usage(sys.stderr)
        print(f"handsplice: error: {message}", file=sys.stderr)
        raise SystemExit(EXIT_BAD_INPUT)


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="handsplice", description="Splice separately captured finger motion onto body motion.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    splice = sub.add_parser("splice", help="align HAND to BODY and write BODY with HAND's fingers")
    splice.add_argument("body", type=Path, help="body clip (BVH, binary FBX or USD; told apart by content)")
    splice.add_argument("hand", type=Path, help="hand clip (BVH, binary FBX or USD)")
    splice.add_argument("-o", "--output", type=Path, required=True,
                        help="spliced clip to write; its extension picks the format (.bvh .fbx .usd .usdc .usda .usdz)")
    splice.add_argument("--body-take", help="the body file's take: exact name or a unique suffix (files with several)")
    splice.add_argument("--hand-take", help="the hand file's take, as --body-take")
    splice.add_argument("--body-armature", help="the body FBX's armature, when it has several the take does not "
                                                "tell apart: exact name or a unique suffix")
    splice.add_argument("--hand-armature", help="the hand FBX's armature, as --body-armature")
    splice.add_argument("--timecode", choices=["ignore", "prior", "trust"], default="prior",
                        help="timecodes (per-frame on the root, else the take's start), where both files carry "
                             "one (default: prior)")
    splice.add_argument("--timecode-window", type=float, default=2.0, metavar="SECONDS",
                        help="--timecode prior: search pass 1 within this many seconds of the timecode line (default 2)")
    splice.add_argument("--constraints", type=Path, help="constraints JSON (api_schema/constraints.schema.json)")
    splice.add_argument("--alignment", type=Path, help="write the alignment JSON here")
    splice.add_argument("--side", choices=["left", "right", "both"], default="both")
    splice.add_argument("--wrist", choices=["body", "hand", "blend"], default="body")
    splice.add_argument("--map", type=Path, help="joint map JSON (the `joint_map` option)")
    splice.add_argument("--endpoints", choices=["fixed", "open"], default="fixed")
    splice.add_argument("--per-side", action="store_true", help="align each hand on its own")
    splice.add_argument("--report", type=Path, help="write the report plots (PNG) into this folder")

    serve = sub.add_parser("serve", help="run the HTTP API with workers (embedded Redis unless REDIS_URL is set)")
    serve.add_argument("--host", default="127.0.0.1")
    serve.add_argument("--port", type=int, default=8000)
    serve.add_argument("--workers", type=int, default=2)

    worker = sub.add_parser("worker", help="run queue workers only (REDIS_URL must point at the service's Redis)")
    worker.add_argument("-n", "--workers", type=int, default=1)
    worker.add_argument("--burst", action="store_true", help="exit when the queue is empty")
    worker.add_argument("--webhooks", action="store_true", help="deliver webhooks (their own queue) instead of splicing")

    from handsplice import cli_remote

    cli_remote.add_parsers(sub)

    from service import keys  # `handsplice keys ...`

    keys.add_cli(sub)
    return parser


def _read_json(path: Path | None, what: str):
    if path is None:
        return None
    try:
        return json.loads(path.read_text())
    except OSError as e:
        raise OptionsError(f"cannot read {what} file: {e.strerror}", where=str(path)) from None
    except json.JSONDecodeError as e:
        raise OptionsError(f"{what} file is not JSON: {e.msg} at line {e.lineno} column {e.colno}",
                           where=str(path)) from None


def _splice(args) -> int:
    from handsplice.motion.formats import format_for_path, write_motion
    from handsplice.pipeline import splice_files
    from handsplice.progress import StageBar

    for path in (args.body, args.hand):
        if not path.is_file():
            raise OptionsError("no such file", where=str(path))
    out_format = format_for_path(args.output)
    options = {"side": args.side, "wrist": args.wrist, "endpoints": args.endpoints, "per_side_warp": args.per_side,
               "timecode": args.timecode, "timecode_window_s": args.timecode_window, "output_format": out_format}
    options.update({k: v for k, v in (("body_take", args.body_take), ("hand_take", args.hand_take),
                                      ("body_armature", args.body_armature), ("hand_armature", args.hand_armature)) if v})
    joint_map = _read_json(args.map, "joint map")
    if joint_map is not None:
        options["joint_map"] = joint_map
    constraints = _read_json(args.constraints, "constraints")
    with StageBar("splice") as bar:  # drawn only on a terminal, and only for takes that take a while
        result = splice_files(args.body, args.hand, constraints, options, progress=bar)
    write_motion(result.motion, args.output, out_format, start_s=result.start_s.get("body"),
                 timecode=result.frame_timecode)
    if args.alignment:
        args.alignment.write_text(json.dumps(result.alignment, indent=1))
    if args.report:
        from handsplice.report import render_report

        args.report.mkdir(parents=True, exist_ok=True)
        for name, png in render_report(result).items():
            (args.report / name).write_bytes(png)
    return EXIT_OK


def _one_line_warning(message, category, filename, lineno, line=None) -> str:
    return f"handsplice: warning: {message}\n"


def main(argv: list[str] | None = None) -> int:
    warnings.formatwarning = _one_line_warning
    args = _parser().parse_args(argv)
    try:
        if args.command == "splice":
            return _splice(args)
        if args.command in ("submit", "batch"):
            from handsplice import cli_remote

            return cli_remote.run(args)
        if args.command == "keys":
            from service import keys

            return keys.run_cli(args, sys.stdout, sys.stderr)
        if args.command == "serve":
            from service.runner import serve

            return serve(args.host, args.port, args.workers)
        from worker.main import run

        return run(n=args.workers, burst=args.burst, webhooks=args.webhooks)
    except HandspliceError as e:
        print(f"handsplice: {e}".replace("\n", " "), file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        return EXIT_FAILURE
    except Exception as e:  # a bug or an environment problem, not the caller's input
        print(f"handsplice: internal error: {type(e).__name__}: {e}".replace("\n", " "), file=sys.stderr)
        return EXIT_FAILURE


if __name__ == "__main__":
    sys.exit(main())
