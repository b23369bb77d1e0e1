"""Progress of a sweep on stderr: done, failed, running, rate and ETA. On a terminal a live bar
(``rich.progress``); otherwise (a log, CI, a pipe) one line per finished sample."""

from __future__ import annotations

import sys
import time


class SweepProgress:
    def __init__(self, total: int, done: int, slots: int, quiet: bool = False, stream=None):
        """``total`` samples, ``done`` of them already in the table; ``slots`` run at once."""
        from rich.console import Console

        self.total, self.done, self.slots = total, done, slots
        self.failed = 0
        self.new = 0
        self.t0 = time.monotonic()
        self.quiet = quiet
        self.stream = stream or sys.stderr
        self.console = Console(file=self.stream, stderr=self.stream is sys.stderr)
        self.live = None
        if not quiet and self.console.is_terminal:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

            self.live = Progress(
                TextColumn("sweep"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[failed]} failed · {task.fields[running]} running · {task.fields[rate]}"),
                TimeElapsedColumn(),
                TextColumn("ETA"),
                TimeRemainingColumn(),
                console=self.console,
                transient=False,
            )
            self.task = self.live.add_task("sweep", total=total, completed=done, failed=0, running=self.running, rate="-")
            self.live.start()

    @property
    def running(self) -> int:
        return min(self.slots, self.total - self.done)

    def rate(self) -> float | None:
        """Samples per minute finished in this session."""
        elapsed = time.monotonic() - self.t0
        return self.new / elapsed * 60.0 if self.new and elapsed > 0 else None

    def eta_s(self) -> float | None:
        r = self.rate()
        return None if not r else (self.total - self.done) / r * 60.0

    def finished(self, row: dict) -> None:
        self.done += 1
        self.new += 1
        if not row.get("success"):
            self.failed += 1
        rate = self.rate()
        shown = f"{rate:.1f}/min" if rate else "-"
        if self.live is not None:
            self.live.update(self.task, completed=self.done, failed=self.failed, running=self.running, rate=shown)
        elif not self.quiet:
            eta = self.eta_s()
            eta_txt = "-" if eta is None else time.strftime("%H:%M:%S", time.gmtime(eta))
            reason = f": {row['reason']}" if row.get("reason") and not row.get("success") else ""
            self.stream.write(
                f"[{self.done}/{self.total}] {row['sample_id']} {row.get('status')} in {row.get('wall_s', 0):.1f} s{reason[:160]}"
                f" | {self.failed} failed, {self.running} running, {shown}, ETA {eta_txt}\n"
            )
            self.stream.flush()

    def close(self) -> None:
        if self.live is not None:
            self.live.stop()
            self.live = None
