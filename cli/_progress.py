"""The stderr display of a library call's phases (:mod:`uasim.progress`): what the command is doing.

Pass a :class:`PhaseReporter` as the call's ``phase`` callback. On a terminal the phase under way is
one animated line (a spinner, or a bar for a phase with a total, and the seconds it has taken); when it
ends, the line becomes ``uasim: <phase>: <seconds> s``. Elsewhere (a pipe, a log file) only those
finished lines are printed, one per phase. While numba compiles kernels (a cold cache: the first run)
the line says so, and the time goes to a line ``compiling kernels (first run only)`` printed before the
line of the phase it interrupted.

A phase that fails prints nothing: library calls check their inputs before the first phase, and an
error inside a phase clears its line, so a bad input still ends as exactly one line on stderr.
"""

from __future__ import annotations

import shutil
import sys
import threading
import time
from typing import TextIO

from uasim.progress import no_phase

COMPILING = "compiling kernels (first run only)"
_SPINNER = "|/-\\"
_BAR_WIDTH = 24


class _Phase:
    def __init__(self, name: str, total: float | None, now: float) -> None:
        self.name, self.total = name, total
        self.done = 0.0
        self.start = now
        self.compile_s = 0.0  # time of the numba compiles inside this phase
        self.compile_since: float | None = None
        self.ended = False

    def advance(self, done: float) -> None:
        if not self.ended:
            self.done = float(done)

    def elapsed_s(self, now: float) -> float:
        """Seconds the phase has taken, its compiles excepted."""
        compiling = 0.0 if self.compile_since is None else now - self.compile_since
        return now - self.start - self.compile_s - compiling


class PhaseReporter:
    """Context manager and ``phase`` callback: ``reporter(name, total=None) -> advance(done)``.

    ``stream``: where to write [default: ``sys.stderr``]; ``live``: animate the phase under way
    [default: whether ``stream`` is a terminal]; ``interval_s``: seconds between redraws;
    ``enabled=False`` shows nothing (``--quiet``).
    """

    def __init__(self, stream: TextIO | None = None, *, live: bool | None = None, interval_s: float = 0.1,
                 enabled: bool = True) -> None:
        self.enabled = bool(enabled)
        self.stream = sys.stderr if stream is None else stream
        if live is None:
            isatty = getattr(self.stream, "isatty", None)
            live = bool(isatty and isatty())
        self.live = live
        self.interval_s = float(interval_s)
        self._lock = threading.RLock()
        self._phase: _Phase | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._unwatch = None
        self._tick = 0

    # -- the phase callback -----------------------------------------------------------------------
    def __call__(self, name: str, total: float | None = None):
        if not self.enabled:
            return no_phase(name, total)
        with self._lock:
            now = time.perf_counter()
            current = self._phase
            if current is not None and current.name == name:  # the phase under way goes on
                current.total, current.done = total, 0.0
                return current.advance
            self._end_phase(now)
            self._phase = _Phase(name, total, now)
            self._watch_compiles()
            if self.live and self._thread is None:
                self._thread = threading.Thread(target=self._animate, name="uasim-progress", daemon=True)
                self._thread.start()
            return self._phase.advance

    def __enter__(self) -> PhaseReporter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        with self._lock:
            if self._unwatch is not None:
                self._unwatch()
                self._unwatch = None
            if exc_type is None:
                self._end_phase(time.perf_counter())
            else:  # the error says what went wrong: no line for the failed phase
                self._clear()
                self._phase = None
            self.stream.flush()

    # -- numba's compiles ---------------------------------------------------------------------------
    def _watch_compiles(self) -> None:
        """Follow numba's compiles once the call has loaded numba (never load it here: ``uasim forest``
        does without it)."""
        if self._unwatch is None and "uasim._numba" in sys.modules:
            self._unwatch = sys.modules["uasim._numba"].watch_compiles(self._compile_started, self._compile_ended)

    def _compile_started(self) -> None:
        with self._lock:
            if self._phase is not None and self._phase.compile_since is None:
                self._phase.compile_since = time.perf_counter()

    def _compile_ended(self) -> None:
        with self._lock:
            p = self._phase
            if p is not None and p.compile_since is not None:
                p.compile_s += time.perf_counter() - p.compile_since
                p.compile_since = None

    # -- drawing ------------------------------------------------------------------------------------
    def _end_phase(self, now: float) -> None:
        p = self._phase
        if p is None:
            return
        self._compile_ended()
        p.ended = True
        self._clear()
        if p.compile_s > 0.0:
            self._line(f"{COMPILING}: {p.compile_s:.1f} s")
        self._line(f"{p.name}: {p.elapsed_s(now):.1f} s")
        self._phase = None

    def _line(self, text: str) -> None:
        self.stream.write(f"uasim: {text}\n")
        self.stream.flush()

    def _clear(self) -> None:
        if self.live:
            self.stream.write("\r\033[K")

    def _animate(self) -> None:
        while not self._stop.wait(self.interval_s):
            with self._lock:
                if self._phase is not None:
                    self.stream.write("\r" + self._status(time.perf_counter()) + "\033[K")
                    self.stream.flush()

    def _status(self, now: float) -> str:
        """The live line of the phase under way, cut to the terminal's width."""
        p = self._phase
        self._tick += 1
        spin = _SPINNER[self._tick % len(_SPINNER)]
        if p.compile_since is not None:
            text = f"{spin} {p.name}: {COMPILING} {p.compile_s + now - p.compile_since:.0f} s"
        elif p.total:
            frac = min(max(p.done / p.total, 0.0), 1.0)
            filled = int(round(frac * _BAR_WIDTH))
            count = "" if p.total == 1.0 else f" {p.done:.0f}/{p.total:.0f}"
            text = (f"{spin} {p.name} [{'#' * filled}{'-' * (_BAR_WIDTH - filled)}] {frac:4.0%}{count}"
                    f"  {p.elapsed_s(now):.1f} s")
        else:
            text = f"{spin} {p.name}  {p.elapsed_s(now):.1f} s"
        width = shutil.get_terminal_size((80, 24)).columns
        return text[: max(width - 1, 10)]
