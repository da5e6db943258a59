"""Suite-wide test configuration.

Tests marked ``hardware`` need the real robot (CAN bus up, motors powered): they run only with
``REHAB_HARDWARE=1`` and are reported as skipped, with that reason, everywhere else.

Garbage collection: the suite's one process ends up with ~1 million objects (hypothesis,
schemathesis, a hundred apps), and a full collection of them held the interpreter for up to a
second (measured 0.4 s at 730 000 objects): long enough for a service under test to miss the
control process's 1 s heartbeat watchdog. So at each test module's start, everything is
collected and frozen (``gc.freeze``, as the service and the control process do after their
start-up); collections during the module scan only what it made.
"""

from __future__ import annotations

import gc
import os

import pytest


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if os.environ.get("REHAB_HARDWARE") == "1":
        return
    skip = pytest.mark.skip(reason="needs the real robot: set REHAB_HARDWARE=1 on the Pi")
    for item in items:
        if item.get_closest_marker("hardware") is not None:
            item.add_marker(skip)


_module_frozen: list[str] = [""]


def pytest_runtest_setup(item: pytest.Item) -> None:
    module = item.nodeid.split("::", 1)[0]
    if module != _module_frozen[0]:
        _module_frozen[0] = module
        # The previous module's objects were made after the last freeze: its garbage (its
        # apps, torn down with its fixtures) is collected here, before the rest is frozen.
        gc.collect()
        gc.freeze()
