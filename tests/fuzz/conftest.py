"""The fuzz tests' hypothesis profiles (registered in fuzz_profiles, selected by the
HYPOTHESIS_PROFILE environment variable: ``default`` or ``long``)."""

from fuzz_profiles import PROFILE


def pytest_report_header(config):
    return f"tests/fuzz hypothesis profile: {PROFILE} (HYPOTHESIS_PROFILE=default|long)"
