"""Shared fixtures: paths to the project's data and small meshes written on the fly."""

from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"
SAMPLES = ROOT / "sample_meshes"


def write_obj(path, positions, faces, uv=None):
    """A minimal OBJ writer for test inputs (1-based indices; ``uv`` shares the vertex indices)."""
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in np.asarray(positions, float)]
    if uv is not None:
        lines += [f"vt {u:.17g} {v:.17g}" for u, v in np.asarray(uv, float)]
        lines += [f"f {a + 1}/{a + 1} {b + 1}/{b + 1} {c + 1}/{c + 1}" for a, b, c in faces]
    else:
        lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    Path(path).write_text("\n".join(lines) + "\n")
    return Path(path)


def grid(n=8, size=1.0):
    """A flat n x n quad grid in the XY plane (normal +Z) with planar UVs u = x/size, v = y/size.

    Returns positions (V, 3), faces (F, 3), uv (V, 2).
    """
    ticks = np.linspace(0.0, size, n + 1)
    x, y = np.meshgrid(ticks, ticks, indexing="xy")
    positions = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    index = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = index[:-1, :-1].ravel(), index[:-1, 1:].ravel(), index[1:, 1:].ravel(), index[1:, :-1].ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return positions, faces, positions[:, :2] / size


@pytest.fixture
def grid_obj(tmp_path):
    positions, faces, uv = grid()
    return write_obj(tmp_path / "grid.obj", positions, faces, uv)
