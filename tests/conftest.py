"""pytest hooks and fixtures only; the shared builders and helpers are in fixtures.py."""

import pytest

from fixtures import arrays, grid, write_obj


@pytest.fixture
def grid_obj(tmp_path):
    return write_obj(tmp_path / "grid.obj", *arrays(grid()))
