"""Typed errors shared by every package.

Every error a user can cause or a device can raise is one of these, so the CLI can print a
one-line message (and exit 2 for bad input) instead of a traceback, and the loop can tell a
device fault (projector dark first, then report) from a bug.
"""

from __future__ import annotations

from typing import Any


class LabctlError(Exception):
    """Base class of every error labctl raises on purpose."""


class UsageError(LabctlError):
    """Bad command-line arguments; the CLI prints the message and exits with code 2."""


class ConfigError(LabctlError):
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
        shown = repr(value)
        if len(shown) > 80:
            shown = shown[:77] + "..."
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
