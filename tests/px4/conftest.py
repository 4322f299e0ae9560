"""Tests against real PX4 SITL (SIH): marked ``px4``, skipped unless SWARMLINK_PX4_SITL names a build.

``SWARMLINK_PX4_SITL=DIR`` is a PX4 SITL build folder (``bin/px4`` and ``etc``, as ``make
px4_sitl_default`` leaves ``build/px4_sitl_default``); ``.ci/run`` sets it to the machine's
shared PX4 SITL build when there is one. Unset, or not a build, every test in this folder skips
with the reason. Booting and stopping PX4 lives in ``_px4.py``; the fixture here only records
what it started so that teardown stops every process group of it, whatever the test did.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from _px4 import INSTANCES, Px4Vehicle, find_build, start_px4, stop_px4  # noqa: E402

from swarmlink.geo import GeodeticPoint  # noqa: E402

_HERE = Path(__file__).parent


@pytest.hookimpl(tryfirst=True)  # before ``-m`` selection, so ``-m "not px4"`` sees the mark
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    # This hook sees the whole session's items, not only this folder's.
    mine = [item for item in items if _HERE in Path(item.path).parents]
    if not mine:
        return
    build, reason = find_build()
    for item in mine:
        item.add_marker(pytest.mark.px4)
        if build is None:
            item.add_marker(pytest.mark.skip(reason=reason))


@pytest.fixture
def px4_vehicle(tmp_path: Path) -> Iterator[Callable[..., Px4Vehicle]]:
    """Boots PX4 SITL SIH instances: ``px4_vehicle(home, origin, instance=5)``.

    Each booted instance is on the ground at ``home`` (lat, lon, alt AMSL), with its run
    folder ``tmp_path/run-K``: PX4's working folder ``px4-K``, its console ``px4-K.out``, SIH's
    truth about ``origin`` in ``truth.jsonl``; it returns once the instance is ready to arm.
    Teardown stops every instance's process group and fails if any of it is left.
    """
    build, reason = find_build()
    if build is None:
        pytest.skip(reason)
    started: list[Px4Vehicle] = []

    def boot(home: GeodeticPoint, origin: GeodeticPoint, instance: int = INSTANCES[0]) -> Px4Vehicle:
        assert build is not None
        return start_px4(build, instance, home, origin, tmp_path / f"run-{instance}", started)

    try:
        yield boot
    finally:
        left = []
        for vehicle in started:  # each one, even if stopping another went wrong
            try:
                what = stop_px4(vehicle)
            except Exception as exc:  # noqa: BLE001 - reported below, after the others stop
                what = f"stopping PX4 instance {vehicle.instance}: {type(exc).__name__}: {exc}"
            if what is not None:
                left.append(what)
    if left:
        pytest.fail("; ".join(left), pytrace=False)
