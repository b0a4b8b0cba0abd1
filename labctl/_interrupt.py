"""How a command ends after Ctrl-C: one line, exit code 130, however the signals fall.

Outside the loop (which installs its own handlers, ``labctl.loop.install_signal_handlers``),
the process's main thread handles SIGINT with :func:`on_sigint`. The functions here are for
the main thread of a ``labctl`` process, not for a library caller's.
"""

from __future__ import annotations

import signal
import sys
import threading

_interrupt_on_its_way = False  # on_sigint raised a KeyboardInterrupt that nothing has handled yet


def on_sigint(signum, frame) -> None:
    """Raise one KeyboardInterrupt; drop further SIGINTs while it travels up.

    A second KeyboardInterrupt raised inside the first one's handling (two Ctrl-C close
    together) would turn the clean exit into a traceback."""
    global _interrupt_on_its_way
    if _interrupt_on_its_way:
        return
    _interrupt_on_its_way = True
    raise KeyboardInterrupt


def caused_by_interrupt(exc: BaseException) -> bool:
    """Whether ``exc`` was caused (``raise ... from``, directly or not) by a KeyboardInterrupt."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__
    return False


def _previous_unraisablehook(unraisable) -> None:  # replaced by install()
    sys.__unraisablehook__(unraisable)


def _unraisablehook(unraisable) -> None:
    """A KeyboardInterrupt raised inside a finaliser (``__del__``, a weakref callback) is
    dropped by Python with an "Exception ignored" message: deliver the SIGINT to the main thread
    again instead, 50 ms later from another thread, so that it lands after this hook and the
    finaliser have returned (raised inside either, it would be dropped again)."""
    global _interrupt_on_its_way
    if _interrupt_on_its_way and issubclass(unraisable.exc_type, KeyboardInterrupt):
        _interrupt_on_its_way = False
        try:
            again = threading.Timer(0.05, signal.pthread_kill, args=(threading.main_thread().ident, signal.SIGINT))
            again.daemon = True
            again.start()
        except RuntimeError:  # the interpreter is shutting down: nothing left to interrupt
            pass
        return
    _previous_unraisablehook(unraisable)


def install() -> None:
    """Handle SIGINT with :func:`on_sigint` from now on (main thread only; else nothing)."""
    global _previous_unraisablehook
    if threading.current_thread() is not threading.main_thread():
        return
    if sys.unraisablehook is not _unraisablehook:
        _previous_unraisablehook = sys.unraisablehook
        sys.unraisablehook = _unraisablehook
    signal.signal(signal.SIGINT, on_sigint)


def ignore_further_sigint() -> None:
    """Ignore SIGINT from now on. What is left is the interpreter's exit, which puts back the
    default SIGINT disposition early: a Ctrl-C then would kill the process by the signal
    instead of letting it exit with its code."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)


def forget_unhandled_interrupt() -> None:
    """Clear CPython's mark of an unhandled KeyboardInterrupt after it has been handled.

    If the KeyboardInterrupt passed through an ``exec`` of a string on its way up (dataclasses
    and namedtuples build their methods that way, so a Ctrl-C during start-up's imports often
    does), CPython marks it unhandled and kills the process by SIGINT once the exit code is set
    (returncode -2 instead of 130). A string ``exec`` that completes clears the mark
    (``run_eval_code_obj`` in Python/pythonrun.c, CPython 3.8 to 3.13)."""
    exec("None")  # noqa: S102 - a constant, run only for the side effect above
