"""Progress of long work on stderr, the one printer the commands share (``voxeltrack run``, the demo)."""

from __future__ import annotations

import sys
import time
from typing import Any


class ProgressPrinter:
    """A ``pipeline.Progress`` callback ``(stage, done, total)``: a tqdm bar when stderr is a terminal, plain
    lines every 10% (and at the end) with the rate otherwise, so logs stay short. Close it when the work ends
    (or use it as a context manager)."""

    def __init__(self, desc: str) -> None:
        self.desc = desc
        self.bar: Any = None
        self.last = -1
        self.start = time.monotonic()

    def __call__(self, stage: str, done: int, total: int) -> None:
        if sys.stderr.isatty():
            from tqdm import tqdm

            if self.bar is None:
                self.bar = tqdm(total=total, desc=self.desc, unit="frame")
            self.bar.update(done - self.bar.n)
        else:
            pct = int(100 * done / max(total, 1))
            if pct // 10 != self.last // 10 or done == total:
                rate = done / max(time.monotonic() - self.start, 1e-9)
                print(f"{self.desc}: {stage} {done}/{total} ({rate:.1f}/s)", file=sys.stderr, flush=True)
                self.last = pct

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()

    def __enter__(self) -> ProgressPrinter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
