"""Builds platoon (metadata in pyproject.toml), compiling ``platoon.native.COMPILED`` with mypyc.

Compiling needs a C compiler and Python's headers (a new machine of this project's kind has
both). Without them, or when mypyc fails, the package installs as pure Python with one warning;
``PLATOON_PURE=1`` skips the compile. What was compiled is recorded in
``platoon/_compiled.json`` (the source hashes ``platoon/native.py`` checks at import).
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any

from setuptools import setup
from setuptools.command.build_ext import build_ext

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from platoon import native  # noqa: E402  (the module list, importable without dependencies)

MANIFEST = HERE / "platoon" / "_compiled.json"


def _warn(why: str) -> None:
    sys.stderr.write(f"platoon: installing without compiled modules ({why})\n")


class _OptionalBuildExt(build_ext):  # type: ignore[misc]
    """A failed compile leaves the pure-Python package (and no manifest), not a failed install."""

    def run(self) -> None:
        try:
            super().run()
        except Exception as exc:  # (any compiler or linker failure)
            _warn(f"build_ext: {exc}")
            MANIFEST.unlink(missing_ok=True)
            for ext in self.extensions:
                out = Path(self.get_ext_fullpath(ext.name))
                out.unlink(missing_ok=True)


def _ext_modules() -> list[Any]:
    MANIFEST.unlink(missing_ok=True)
    if os.environ.get("PLATOON_PURE"):
        return []
    sources = [native.source_of(m) for m in native.COMPILED]
    try:
        from mypyc.build import mypycify

        # mypy type-checks the modules in the build's own environment, where the project's
        # dependencies are not installed: their types are Any there, which the compiled
        # modules' float arithmetic does not touch.
        exts = mypycify(
            [
                "--ignore-missing-imports",
                "--allow-subclassing-any",
                "--follow-imports=silent",
                *(str(s.relative_to(HERE)) for s in sources),
            ],
            opt_level="3",
        )
    except BaseException as exc:  # (mypy exits on a type error: SystemExit)
        _warn(f"mypyc: {exc!r}")
        return []
    MANIFEST.write_text(
        json.dumps({m: native.digest(s) for m, s in zip(native.COMPILED, sources, strict=True)})
    )
    return list(exts)


setup(ext_modules=_ext_modules(), cmdclass={"build_ext": _OptionalBuildExt})
