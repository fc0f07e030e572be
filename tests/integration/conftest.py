import pytest

from tests.integration.fleetproc import LiveFleet


@pytest.fixture
def live(tmp_path):
    fleets: list[LiveFleet] = []

    def make(**kw) -> LiveFleet:
        f = LiveFleet(tmp_path, **kw)
        fleets.append(f)
        return f

    yield make
    for f in fleets:
        f.close()
