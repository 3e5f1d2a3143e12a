"""The modules that ``setup.py`` compiles with mypyc, and a guard against a stale build.

The in-process simulator spends most of its time in small float-heavy functions; mypyc (the
mypy project's compiler: typed Python to C extensions) runs the ones listed here faster with
the same results, bit for bit (``tests/test_native.py``). An install compiles them when it can
(``pip install -e .``; a failed compile leaves the pure-Python package, with a warning) and
records the hash of each source it compiled in ``_compiled.json`` beside this file.

An editable install puts each extension beside its source, and Python imports an extension
before a ``.py`` of the same name. So a source edited after the install would silently not
run. When any compiled module's source no longer matches its hash, every compiled module is
imported from its source instead, with one warning line on stderr (reinstall to compile the
new code); ``PLATOON_PURE=1`` does the same on purpose.
"""

from __future__ import annotations

import hashlib
import importlib.abc
import importlib.machinery
import importlib.util
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType

# Compiled together, as one group (calls between them are native: so when one is stale, all
# run from source); none is subclassed or patched from outside. Their msgspec Structs live in
# platoon/agent/params.py (a compiled class loses its keyword arguments, frozen=True).
COMPILED = (
    "platoon.agent.perception",
    "platoon.agent.plausibility",
    "platoon.agent.estimation",
    "platoon.agent.feedforward",
    "platoon.agent.controller",
    "platoon.agent.lowlevel",
    "platoon.agent.longitudinal",
    "platoon.sim.car.plant",
)
ROOT = Path(__file__).resolve().parent.parent  # the folder that holds the package
MANIFEST = Path(__file__).resolve().with_name("_compiled.json")


def source_of(module: str) -> Path:
    return ROOT.joinpath(*module.split(".")).with_suffix(".py")


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def stale(manifest: dict[str, str]) -> list[str]:
    """The compiled modules whose source differs from what was compiled."""
    out = []
    for m, h in manifest.items():
        src = source_of(m)
        if not src.is_file() or digest(src) != h:
            out.append(m)
    return out


def is_compiled(module: ModuleType) -> bool:
    return not str(module.__file__).endswith(".py")


class _FromSource(importlib.abc.MetaPathFinder):
    """Imports the named modules from their ``.py``, past their extensions."""

    def __init__(self, names: set[str]) -> None:
        self.names = names

    def find_spec(
        self, fullname: str, path: Sequence[str] | None, target: ModuleType | None = None
    ) -> importlib.machinery.ModuleSpec | None:
        if fullname not in self.names:
            return None
        return importlib.util.spec_from_file_location(fullname, source_of(fullname))


def install_guard(manifest_path: Path = MANIFEST) -> None:
    """Called by ``platoon/__init__.py`` before any compiled module can be imported."""
    if not manifest_path.is_file():
        return  # nothing was compiled (a pure install, or a checkout run from PYTHONPATH)
    try:
        manifest: dict[str, str] = json.loads(manifest_path.read_text())
    except (OSError, ValueError):
        manifest = {m: "" for m in COMPILED}  # unreadable: trust no extension
    changed = stale(manifest)
    if changed:
        sys.stderr.write(
            f"platoon: {', '.join(changed)} changed since it was compiled: running every "
            "compiled module from its source (pip install -e . compiles them again)\n"
        )
    if changed or os.environ.get("PLATOON_PURE"):
        sys.meta_path.insert(0, _FromSource(set(manifest)))
