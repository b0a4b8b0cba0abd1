"""labctl: real-time controller for photo-mechanical experiments on active elastic arches.

The core package: data types, device protocols, perception, control, the loop, recording
and the CLI. It depends on numpy/scipy/cv2/h5py/yaml only; the ``sim``, ``hardware`` and
``calibration`` packages are imported lazily, and only by the composition root: the CLI
(``labctl.cli``, with the rig loader), the sweep runner (``labctl.sweep``) and the report
(``labctl.report``, which draws the arch theory over a recorded session).
"""

from labctl._version import __version__

__all__ = ["__version__"]
