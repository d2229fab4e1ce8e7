"""The ``targetmotion`` command: one dispatcher, one subcommand group per stage.

Each stage's ``cli`` module has a ``register(subparsers)`` that adds its subcommands, each with a handler
``func(args) -> int`` set through ``set_defaults``; a later stage adds itself to ``REGISTRARS``. Errors end
as one line ``targetmotion: error: <message>`` on stderr, with exit code 2 for bad input and 1 for a failed
run; the traceback is shown only with ``-v``.
"""

from __future__ import annotations

import argparse
import logging
import sys
import traceback
from collections.abc import Callable, Sequence
from typing import NoReturn

from elastography import cli as elastography_cli
from fem import cli as fem_cli
from fem.errors import FEError
from planner import commands as planner_cli
from sampling import cli as sampling_cli
from surrogate import cli as surrogate_cli
from validation import cli as validation_cli

PROG = "targetmotion"
EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130

REGISTRARS: tuple[Callable[[argparse._SubParsersAction], None], ...] = (
    fem_cli.register, sampling_cli.register, surrogate_cli.register, planner_cli.register, elastography_cli.register,
    validation_cli.register)
"""Every stage's ``register``, in the order their subcommands are listed in ``--help``."""

PACKAGES = ("fem", "sampling", "surrogate", "planner", "elastography", "validation")
"""The toolkit's loggers, which the CLI shows (INFO by default, DEBUG with ``-v``)."""


class _StderrHandler(logging.StreamHandler):
    """Writes to whatever ``sys.stderr`` is at the time of the record (so redirection and capture work)."""

    def __init__(self) -> None:
        super().__init__(sys.stderr)

    @property
    def stream(self):  # type: ignore[override]  # noqa: ANN201
        return sys.stderr

    @stream.setter
    def stream(self, value: object) -> None:
        pass


class _Formatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        text = super().format(record)
        return text if record.levelno == logging.INFO else f"{record.levelname.lower()}: {text}"


_handler = _StderrHandler()


def configure_logging(verbosity: int = 0, quiet: bool = False) -> None:
    """Show the toolkit's log messages on stderr: warnings only if ``quiet``, INFO by default, DEBUG if verbose."""
    level = logging.WARNING if quiet else logging.DEBUG if verbosity > 0 else logging.INFO
    fmt = "%(asctime)s %(name)s: %(message)s" if verbosity > 0 else "%(message)s"
    _handler.setFormatter(_Formatter(fmt, datefmt="%H:%M:%S"))
    for name in PACKAGES:
        log = logging.getLogger(name)
        log.setLevel(level)
        if _handler not in log.handlers:
            log.addHandler(_handler)


class ArgumentParser(argparse.ArgumentParser):
    """Usage errors as one line, like every other error of the command (``--help`` still shows the usage)."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_BAD_INPUT, f"{PROG}: error: {message} (see '{self.prog} --help')\n")


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(
        prog=PROG,
        description="Target-motion prediction for needle-based interventions.",
        allow_abbrev=False,
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="debug logging, and tracebacks on errors")
    parser.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors on stderr")
    subparsers = parser.add_subparsers(dest="command", metavar="<stage>", required=True)
    for register in REGISTRARS:
        register(subparsers)
    return parser


def _fail(exc: BaseException, code: int, verbose: bool, what: str = "error") -> int:
    if verbose:
        traceback.print_exception(exc, file=sys.stderr)
    message = str(exc) or type(exc).__name__
    print(f"{PROG}: {what}: {message}", file=sys.stderr)
    return code


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``targetmotion`` with ``argv`` (default ``sys.argv[1:]``) and return the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, or a usage error argparse has already reported
        return exc.code if isinstance(exc.code, int) else EXIT_BAD_INPUT if exc.code else EXIT_OK
    configure_logging(args.verbose, args.quiet)
    verbose = args.verbose > 0
    try:
        return int(args.func(args))
    except (ValueError, TypeError) as exc:
        return _fail(exc, EXIT_BAD_INPUT, verbose)
    except FEError as exc:
        return _fail(exc, EXIT_FAILED, verbose)
    except OSError as exc:
        return _fail(exc, EXIT_FAILED, verbose)
    except KeyboardInterrupt as exc:
        return _fail(exc, EXIT_INTERRUPTED, verbose, "interrupted")
    except Exception as exc:  # a bug: say so in one line, the traceback with -v
        return _fail(exc, EXIT_FAILED, verbose, f"internal error ({type(exc).__name__}; run with -v for the traceback)")


if __name__ == "__main__":
    sys.exit(main())
