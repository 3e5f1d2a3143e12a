"""The identification of a simulated car's loops (``platoon.sim.analysis.identification``): the
frequency-domain fit of the low-level loop against the calibration it gave, and the command that
prints a vehicle model's calibration as a run configuration's ``[agent.calibration]`` table."""

from __future__ import annotations

import json
import subprocess
import sys

import msgspec
import pytest

from platoon import vehicle
from platoon.agent.core import AgentConfig
from platoon.agent.params import ACTUATOR_DEAD_TIME_S, ACTUATOR_TAU_S, Calibration
from platoon.agent.protocol import AgentRunConfig
from platoon.agent.stability import DELAY_STEP_S
from platoon.config import decode_toml
from platoon.sim.analysis.identification import (
    DEAD_TIME_STEP_S,
    TAU_STEP_S,
    identify_lowlevel,
    main,
)

COMMAND = [sys.executable, "-m", "platoon.sim.analysis.identification"]


def test_the_low_level_loop_model_is_re_identified() -> None:
    """ACTUATOR_TAU_S and ACTUATOR_DEAD_TIME_S, the analysis's a/a_des, from a fresh run:
    within 3 % and 2 ms (the first-order step-response tau alone, no dead time, is not the fit)."""
    for tau, delay in identify_lowlevel():
        assert tau == pytest.approx(ACTUATOR_TAU_S, rel=0.03)
        assert delay == pytest.approx(ACTUATOR_DEAD_TIME_S, abs=0.002)
        assert delay > 0.005


@pytest.fixture(scope="module")
def printed() -> str:
    """What the real command prints for the Fusion (its default model)."""
    r = subprocess.run(COMMAND, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stderr == ""
    return r.stdout


def pasted(table: str) -> AgentRunConfig:
    """A car's run configuration with the printed table pasted under its [agent] table."""
    text = "[agent]\nvehicle_id = 1\npredecessor = 0\n\n" + table
    return decode_toml(text.encode(), AgentRunConfig, "pasted")


# One step of each value's printed resolution (the command rounds each fit to it).
STEPS = {
    "actuator_tau_s": TAU_STEP_S,
    "actuator_dead_time_s": DEAD_TIME_STEP_S,
    "low_level_tau_s": TAU_STEP_S,
    "tracker_delay_s": DELAY_STEP_S,
    "brake_response_s": DELAY_STEP_S,
}


def test_the_fusions_printed_calibration_is_the_default_to_a_rounding_step(printed: str) -> None:
    """The defaults are this identification's values for the simulated Fusion, so the printed
    table, pasted into a run configuration, gives them back within one step of the resolution
    the command rounds to (1 ms of lag, 0.1 ms of dead time, the floor's 10 ms of tracker delay):
    a fit that moved by less than a step may round to its neighbour. Printing another fit than
    the field's (the step tau for the frequency-domain one, no dead time, the fresher tracker
    delay of noisy scans) is several steps off."""
    cfg = pasted(printed)
    assert cfg.agent == AgentConfig(vehicle_id=1, predecessor=0, calibration=cfg.agent.calibration)
    got, want = cfg.agent.calibration, Calibration()
    for name, step in STEPS.items():
        assert abs(getattr(got, name) - getattr(want, name)) <= step * (1 + 1e-9), name


def test_the_json_carries_the_same_calibration_and_its_fits(
    printed: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["--vehicle-model", "fusion", "--json"]) == 0
    rec = json.loads(capsys.readouterr().out)
    cal = msgspec.convert(rec["calibration"], Calibration)
    assert cal == pasted(printed).agent.calibration
    assert rec["vehicle_model"] == "fusion" and len(rec["lowlevel"]) == 2
    assert len(rec["step_taus"]) == 8
    # The tracker's delay is the staler of the two scans', rounded up to the floor's step.
    staler = max(rec["tracker_delay_s"].values())
    assert staler <= cal.tracker_delay_s < staler + DELAY_STEP_S


def test_another_model_is_identified_from_its_own_plant(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """A model with a twice as slow powertrain: the low-level controller, calibrated for it,
    makes up most of the lag, but not all: the fitted dead time moves by several times the
    0.1 ms the two followers of one car differ by (a command that identified the default
    plant whatever the model would print the Fusion's numbers)."""
    fusion = vehicle.VEHICLE_MODELS["fusion"]
    slow = msgspec.structs.replace(fusion, powertrain_lag_s=2.0 * fusion.powertrain_lag_s)
    monkeypatch.setitem(vehicle.VEHICLE_MODELS, "slow-powertrain", slow)
    assert main(["--vehicle-model", "slow-powertrain", "--json"]) == 0
    rec = json.loads(capsys.readouterr().out)
    assert rec["vehicle_model"] == "slow-powertrain"
    for fit in rec["lowlevel"]:
        assert abs(fit["dead_time_s"] - ACTUATOR_DEAD_TIME_S) > 5 * DEAD_TIME_STEP_S


def test_an_unknown_vehicle_model_exits_2_with_one_line() -> None:
    r = subprocess.run(
        [*COMMAND, "--vehicle-model", "no-such-car"], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
    assert "'no-such-car'" in r.stderr and "fusion" in r.stderr
