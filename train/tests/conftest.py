import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


@pytest.fixture(scope="session")
def fourd_bin():
    """The fourd binary the README's test command builds (FOURD_BIN)."""
    from fourd_torch.golden import fourd_bin

    return fourd_bin()


@pytest.fixture(scope="session")
def data_dir():
    from fourd_torch.golden import data_dir

    d = data_dir()
    if not (d / "semantickitti").is_dir():
        raise FileNotFoundError(f"{d}: no shared data (set FOURD_DATA)")
    return d
