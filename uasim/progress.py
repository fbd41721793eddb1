"""What a long library call is doing, told through one optional callback: ``phase``.

A function that takes ``phase`` calls ``phase(name)`` when it starts a step of its work that a user
may wait for ("generating the forest", "flying", "writing outputs"), and ``phase(name, total)`` for a
step that is a loop. The call returns ``advance(done)``: call it with the amount done so far, from 0 to
``total`` (frames, files; ``total = 1.0`` for a fraction). A phase lasts until the next one starts or
the call returns; calling ``phase`` again with the name of the phase under way continues that phase
(a step made of a callee's smaller steps, :func:`renamed`). Phases are reported after the inputs are
checked, so a bad input fails before the first phase.

The display belongs to the caller: the ``uasim`` command draws the phases on stderr
(``uasim.cli._progress.PhaseReporter``); ``phase=None`` reports nothing (:func:`no_phase`).
"""

from __future__ import annotations

from collections.abc import Callable

__all__ = ["Advance", "Phase", "no_phase", "renamed"]

Advance = Callable[[float], None]
Phase = Callable[..., Advance]  # phase(name: str, total: float | None = None) -> Advance


def _ignore(done: float) -> None:
    return None


def no_phase(name: str, total: float | None = None) -> Advance:
    """The ``phase`` callback that reports nothing."""
    return _ignore


def renamed(phase: Phase | None, name: str) -> Phase:
    """``phase`` with every phase reported as ``name``: a caller's one step made of a callee's phases
    (``uasim fly`` shows forestgen's placing, sizing and writing as "generating the forest")."""
    phase = phase or no_phase
    return lambda _name, total=None: phase(name, total)
