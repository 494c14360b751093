"""What a test does when a system tool or library it needs is missing: skip, saying how to get it, or fail where
``REBCOSIM_REQUIRE_SYSTEM_LIBS`` is set (.ci/run sets it, and installs them)."""

import os

import pytest

#: set (to anything but "" or "0") by .ci/run: a test whose system library is missing fails instead of skipping
REQUIRE_SYSTEM_LIBS = "REBCOSIM_REQUIRE_SYSTEM_LIBS"


def skip_or_require(reason: str) -> None:
    """Skip the test for a missing system tool or library (``reason`` says how to get it), or fail where
    ``REBCOSIM_REQUIRE_SYSTEM_LIBS`` (.ci/run, which installs them) requires it."""
    if os.environ.get(REQUIRE_SYSTEM_LIBS, "") not in ("", "0"):
        pytest.fail(f"{reason} ({REQUIRE_SYSTEM_LIBS} is set: this test must run here)", pytrace=False)
    pytest.skip(reason)
