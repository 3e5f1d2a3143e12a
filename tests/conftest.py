"""Shared test helpers."""

from __future__ import annotations

import os
import signal
from pathlib import Path
from typing import Any

import msgspec
import pytest
from hypothesis import settings

from platoon.agent.controller import UpperParams
from platoon.sim.backends.inproc import run_inproc
from platoon.sim.config import SimConfig
from platoon.sim.outputs.metrics import summarize
from platoon.sim.outputs.records import Summary

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"

# Hypothesis's 200 ms per example is a wall-clock check: on a loaded 2-core machine running the
# suite on two workers a scheduler stall alone exceeds it. What the properties assert stays.
settings.register_profile("platoon", deadline=None)
settings.load_profile("platoon")

# A run of the tests started in the background by a shell without job control (`cmd &` in a
# script, a CI runner) ignores SIGINT, and an ignored signal stays ignored across exec: every
# process a test stops with SIGINT as a user's Ctrl-C (can.logger, platoon-agent, platoon-sim)
# would ignore it and the test time out. With Python's handler here the children start with
# SIGINT's default again.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


def sim_config(**kw: Any) -> SimConfig:
    """A SimConfig with shorthands: the upper controller's fields (controller=, headway_s=, ...)
    and the V2V fields."""
    upper = {k: kw.pop(k) for k in list(kw) if k in UpperParams.__struct_fields__}
    v2v = {
        k: kw.pop(k)
        for k in ("bsm_hz", "latency_ms", "jitter_ms", "loss", "burst_len", "blackouts", "sign")
        if k in kw
    }
    cfg = SimConfig(**kw)
    control = msgspec.structs.replace(
        cfg.control, upper=msgspec.structs.replace(cfg.control.upper, **upper)
    )
    return msgspec.structs.replace(
        cfg, control=control, v2v=msgspec.structs.replace(cfg.v2v, **v2v)
    )


def run_summary(**kw: Any) -> Summary:
    return summarize(run_inproc(sim_config(**kw)))


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """``../shared/data``: skipped on a developer's machine without it, a failure in CI."""
    if not DATA.exists():
        message = f"shared/data is not beside this checkout ({DATA})"
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail(message + ": CI must run the recorded-leader tests")
        pytest.skip(message)
    return DATA


def stderr_on_a_terminal(argv: list[str], timeout_s: float) -> tuple[int, str, str]:
    """Run ``argv`` with its stderr on a pseudo-terminal (stdout a pipe), as a user at a
    terminal sees it: (exit status, stdout, stderr)."""
    import os
    import pty
    import subprocess

    master, slave = pty.openpty()
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=slave)
    os.close(slave)
    err = b""
    while True:
        try:
            chunk = os.read(master, 4096)
        except OSError:  # the child closed its end
            break
        if not chunk:
            break
        err += chunk
    out, _ = p.communicate(timeout=timeout_s)
    os.close(master)
    return p.returncode, out.decode(), err.decode(errors="replace")
