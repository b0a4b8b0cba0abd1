"""Named stimulation profiles (PHYSICS.md section 5), for the CLI and for protocol files.

Names:

- ``mode<i>`` (``mode0``, ``mode1``, ...): the curvature pattern of buckling mode i of the chosen
  boundary condition, peak-to-peak 1, with the sign that opposes the +theta_i state. For mode 0
  that is the pattern that pushes the up arch down; on clamped ends ``mode0`` is exactly
  p = cos(2 pi s)/2 as in PHYSICS.md. (In :mod:`sim.modes` terms: -kappa_i / ptp(kappa_i).)
- ``binary-mode<i>``: 1 where ``mode<i>`` > 0, else 0, with the exact zero crossings (on clamped
  ends ``binary-mode0`` is the centred top-hat of width 1/2).
- ``rect``: top-hat of ``width`` in (0, 1] centred at ``offset`` in [-1/2, 1/2].
- ``max-energy``, ``min-threshold``, ``symmetric``: the patterns of PHYSICS.md section 5.
- ``file``: samples of p(s) from a YAML or CSV file (:func:`sim.profiles.from_file`).

:func:`get_profile` raises ValueError naming the offending parameter (the CLI turns it into a
usage error); :func:`profile_from_spec` reads a mapping such as a protocol file's
``profile:`` section and raises :class:`~labctl.errors.ConfigError` with file, field and value.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any, Mapping

from labctl.errors import ConfigError
from sim import profiles as P
from sim.bc import BC
from sim.modes import binary_curvature_profile, curvature_profile

FIXED = {
    "max-energy": P.max_energy,
    "min-threshold": P.min_threshold,
    "symmetric": P.symmetric_snap,
}
#: the names users type, in the order ``labctl theory --help`` lists them
NAMES = ("mode0", "mode1", "binary-mode0", "binary-mode1", "rect", "max-energy", "min-threshold", "symmetric", "file")
#: highest mode index accepted in ``mode<i>`` names
MAX_MODE_INDEX = 999

_MODE = re.compile(r"^(binary-)?mode(\d+)$")


def get_profile(name: str, *, bc: BC | str = BC.CLAMPED, width: float | None = None, offset: float | None = None,
                path: str | Path | None = None) -> P.Profile:
    """The profile called ``name`` (see the module docstring), normalised to peak-to-peak 1.

    bc: used by the mode profiles only. width/offset: ``rect`` only (offset defaults to 0).
    path: ``file`` only. Profile files raise ConfigError (file, field, value); everything else
    ValueError naming the parameter.
    """
    key = str(name).strip().lower()
    if key != "rect" and (width is not None or offset is not None):
        raise ValueError(f"width and offset apply to profile 'rect' only, not {name!r}")
    if key != "file" and path is not None:
        raise ValueError(f"a profile file goes with profile 'file', not {name!r}")
    if key == "rect":
        if width is None:
            raise ValueError("profile 'rect' needs a width")
        w = float(width)
        l = 0.0 if offset is None else float(offset)
        if not (math.isfinite(w) and 0.0 < w <= 1.0):
            raise ValueError(f"width must be in (0, 1], got {width!r}")
        if not (math.isfinite(l) and -0.5 <= l <= 0.5):
            raise ValueError(f"offset must be in [-0.5, 0.5], got {offset!r}")
        return P.top_hat(w, l)
    if key in FIXED:
        return FIXED[key]()
    if key == "file":
        if path is None:
            raise ValueError("profile 'file' needs a path")
        return P.from_file(path)
    match = _MODE.match(key)
    if match:
        i = int(match.group(2))
        if i > MAX_MODE_INDEX:
            raise ValueError(f"mode index must be <= {MAX_MODE_INDEX}, got {i}")
        bc = BC.parse(bc)
        if match.group(1):
            return binary_curvature_profile(bc, i, sign=-1, name=f"binary-mode{i}")
        return curvature_profile(bc, i, sign=-1, name=f"mode{i}")
    raise ValueError(f"unknown profile {name!r}; expected one of {', '.join(NAMES)} (or mode<i>, binary-mode<i>)")


def profile_from_spec(spec: Any, *, bc: BC | str = BC.CLAMPED, file: str | None = None,
                      field: str = "profile") -> P.Profile:
    """A profile from a configuration value: a name (``"mode0"``) or a mapping
    ``{name: rect, width: 0.7, offset: 0.1}`` / ``{file: path}``.

    A relative ``file`` path is taken relative to the directory of ``file`` (the config file).
    Errors are ConfigError naming ``file`` and the field (``profile.width`` etc.).
    """
    if isinstance(spec, str):
        spec = {"name": spec}
    if not isinstance(spec, Mapping):
        raise ConfigError(file, field, spec, "expected a profile name or a mapping with 'name' (or 'file')")
    unknown = sorted(set(spec) - {"name", "width", "offset", "file"})
    if unknown:
        raise ConfigError(file, f"{field}.{unknown[0]}", spec[unknown[0]], "unknown key (expected name, width, offset, file)")
    path = spec.get("file")
    name = spec.get("name", "file" if path is not None else None)
    if name is None:
        raise ConfigError(file, f"{field}.name", None, "missing profile name")
    if path is not None:
        path = Path(str(path))
        if file is not None and not path.is_absolute():
            path = Path(file).parent / path
    numbers = {}
    for key in ("width", "offset"):
        if key in spec:
            value = spec[key]
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ConfigError(file, f"{field}.{key}", value, "must be a number")
            numbers[key] = float(value)
    try:
        return get_profile(str(name), bc=bc, path=path, **numbers)
    except ValueError as exc:
        msg = str(exc)
        sub = "width" if "width" in msg else "offset" if "offset" in msg else "name"
        raise ConfigError(file, f"{field}.{sub}", spec.get(sub, name), msg) from None
