"""Opt-in mypyc build of the hot pure modules (patrol/runtime/native.py lists them).

``pip install -e .`` (the default, CI, the docker image) installs pure Python and never
needs a compiler. ``PATROL_MYPYC=1 pip install -e .`` compiles those modules with mypyc
(a C compiler and the Python headers needed); everything else in pyproject.toml.
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path
from types import ModuleType

from setuptools import setup

HERE = Path(__file__).resolve().parent
# the mypy whose mypyc compiles (the tested minor, as in the test extra)
MYPY = "mypy>=2.4,<2.5"


def _native() -> ModuleType:
    # by path: importing the package here would import its dependencies
    path = HERE / "patrol" / "runtime" / "native.py"
    spec = importlib.util.spec_from_file_location("_patrol_native", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


if os.environ.get("PATROL_MYPYC") == "1":
    try:
        from mypyc.build import mypycify
    except ImportError:
        # the build backend's first pass (get_requires_for_build_*): it installs
        # setup_requires into the isolated build environment, then runs this file again
        setup(setup_requires=[MYPY])
    else:
        native = _native()
        os.chdir(HERE)  # mypycify takes paths relative to the tree
        setup(
            setup_requires=[MYPY],
            ext_modules=mypycify(native.source_paths(), group_name=native.GROUP, opt_level="3"),
        )
else:
    setup()
