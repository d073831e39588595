"""Example budgets of the fuzz tests: ``HYPOTHESIS_PROFILE=default`` (the normal test run) or
``long`` (>= 10^5 examples in total; see tests/fuzz/README.md).

The profiles apply to the tests in tests/fuzz only (through :func:`budget`); the global
hypothesis profile, which the other property tests of the suite use, is left alone.
"""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

PROFILE = os.environ.get("HYPOTHESIS_PROFILE", "default")
if PROFILE not in ("default", "long"):
    raise ValueError(
        f"HYPOTHESIS_PROFILE must be 'default' or 'long' for tests/fuzz, got {PROFILE!r}"
    )

_COMMON = {
    "deadline": None,
    "suppress_health_check": [
        HealthCheck.too_slow,
        HealthCheck.filter_too_much,
        HealthCheck.data_too_large,
    ],
    "print_blob": True,
}
settings.register_profile("fuzz-default", derandomize=True, database=None, **_COMMON)
# The long run explores new examples each time (seeded by --hypothesis-seed when given) and
# keeps failures in the example database (.hypothesis/, git-ignored) for the next run.
settings.register_profile("fuzz-long", derandomize=False, **_COMMON)


#: FUZZ_MAX_EXAMPLES=N runs every fuzz test with N examples (quick deeper runs by hand)
OVERRIDE = os.environ.get("FUZZ_MAX_EXAMPLES")


def budget(default: int, long: int) -> settings:
    """Settings of one fuzz test: ``default`` examples normally, ``long`` in the long run."""
    parent = settings.get_profile(f"fuzz-{PROFILE}")
    count = default if PROFILE == "default" else long
    if OVERRIDE:
        count = int(OVERRIDE)
    return settings(parent, max_examples=count)
