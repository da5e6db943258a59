"""Suite-wide test configuration.

Tests marked ``hardware`` need the real robot (CAN bus up, motors powered): they run only with
``REHAB_HARDWARE=1`` and are reported as skipped, with that reason, everywhere else.
"""

from __future__ import annotations

import os

import pytest


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if os.environ.get("REHAB_HARDWARE") == "1":
        return
    skip = pytest.mark.skip(reason="needs the real robot: set REHAB_HARDWARE=1 on the Pi")
    for item in items:
        if item.get_closest_marker("hardware") is not None:
            item.add_marker(skip)
