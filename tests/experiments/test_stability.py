"""``platoon-experiment string-stability``: the bisection on a tiny grid against the analysis,
its record and figures, and bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from platoon.experiments.main import main
from platoon.experiments.stability import TOL
from tests.oracles import cacc_floor_s, gamma_abs, smallest_headway_s


@pytest.fixture(scope="module")
def record(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], Path]:
    """A tiny run: CACC at 100 ms, 3 vehicles, the two frequencies where its |Gamma| peaks near
    h_min (2-3 rad/s), one sweep headway, a 10 % bracket."""
    out = tmp_path_factory.mktemp("stability")
    argv = [
        "string-stability", "--controller", "cacc", "--latency-ms", "100", "--vehicles", "3",
        "--frequencies", "2.2,3.0", "--headways", "0.3", "--tolerance", "0.1", "--out", str(out),
    ]  # fmt: skip
    assert main(argv) == 0
    return json.loads((out / "stability.json").read_text()), out


# Measured |Gamma| against the closed form: 0.6-1.0 % low in these runs (the low-level loop as
# identified, e^(-delta s)/(tau s + 1), against the simulated car's; the 100 Hz discrete loop);
# twice the largest allowed.
EPS = 0.02


def test_bisection_finds_the_analytic_headway(record) -> None:  # type: ignore[no-untyped-def]
    """Each run of the bisection judged by the analysis, not by where the bisection ended: its
    measured peak against the closed-form |Gamma(jw)| at its headway (``tests.oracles``), its
    verdict against the closed form's wherever a measurement within EPS of it cannot flip the
    verdict; the final bracket around the headway where the closed form crosses 1 + TOL."""
    rec, _ = record
    theta = rec["delay_s"]
    assert theta == pytest.approx(0.11)  # the 100 ms latency and a control step (10 ms)
    w = np.asarray(rec["frequencies_radps"])

    def grid_peak(h: float) -> float:
        return float(np.max(gamma_abs(w, h, theta)))

    # The record's analytic h_min (sup over all w, strictly <= 1) is the closed form's (both
    # bisect to 0.1 ms).
    assert rec["h_min_analytic_s"] == pytest.approx(cacc_floor_s(theta), abs=2e-4)
    # Headways below h_sure_unstable amplify more than 1 + TOL even measured EPS low; above
    # h_sure_stable they stay below it even measured EPS high (0.294 and 0.322 s).
    h_sure_unstable = smallest_headway_s(grid_peak, (1.0 + TOL) / (1.0 - EPS))
    h_sure_stable = smallest_headway_s(grid_peak, (1.0 + TOL) / (1.0 + EPS))
    steps = rec["bisection"]
    for step in steps:
        h = step["headway_s"]
        assert step["peak_gamma"] == pytest.approx(grid_peak(h), rel=EPS), h
        # The verdict is the run summary's (no collision at these amplitudes): its own
        # measured peak above 1 + TOL.
        assert step["unstable"] == (step["peak_gamma"] > 1.0 + TOL), h
        if h < h_sure_unstable:
            assert step["unstable"], h
        if h >= h_sure_stable:
            assert not step["unstable"], h
        assert step["limits_inactive"]
    unstable = [s["headway_s"] for s in steps if s["unstable"]]
    stable = [s["headway_s"] for s in steps if not s["unstable"]]
    # Every unstable run below every stable one; both sides tried, judged by the analysis.
    assert unstable and stable and max(unstable) < min(stable)
    assert min(unstable) < h_sure_unstable and max(stable) >= h_sure_stable
    # The final bracket: the last unstable and the first stable headway, around the
    # crossing (within the band a measurement EPS off leaves), no wider than --tolerance;
    # its midpoint is the measured h_min.
    lo, hi = max(unstable), min(stable)
    assert lo < h_sure_stable and hi > h_sure_unstable
    assert rec["h_min_measured_s"] == pytest.approx(0.5 * (lo + hi), abs=1e-12)
    assert hi - lo <= 0.1 * rec["h_min_measured_s"]


def test_record_and_figures(record) -> None:  # type: ignore[no-untyped-def]
    rec, out = record
    assert rec["leader"] == "driven" and rec["sensors"] == "ideal"
    assert rec["frequencies_radps"] == [2.2, 3.0]
    (sw,) = rec["sweeps"]
    meas, ana = np.asarray(sw["gamma_measured"]), np.asarray(sw["gamma_analytic"])
    assert meas.shape == ana.shape == (2, 2)  # followers x frequencies
    # Predecessor-only CACC: every follower's Gamma is the closed form's, at the record's delay.
    closed = gamma_abs(np.asarray(rec["frequencies_radps"]), sw["headway_s"], rec["delay_s"])
    assert ana == pytest.approx(np.vstack([closed, closed]), rel=1e-9)
    assert meas == pytest.approx(np.vstack([closed, closed]), rel=EPS)
    assert sw["limits_inactive"] and sw["limits"]["brake_max_mps2"] == 0.0
    for name in ("gamma.png", "amplification.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["string-stability", "--loss", "2"], "--loss"),
        (["string-stability", "--lookahead", "0"], "--lookahead"),
        (["string-stability", "--latency-ms", "-5"], "--latency-ms"),
        (["string-stability", "--headways", "0.3,x"], "--headways"),
        (["string-stability", "--controller", "pid"], "--controller"),
        (["string-stability", "--amplitude", "0"], "--amplitude"),
        (["no-such-experiment"], "no-such-experiment"),
    ],
)
def test_bad_input_is_exit_2_and_one_line(
    args: list[str], words: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exc:
        code = main(args)
        raise SystemExit(code)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err and "Traceback" not in err


def test_console_command_bad_input(tmp_path: Path) -> None:
    """The real process: exit 2, one line, nothing on stdout; --out that cannot be written is
    found before any run."""
    blocker = tmp_path / "file"
    blocker.write_text("")
    r = subprocess.run(
        [sys.executable, "-m", "platoon.experiments.main", "string-stability", "--out",
         str(blocker / "sub")],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.count("\n") == 1 and "--out" in r.stderr
