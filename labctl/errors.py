"""Typed errors shared by every package.

Every error a user can cause or a device can raise is one of these, so the CLI can print a
one-line message (and exit 2 for bad input) instead of a traceback, and the loop can tell a
device fault (projector dark first, then report) from a bug.
"""

from __future__ import annotations

import reprlib
from typing import Any

#: Exit codes of every ``labctl`` command (docs/exit-codes.md).
EXIT_COMPLETED = 0      # the command did what was asked; a run ended "completed"
EXIT_FAILED = 1         # a run ended "failed" (device error, safety abort, recording failure), or another error
EXIT_BAD_INPUT = 2      # bad arguments or a bad input file (config, calibration, session): nothing was started
EXIT_ABORTED = 3        # a run was stopped on request (SIGINT/SIGTERM, the operator) and ended cleanly "aborted"
EXIT_INTERRUPTED = 130  # Ctrl-C outside a run's loop (start-up, replay, report): 128 + SIGINT

_EXIT_OF_STATUS = {"completed": EXIT_COMPLETED, "failed": EXIT_FAILED, "aborted": EXIT_ABORTED}


def exit_code(run_status: str) -> int:
    """The process exit code for a run's exit status ("completed", "aborted", "failed")."""
    return _EXIT_OF_STATUS.get(run_status, EXIT_FAILED)


_SHORT = reprlib.Repr()
_SHORT.maxlevel, _SHORT.maxdict, _SHORT.maxlist, _SHORT.maxtuple = 2, 4, 6, 6
_SHORT.maxstring, _SHORT.maxother, _SHORT.maxlong = 60, 60, 40


def short_repr(value: Any, limit: int = 80) -> str:
    """repr of ``value`` cut to ``limit`` characters, built without walking all of a huge or
    deeply nested value (a 10^9-element alias expansion, 50,000 levels of lists). A numpy
    scalar shows as the Python number it holds (-0.35, not np.float64(-0.35))."""
    if type(value).__module__ == "numpy" and hasattr(value, "item") and getattr(value, "ndim", None) == 0:
        value = value.item()
    try:
        shown = _SHORT.repr(value)
    except Exception:  # noqa: BLE001 - a value whose repr fails still gets an error message
        shown = f"<{type(value).__name__}>"
    return shown if len(shown) <= limit else shown[:limit - 3] + "..."


class LabctlError(Exception):
    """Base class of every error labctl raises on purpose."""


class BadInput(LabctlError):
    """The user's input is invalid (arguments, a configuration, calibration or session file):
    the CLI prints the one-line message and exits with ``EXIT_BAD_INPUT`` (2)."""


class UsageError(BadInput):
    """Bad command-line arguments; the CLI prints the message and exits with code 2."""


class ConfigError(BadInput):
    """A configuration file (rig, scene, protocol, calibration, profile) is invalid.

    The message always names the file, the field (a dotted path such as
    ``segments[2].alpha_per_L``) and the offending value.
    """

    def __init__(self, file: str | None, field: str, value: Any, problem: str):
        self.file = file
        self.field = field
        self.value = value
        self.problem = problem
        where = f"{file}: " if file else ""
        shown = short_repr(value)
        super().__init__(f"{where}{field}: {problem} (got {shown})")


class DeviceError(LabctlError):
    """A device failed. ``device`` names it as the rig file does (e.g. ``thermal``)."""

    def __init__(self, device: str, problem: str):
        self.device = device
        self.problem = problem
        super().__init__(f"{device}: {problem}")


class DeviceTimeout(DeviceError):
    """A device call did not complete within its timeout."""


class DeviceDisconnected(DeviceError):
    """A device disappeared (unplugged, driver reset) and could not be reopened."""
