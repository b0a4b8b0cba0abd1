"""Test-session setup.

The arch solvers do many small dense solves; a multi-threaded BLAS spends more time
synchronising threads than computing on them (3-25x slower under load, measured by the
nonlinear solver's bench). Pin BLAS to one thread before numpy is imported anywhere.
"""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")


import pytest  # noqa: E402 - after the BLAS pins above

#: a short central-70% protocol (about 4 s of loop: a hold, a ramp to 2.0/L, a hold) whose
#: session records its frames
SHORT_PROTOCOL = """
protocol: short
profiles: [{name: rect, width: 0.7}]
program:
  - {hold: 0.5}
  - {ramp_to: 2.0, rate: 1.0}
  - {hold: 0.5}
recording: {frames: true}
"""


@pytest.fixture(scope="session")
def short_protocol_file(tmp_path_factory):
    """SHORT_PROTOCOL as a protocol file (Path)."""
    proto = tmp_path_factory.mktemp("short-protocol") / "short.yaml"
    proto.write_text(SHORT_PROTOCOL)
    return proto


@pytest.fixture(scope="session")
def short_session(tmp_path_factory, short_protocol_file):
    """A session file (Path) of ``labctl sim`` on the short protocol, frames recorded; tests
    read it, or damage a copy of it."""
    from labctl.cli import main

    out = tmp_path_factory.mktemp("short-session") / "run.h5"
    assert main(["sim", str(short_protocol_file), "--out", str(out), "--quiet"]) == 0
    return out
