"""Entry point of the ``uasim`` console script.

Subcommands live in their own modules and are imported only when used, so ``uasim --help`` does not
load Open3D or USD. Every bad input ends as one line on stderr and exit status 2.
"""

from __future__ import annotations

import importlib
import signal
import sys
from collections.abc import Sequence

import click

from uasim import __version__
from uasim.errors import InputError

EXIT_BAD_INPUT = 2


class LazyGroup(click.Group):
    """A click group whose subcommands are ``"module:attribute"`` strings imported on first use."""

    def __init__(self, *args, lazy: dict[str, tuple[str, str]] | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self._lazy = dict(lazy or {})  # name -> (import path, one-line help)

    def list_commands(self, ctx):
        return sorted(set(super().list_commands(ctx)) | set(self._lazy))

    def get_command(self, ctx, name):
        if name in self._lazy:
            module, attr = self._lazy[name][0].split(":")
            return getattr(importlib.import_module(module), attr)
        return super().get_command(ctx, name)

    def format_commands(self, ctx, formatter):
        rows = [(name, self._lazy[name][1]) for name in sorted(self._lazy)]
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)


@click.group(
    cls=LazyGroup,
    lazy={
        "forest": ("uasim.cli._forest:forest", "Generate forest scenes (USD)."),
        "scene": ("uasim.cli._scene:scene", "Inspect scenes."),
        "render": ("uasim.cli._render:render", "Render LIDAR scans and camera frames in a scene."),
        "sensors": ("uasim.cli._sensors:sensors", "List sensor presets."),
        "fly": ("uasim.cli._fly:fly", "Fly an aircraft with a sensor suite through a forest."),
        "sweep": ("uasim.cli._sweep:sweep", "Monte Carlo sweeps over sensor suites, aircraft, missions and forests."),
    },
)
@click.version_option(__version__, prog_name="uasim")
def cli() -> None:
    """uasim: small-UAS conceptual design with the sensor suite as a design variable."""


class Terminated(BaseException):
    """SIGTERM or SIGHUP arrived: unwind like Ctrl-C, so every temporary output is removed on the way."""


def _terminate(signum, frame):  # noqa: ARG001 - the signal handler's signature
    raise Terminated(signum)


def _interruption(exc: BaseException) -> BaseException | None:
    """The Terminated or KeyboardInterrupt behind ``exc``, if any.

    A signal handler's exception raised while compiled code runs (a numba kernel's dispatch) comes out
    wrapped, as a SystemError whose cause is the interruption; the unwinding has removed the
    temporaries all the same, so the run ends as if the interruption had come out bare.
    """
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, (Terminated, KeyboardInterrupt)):
            return exc
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return None


def main(argv: Sequence[str] | None = None) -> None:
    """Run the command line; bad input and usage errors print one line and exit with status 2.

    SIGTERM and SIGHUP (a killed job, a closed terminal) unwind the stack as Ctrl-C does, so the
    atomic writers remove their temporary files and folders; the exit status is 128 + the signal. A
    signal the caller set to be ignored stays ignored (``nohup`` ignores SIGHUP; a shell's background
    job ignores SIGINT, and Python then raises no KeyboardInterrupt).
    """
    for sig in (signal.SIGTERM, signal.SIGHUP):
        if signal.getsignal(sig) == signal.SIG_DFL:
            signal.signal(sig, _terminate)
    try:
        cli.main(args=list(argv) if argv is not None else None, prog_name="uasim", standalone_mode=False)
    except InputError as exc:
        click.echo(f"uasim: error: {exc}", err=True)
        sys.exit(EXIT_BAD_INPUT)
    except click.UsageError as exc:
        click.echo(f"uasim: error: {exc.format_message()} (see 'uasim --help')", err=True)
        sys.exit(EXIT_BAD_INPUT)
    except click.ClickException as exc:
        click.echo(f"uasim: error: {exc.format_message()}", err=True)
        sys.exit(exc.exit_code)
    except click.exceptions.Abort:
        click.echo("uasim: aborted", err=True)
        sys.exit(130)
    except click.exceptions.Exit as exc:
        sys.exit(exc.exit_code)
    except SystemExit:
        raise  # a command's own exit (its __context__ may be the interruption it has already reported)
    except BaseException as exc:
        cause = _interruption(exc)
        if isinstance(cause, Terminated):
            click.echo(f"uasim: terminated by {signal.Signals(cause.args[0]).name}", err=True)
            sys.exit(128 + cause.args[0])
        if isinstance(cause, KeyboardInterrupt):
            click.echo("uasim: aborted", err=True)
            sys.exit(130)
        raise
    sys.exit(0)


if __name__ == "__main__":
    main()
