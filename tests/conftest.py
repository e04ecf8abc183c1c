"""Shared test configuration.

Hypothesis' per-example deadline (200 ms) measures wall time, which a loaded 2-core
machine (other jobs, a batch run) exceeds now and then for reasons that are not the
code's: the suite must pass there, so the deadline is off; speed is measured in
benchmarks/.

A test marked ``patches_cores`` replaces a method of a class that the opt-in mypyc build
compiles (patrol.runtime.native: a compiled class's methods cannot be replaced); it is
skipped on such a build and runs on the pure one (CI).

The runs a test starts register on a folder of the test session's own
(``PATROL_RUNS_DIR``, patrol.runtime.runs), so a `patrol up` a developer has running on
the same machine is not "the only run" a test's `patrol op` would find.
"""

import os
import shutil
import tempfile

import pytest
from hypothesis import settings

from patrol.runtime import native

settings.register_profile("patrol", deadline=None)
settings.load_profile("patrol")


def pytest_configure(config: pytest.Config) -> None:
    os.environ["PATROL_RUNS_DIR"] = tempfile.mkdtemp(prefix="patrol-test-runs-")
    config.addinivalue_line(
        "markers", "patches_cores: replaces a method of a core class (pure build only)"
    )


def pytest_unconfigure(config: pytest.Config) -> None:
    shutil.rmtree(os.environ.pop("PATROL_RUNS_DIR", ""), ignore_errors=True)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if not native.compiled_modules():
        return
    skip = pytest.mark.skip(reason="patches a method of a mypyc-compiled class: pure build only")
    for item in items:
        if "patches_cores" in item.keywords:
            item.add_marker(skip)
