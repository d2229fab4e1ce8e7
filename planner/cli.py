"""The ``targetmotion`` command: one dispatcher, one subcommand group per stage.

Each stage's ``cli`` module has a ``register(subparsers)`` that adds its subcommands, each with a handler
``func(args) -> int`` set through ``set_defaults``; ``STAGES`` names the module of every command, and only
the stage of the command asked for is imported. Errors end
as one line ``targetmotion: error: <message>`` on stderr, with exit code 2 for bad input and 1 for a failed
run; the traceback is shown only with ``-v``.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import traceback
from collections.abc import Sequence
from typing import NoReturn

from fem.errors import FEError

PROG = "targetmotion"
EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130

STAGES = {  # the module whose ``register`` adds a command, and the command's one-line help, in --help's order
    "effects": ("fem.cli", "the library of optional physical effects, with their parameters"),
    "simulate": ("fem.cli", "one FE run of an indentation"),
    "fe-demo": ("fem.cli", "the paper's three cases by full FE: table, figure and JSON"),
    "report": ("sampling.cli", "reports built from stored campaigns"),
    "sobol": ("sampling.cli", "Sobol indices of target motion (first order and total, SALib)"),
    "campaign": ("sampling.cli", "campaigns of FE runs over a design of the parameter space"),
    "train": ("surrogate.cli", "train the surrogate on FE campaigns (MLflow run, registry)"),
    "evaluate": ("surrogate.cli", "accuracy and coverage of a surrogate on test campaigns"),
    "demo": ("planner.commands", "plans for the paper's phantoms with the shipped champion (make demo's job)"),
    "predict": ("planner.commands", "target motion and force for one phantom and depth (surrogate, milliseconds)"),
    "plan": ("planner.commands", "predict target motion and propose the insertion offset (surrogate, milliseconds)"),
    "serve": ("planner.commands", "the HTTP API (FastAPI under uvicorn) and the planning page at /"),
    "station": ("planner.commands", "the planning station: start the server, print its address, open the page"),
    "elastography": ("elastography.cli", "strain image -> modulus map -> skin/target parameters (PhantomEstimate)"),
    "strain": ("elastography.cli", "RF frames -> axial displacement -> strain image (.npz)"),
    "track": ("elastography.cli", "B-mode sequence -> target motion (DIC) -> measurement file"),
    "compare": ("validation.cli", "the model against measurements: errors, lack of fit, where it fails"),
    "diagnose": ("validation.cli", "rank the physical effects that could explain the model's errors"),
}
ALL = "*"
"""Every command, so that ``--help`` and a parse import only the stage of the command asked for (a stage's
modules load NumPy, SciPy, pandas...; ``targetmotion plan`` needs none but NumPy). A test checks this table
against what the stages register."""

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


def build_parser(command: str | None = ALL) -> argparse.ArgumentParser:
    """The parser with every command listed, and the arguments of ``command``'s stage (every stage's with
    ``ALL``; none with ``None``, which is enough for the top-level ``--help``)."""
    import importlib

    parser = ArgumentParser(
        prog=PROG,
        description="Target-motion prediction for needle-based interventions.",
        allow_abbrev=False,
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="debug logging, and tracebacks on errors")
    parser.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors on stderr")
    subparsers = parser.add_subparsers(dest="command", metavar="<command>", required=True)
    stages = dict.fromkeys(m for m, _ in STAGES.values()) if command == ALL else (
        {STAGES[command][0]: None} if command in STAGES else {})
    for module in stages:
        importlib.import_module(module).register(subparsers)
    for name, (module, help) in STAGES.items():
        if module not in stages:
            subparsers.add_parser(name, help=help, add_help=False)
    # --help lists the commands in the table's order, whichever stage was loaded.
    order = {name: i for i, name in enumerate(STAGES)}
    subparsers._choices_actions.sort(key=lambda a: order.get(a.dest, len(order)))
    return parser


def _command_of(argv: Sequence[str]) -> str | None:
    """The command named in ``argv`` (its first word that is not an option), if any."""
    return next((a for a in argv if not a.startswith("-")), None)


def _fail(exc: BaseException, code: int, verbose: bool, what: str = "error") -> int:
    if verbose:
        traceback.print_exception(exc, file=sys.stderr)
    message = str(exc) or type(exc).__name__
    print(f"{PROG}: {what}: {message}", file=sys.stderr)
    return code


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``targetmotion`` with ``argv`` (default ``sys.argv[1:]``) and return the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(_command_of(argv))
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, or a usage error argparse has already reported
        return exc.code if isinstance(exc.code, int) else EXIT_BAD_INPUT if exc.code else EXIT_OK
    os.environ.setdefault("MLFLOW_LOGGING_LEVEL", "DEBUG" if args.verbose else "WARNING")  # no table-creation chatter
    if args.quiet or not sys.stderr.isatty():  # MLflow's own artifact bars, like ours
        os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
    configure_logging(args.verbose, args.quiet)
    from sampling import progress

    progress.QUIET = bool(args.quiet)
    verbose = args.verbose > 0
    try:
        return int(args.func(args))
    except (ValueError, TypeError) as exc:
        return _fail(exc, EXIT_BAD_INPUT, verbose)
    except FEError as exc:
        return _fail(exc, EXIT_FAILED, verbose)
    except BrokenPipeError:  # the reader went away (``targetmotion plan | head``): nothing more to say
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK
    except OSError as exc:
        return _fail(exc, EXIT_FAILED, verbose)
    except KeyboardInterrupt as exc:
        return _fail(exc, EXIT_INTERRUPTED, verbose, "interrupted")
    except Exception as exc:  # a bug: say so in one line, the traceback with -v
        return _fail(exc, EXIT_FAILED, verbose, f"internal error ({type(exc).__name__}; run with -v for the traceback)")


if __name__ == "__main__":
    sys.exit(main())
