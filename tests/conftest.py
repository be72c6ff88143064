"""Suite-wide pytest settings.

Test files with more ``slow`` tests run first. ``make test`` hands whole files to two pytest-xdist
processes in collection order; a long file collected last keeps one process busy while the other
has nothing left to do (the suite's longest files take 1.5-5 min). Starting with them is the
longest-first rule for splitting work between processes. The order within a file is kept.
"""

from __future__ import annotations

from collections import Counter

import pytest


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    slow = Counter(item.path for item in items if item.get_closest_marker("slow") is not None)
    # A stable sort: files by their number of slow tests, most first; each file's tests (and the
    # files with none) in their own order.
    items.sort(key=lambda item: -slow[item.path])
