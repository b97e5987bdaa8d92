"""Progress of an evaluation on stderr: a live bar with an ETA on a terminal, plain lines otherwise.

Both show the episodes done (of all, including those a resumed run found in the store), running
and failed. The ETA is the mean wall time per episode finished in this run times the episodes
left, divided by the episodes that run at once.
"""

from __future__ import annotations

import sys
import time

__all__ = ["Progress", "format_duration"]


def format_duration(s: float) -> str:
    s = int(round(max(0.0, s)))
    h, rem = divmod(s, 3600)
    m, sec = divmod(rem, 60)
    return f"{h}h{m:02d}m" if h else f"{m}m{sec:02d}s" if m else f"{sec}s"


class Progress:
    """``total`` episodes of which ``done`` are already stored; ``live``: redraw one line
    (default: when ``stream`` is a terminal)."""

    def __init__(self, total: int, done: int = 0, stream=None, live: bool | None = None, width: int = 30):
        self.stream = sys.stderr if stream is None else stream
        self.live = bool(getattr(self.stream, "isatty", lambda: False)()) if live is None else live
        self.total, self.done, self.failed, self.running = total, done, 0, 0
        self.start_done = done
        self.width = width
        self.t0 = time.perf_counter()

    def eta(self) -> float | None:
        new = self.done - self.start_done
        if new <= 0:
            return None
        per = (time.perf_counter() - self.t0) / new
        return per * (self.total - self.done)

    def status(self) -> str:
        eta = self.eta()
        return (
            f"{self.done}/{self.total} done, {self.running} running, {self.failed} failed, "
            f"elapsed {format_duration(time.perf_counter() - self.t0)}, "
            f"ETA {'-' if eta is None else format_duration(eta)}"
        )

    def _draw(self) -> None:
        k = 0 if self.total == 0 else int(self.width * self.done / self.total)
        bar = "#" * k + "." * (self.width - k)
        self.stream.write(f"\r[{bar}] {self.status()}\x1b[K")
        self.stream.flush()

    def started(self, what: str = "") -> None:
        self.running += 1
        if self.live:
            self._draw()

    def finished(self, what: str, outcome: str, failed: bool = False) -> None:
        self.running = max(0, self.running - 1)
        self.done += 1
        self.failed += bool(failed)
        if self.live:
            if failed:  # a failure keeps its line above the bar
                self.stream.write(f"\r\x1b[K  failed: {what}: {outcome}\n")
            self._draw()
        else:
            self.stream.write(f"  [{self.done}/{self.total}] {what}: {outcome}; {self.status()}\n")
            self.stream.flush()

    def close(self) -> None:
        if self.live:
            self.stream.write("\n")
            self.stream.flush()
