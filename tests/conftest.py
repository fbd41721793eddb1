"""Shared test helpers."""

from __future__ import annotations

from dataclasses import dataclass

import pytest


@dataclass
class CliResult:
    code: int
    out: str
    err: str


def _runner(capture):
    from uasim.cli.main import main

    def _run(*args: str) -> CliResult:
        capture.readouterr()
        try:
            main([str(a) for a in args])
            code = 0
        except SystemExit as exc:
            code = int(exc.code or 0)
        captured = capture.readouterr()
        return CliResult(code, captured.out, captured.err)

    return _run


@pytest.fixture
def run_cli(capsys):
    """Run ``uasim ARGS...`` in-process; return exit code, stdout and stderr."""
    return _runner(capsys)


@pytest.fixture
def run_cli_fd(capfd):
    """:func:`run_cli` with stdout and stderr captured at the file descriptors, so what C++ libraries
    write there (USD's warnings) is seen too."""
    return _runner(capfd)
