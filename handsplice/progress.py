"""Progress bars for the command line, drawn only on a terminal (tqdm).

A bar appears only after `delay` seconds, so short takes print nothing extra; when the stream is
not a terminal (a pipe, a log file, CI) nothing is ever drawn."""

from __future__ import annotations

import sys
import threading
import time
from typing import TextIO

from tqdm import tqdm


def on_terminal(stream: TextIO | None = None) -> bool:
    stream = stream or sys.stderr
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False


class StageBar:
    """The pipeline's progress callback `(stage, fraction)` as a bar: `splice align:  45%|####  | 00:03`.
    Redrawn every `tick` s (a stage can run for minutes between two calls), from `delay` s on."""

    def __init__(self, what: str = "splice", stream: TextIO | None = None, delay: float = 0.5, tick: float = 0.5):
        stream = stream or sys.stderr
        self.what = what
        self.bar = tqdm(total=100, file=stream, disable=not on_terminal(stream), delay=delay, leave=False,
                        bar_format="{desc}: {percentage:3.0f}%|{bar:30}| {elapsed}", dynamic_ncols=True)
        self._stop = threading.Event()
        self._ticker = None
        if not self.bar.disable:
            self._ticker = threading.Thread(target=self._tick, args=(time.monotonic() + delay, tick), daemon=True)
            self._ticker.start()

    def _tick(self, start: float, every: float) -> None:
        while not self._stop.wait(every):
            if time.monotonic() >= start:
                self.bar.refresh()

    def __call__(self, stage: str, fraction: float) -> None:
        value = round(100 * min(max(float(fraction), 0.0), 1.0), 1)
        self.bar.set_description_str(f"{self.what} {stage}", refresh=False)
        self.bar.update(max(value - self.bar.n, 0))

    def close(self) -> None:
        self._stop.set()
        if self._ticker is not None:
            self._ticker.join()
        self.bar.close()

    def __enter__(self) -> "StageBar":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def counter_bar(total: int, what: str, stream: TextIO | None = None) -> tqdm:
    """A bar over `total` items (e.g. the takes of a batch), with a free-text postfix."""
    stream = stream or sys.stderr
    return tqdm(total=total, file=stream, disable=not on_terminal(stream), desc=what, unit="take",
                bar_format="{desc}: {n_fmt}/{total_fmt}|{bar:30}| {elapsed} {postfix}", dynamic_ncols=True)
