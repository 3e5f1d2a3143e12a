"""The modules mypyc compiles (platoon/native.py, setup.py): the same results as their source,
and an edited source never hidden behind a stale extension."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from platoon import native

ROOT = Path(__file__).resolve().parents[1]

# A short run through every compiled module: perception and the plausibility checks (noisy
# sensors, radar), the feedforward (CACC), the plants; a moving leader that brakes.
RUN = [
    sys.executable, "-m", "platoon.sim.main", "--backend", "inproc", "--scenario", "braking",
    "--vehicles", "4", "--duration", "12", "--seed", "3", "--json",
]  # fmt: skip
REPORT = (
    "import platoon.native as n, importlib;"
    "print(all(n.is_compiled(importlib.import_module(m)) for m in n.COMPILED))"
)


def compiled_install() -> bool:
    if native.MANIFEST.is_file():
        return True
    if os.environ.get("CI"):  # CI installs on a machine with a C compiler: it must compile
        pytest.fail("the install compiled nothing (setup.py's warning says why)")
    pytest.skip("installed without compiled modules (PLATOON_PURE, or no C compiler)")


def summary(pure: bool) -> tuple[bool, dict[str, object]]:
    env = dict(os.environ)
    env.pop("PLATOON_PURE", None)
    if pure:
        env["PLATOON_PURE"] = "1"
    which = subprocess.run(
        [sys.executable, "-c", REPORT], env=env, capture_output=True, text=True, check=True
    )
    p = subprocess.run(RUN, env=env, capture_output=True, text=True, check=True, cwd=ROOT)
    s = json.loads(p.stdout)
    s.pop("timing")
    return which.stdout.strip() == "True", s


def test_the_compiled_modules_give_their_sources_results_bit_for_bit() -> None:
    compiled_install()
    was_compiled, fast = summary(pure=False)
    was_pure, slow = summary(pure=True)
    assert was_compiled and not was_pure  # the two runs did run different code
    assert fast == slow  # every figure of the summary, to the last bit
    followers = fast["followers"]
    assert isinstance(followers, list) and len(followers) == 3


def test_an_edited_source_runs_from_source_with_one_warning(tmp_path: Path) -> None:
    """A manifest whose hash for the plant is not its source's: every compiled module is
    imported from its ``.py``, and the warning names the module that changed."""
    compiled_install()
    manifest = json.loads(native.MANIFEST.read_text())
    assert native.stale(manifest) == []
    manifest["platoon.sim.car.plant"] = "0" * 64
    assert native.stale(manifest) == ["platoon.sim.car.plant"]
    fake = tmp_path / "_compiled.json"
    fake.write_text(json.dumps(manifest))
    code = (
        "import importlib, platoon.native as n;"
        f"n.install_guard(n.Path({str(fake)!r}));"
        "print([n.is_compiled(importlib.import_module(m)) for m in n.COMPILED])"
    )
    env = {k: v for k, v in os.environ.items() if k != "PLATOON_PURE"}
    p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == str([False] * len(native.COMPILED))
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "platoon.sim.car.plant changed since it was compiled" in lines[0]
    # Without the stale entry, the extensions are what is imported.
    fake.write_text(json.dumps(json.loads(native.MANIFEST.read_text())))
    p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert p.stdout.strip() == str([True] * len(native.COMPILED)) and p.stderr == ""
