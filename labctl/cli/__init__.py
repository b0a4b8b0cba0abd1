"""The ``labctl`` command line.

Each subcommand lives in its own module under ``labctl.cli`` (found automatically) and
exposes ``ORDER`` (an int: its place in ``labctl --help``) and ``register(subparsers)``, which
adds its parser and sets ``handler`` to a function ``handler(args) -> int``. Subcommand
modules must stay cheap to import: they import the ``sim``/``hardware``/``calibration``
packages inside their handler, so ``labctl --help`` is instant and the core never depends
on them at import time.

Diagnostics (notes, warnings, progress steps) go through :mod:`logging`, one logger per
module (``logging.getLogger(__name__)``), configured here once: plain lines on stderr, INFO
and above; a subcommand's ``--quiet`` lowers it to WARNING, ``-v/--verbose`` raises it to
DEBUG. What a command is for (summaries, tables, reports) is printed to stdout.

Errors: a :class:`~labctl.errors.BadInput` (usage, config, damaged session) prints one line
to stderr and exits 2; other :class:`~labctl.errors.LabctlError` exit 1; Ctrl-C exits 130
(the table: docs/exit-codes.md).
"""

from __future__ import annotations

import os

# The solvers and the loop do many small dense solves, for which a threaded BLAS is slower
# (3-25x under load, docs/solvers.md); pin it before any subcommand imports numpy.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import importlib  # noqa: E402
import logging  # noqa: E402
import pkgutil  # noqa: E402
import re  # noqa: E402
import sys  # noqa: E402

from labctl import _interrupt
from labctl._version import __version__
from labctl.errors import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_INTERRUPTED, BadInput, LabctlError, UsageError


class _Formatter(logging.Formatter):
    """INFO: the message; WARNING and above: ``labctl: warning: message``; DEBUG: with the
    logger's name."""

    def format(self, record: logging.LogRecord) -> str:
        msg = record.getMessage()
        if record.exc_info:
            msg += "\n" + self.formatException(record.exc_info)
        if record.levelno >= logging.WARNING:
            return f"labctl: {record.levelname.lower()}: {msg}"
        if record.levelno < logging.INFO:
            return f"debug: {record.name}: {msg}"
        return msg


class _Handler(logging.StreamHandler):
    """Writes each record to stderr (looked up at emit time, so redirected streams work)
    through tqdm, which clears and redraws a progress bar around it."""

    def __init__(self):
        super().__init__(sys.stderr)

    def emit(self, record: logging.LogRecord) -> None:
        try:
            from tqdm import tqdm

            tqdm.write(self.format(record), file=sys.stderr)
            sys.stderr.flush()
        except Exception:  # noqa: BLE001 - logging must never break the command
            self.handleError(record)


def configure_logging(quiet: bool = False, verbose: int = 0) -> None:
    """The ``labctl`` and companion packages' loggers: one stderr handler, INFO by default,
    WARNING with ``quiet``, DEBUG with ``verbose``."""
    level = logging.DEBUG if verbose else logging.WARNING if quiet else logging.INFO
    handler = _Handler()
    handler.setFormatter(_Formatter())
    for name in ("labctl", "sim", "hardware", "calibration"):
        logger = logging.getLogger(name)
        for old in [h for h in logger.handlers if isinstance(h, _Handler)]:
            logger.removeHandler(old)
        logger.addHandler(handler)
        logger.setLevel(level)
        logger.propagate = False


_REST_ROLE = re.compile(r":(?:mod|func|class|meth|attr|data|obj):`~?([^`]+)`")


def plain_text(text: str | None) -> str | None:
    """``text`` (a docstring) without reST markup, as --help shows it: ````x```` and
    ``:func:`~a.b``` become ``x`` and ``b``."""
    if not text:
        return text
    text = _REST_ROLE.sub(lambda m: m.group(1).rsplit(".", 1)[-1] if m.group(0).count("~") else m.group(1), text)
    return text.replace("``", "")


def _subcommand_modules() -> list:
    mods = [importlib.import_module(f"{__name__}.{m.name}") for m in pkgutil.iter_modules(__path__)
            if not m.name.startswith("_")]
    return sorted((m for m in mods if hasattr(m, "register")), key=lambda m: (getattr(m, "ORDER", 100), m.__name__))


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line and exit code 2 (argparse's own code)."""

    def error(self, message: str) -> None:  # noqa: D401 - argparse API
        raise UsageError(f"{self.prog}: {message}")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="labctl",
        description="Controller and simulator for photo-mechanical experiments on active elastic arches.",
    )
    parser.add_argument("--version", action="version", version=f"labctl {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for module in _subcommand_modules():
        module.register(sub)
    for p in sub.choices.values():
        p.add_argument("-v", "--verbose", action="count", default=0, help="debug diagnostics on stderr")
        p.description = plain_text(p.description)
        for action in p._actions:
            action.help = plain_text(action.help)
    for action in sub._choices_actions:
        action.help = plain_text(action.help)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``labctl`` console script; returns the process exit code."""
    if argv is None:  # the process's own command line
        _interrupt.install()
    code = _run_command(argv)
    if argv is None:
        _leave_now_if_hdf5_cannot_close(code)
    return code


def _leave_now_if_hdf5_cannot_close(code: int) -> None:
    """A session's HDF5 write failed mid-write (the reason is already on the terminal): its
    file is closed as far as HDF5 can, and HDF5's exit handler would segfault on the rest.
    Leave with the command's code without running it."""
    writer = sys.modules.get("labctl.recording.writer")
    if writer is None or not writer.hdf5_left_unclosable():
        return
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def _run_command(argv: list[str] | None) -> int:
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        configure_logging(quiet=bool(getattr(args, "quiet", False)), verbose=getattr(args, "verbose", 0))
        if getattr(args, "handler", None) is None:
            parser.print_help()
            return 0
        return int(args.handler(args) or 0)
    except BadInput as exc:
        print(f"labctl: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except LabctlError as exc:
        print(f"labctl: error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        return _interrupted(argv)
    except BrokenPipeError:  # output piped into e.g. `head`, which stopped reading
        _stdout_to_devnull()
        return 0
    except Exception as exc:
        # a Ctrl-C can reach here wrapped, as the cause of another error: raised while a class
        # was being built (RuntimeError "Error calling __set_name__") or inside a compiled
        # kernel's call back into Python (SystemError)
        if not _interrupt.caused_by_interrupt(exc):
            raise
        return _interrupted(argv)
    finally:
        if argv is None:
            _interrupt.ignore_further_sigint()


def _stdout_to_devnull() -> None:
    """Point stdout at /dev/null, so that the interpreter's flush at exit does not meet the
    closed pipe again (the Python documentation's note on SIGPIPE)."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)


def _interrupted(argv: list[str] | None) -> int:
    if argv is None:  # the process's own command line: nothing may follow but the exit
        _interrupt.ignore_further_sigint()
        _interrupt.forget_unhandled_interrupt()
    print("labctl: interrupted", file=sys.stderr)
    return EXIT_INTERRUPTED


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
