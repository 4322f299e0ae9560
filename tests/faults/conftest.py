"""Fault tests: real loss and partitions (nftables in network namespaces); root only."""

from __future__ import annotations

import pytest

from _netns import unavailable

_why_not = unavailable()


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    if _why_not is None:
        return
    for item in items:
        if "tests/faults/" in str(item.path):
            item.add_marker(pytest.mark.skip(reason=f"fault tests: {_why_not}"))
