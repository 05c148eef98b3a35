from pathlib import Path

import pytest

from vesuspend import DATA


@pytest.fixture(scope="session")
def reference_dir() -> Path:
    """vesuspend/data: the seed's tables and other published data, each citing its source."""
    return DATA
