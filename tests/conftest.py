"""Shared test configuration.

Hypothesis' per-example deadline (200 ms) measures wall time, which a loaded 2-core
machine (other jobs, a batch run) exceeds now and then for reasons that are not the
code's: the suite must pass there, so the deadline is off; speed is measured in
benchmarks/.
"""

from hypothesis import settings

settings.register_profile("patrol", deadline=None)
settings.load_profile("patrol")
