"""Checking outputs on disk against budgets: what a job type's and a map type's ``verify`` are given
(``VerifyContext``), and the comparison of metrics with budgets. Shared by ``baker verify``,
``baker run --verify`` and the tests; the checks themselves live with their map and job types.

Everything works from the files on disk (the outputs, report.json) and the job's input meshes,
so a bake can be checked without re-baking it.
"""

from functools import cached_property
from pathlib import Path

import numpy as np

from baker.errors import BakerError
from baker.io.gltf import read_glb
from baker.io.images import read_image, read_metadata, write_image
from baker.io.mesh import load_meshes
from baker.groups import group_caster, match_groups
from baker.mesh import weld


def compare(metrics, budgets, *, map_name):
    """[{map, metric, value, budget, passed}] for every budget whose metric was measured."""
    checks = []
    for metric, budget in budgets.items():
        if metric in metrics:
            value = metrics[metric]
            checks.append({"map": map_name, "metric": metric, "value": value, "budget": budget,
                           "passed": bool(np.isfinite(value) and value <= budget)})
    return checks


def rebake_noise(stored, rebaked, covered, fmt):
    """A stochastic map's noise from its stored image and a re-bake with seed + 1 quantised as the
    stored one was (``fmt`` png8 or png16): the RMS of their difference over the covered texels,
    over sqrt(2) (two independent estimates), 0 with nothing covered."""
    step = 1.0 / (255.0 if fmt == "png8" else 65535.0)
    difference = (stored - np.round(rebaked / step) * step)[covered]
    return float(np.sqrt(np.mean(difference ** 2) / 2.0)) if len(difference) else 0.0


class VerifyContext:
    """One job's outputs and inputs, read on first use, and the verify result being built.

    job, base_dir (the config's folder), out_dir (the job's), report (its report.json), result
    ({passed, checks, metrics, images, errors, notes?}); shading: for bake jobs, the high-poly
    shading of the bake's projections (baker.mesh.Shading, set by the job type); ray_distances: for
    bake jobs, the projection's (front, back) as the bake resolved them (numbers, or per low face
    with bake groups' ray overrides; set by the job type); rays: for bake jobs, how verify's re-bakes
    project (baker.projection.project's front, back, cage_positions, cage_faces, rule: the bake's
    distances by its ray rule, no cage: the GLB does not keep the map back to a cage's vertices).
    """

    def __init__(self, job, *, base_dir: Path, out_dir: Path, report: dict, result: dict):
        self.job, self.base_dir, self.out_dir, self.report, self.result = job, Path(base_dir), Path(out_dir), report, result
        self.shading = None
        self.ray_distances = None
        self.rays = None
        self._covered = {}

    # ------------------------------------------------------------------------------- what is checked
    def read_map(self, name, stem=None):
        """(pixels (H, W, C) float32, metadata dict) of the output report.json lists as ``name``
        (of a map of several files, its file ``stem``)."""
        file = self.report["outputs"].get(name)
        if stem is not None:
            file = file.get(stem) if isinstance(file, dict) else None
        if file is None:
            raise BakerError(f"{self.job.name}: report.json lists no {name} map output{'' if stem is None else ' ' + stem}")
        return read_image(self.out_dir / file), read_metadata(self.out_dir / file)

    @cached_property
    def low(self) -> dict:
        """The baked mesh.glb as arrays (baker.io.gltf.read_glb)."""
        return read_glb(self.out_dir / self.report["outputs"].get("mesh", "mesh.glb"))

    @cached_property
    def target_loaded(self):
        """What the bake projected from, as loaded (before welding: the file's normals kept): the
        high-poly input, else the low-poly input; with bake groups with its parts (their face
        order, as the bake loads it)."""
        files = self.job.mesh_files("high") or self.job.mesh_files("low")
        return load_meshes([self.base_dir / path for path in files], parts=self._grouped)

    @property
    def _grouped(self):
        groups = getattr(self.job, "groups", None)
        return groups is not None and groups.match != "none"

    @cached_property
    def groups(self):
        """The bake groups as the bake matched them (baker.groups.GroupMatch: ``low`` over
        mesh.glb's faces, ``high`` over ``high``'s), or None without bake groups."""
        if not self._grouped:
            return None
        low = load_meshes([self.base_dir / path for path in self.job.mesh_files("low")], parts=True)
        high = self.target_loaded
        return match_groups(low.part, low.part_names, high.part, high.part_names, self.job.groups)

    @cached_property
    def group_caster(self):
        """With bake groups, the Embree scenes of ``high`` per group (baker.groups.group_caster); else None."""
        return None if self.groups is None else group_caster(self.high, self.groups)

    @cached_property
    def high(self):
        """The high-poly input, welded as the bake welds it; None when the job has none."""
        return weld(self.target_loaded) if self.job.mesh_files("high") else None

    @cached_property
    def high_mesh(self):
        """What the bake projected from, welded: the high-poly, else the low-poly input."""
        return weld(self.target_loaded)

    def covered(self, shape):
        """(H, W) bool: the texels whose centre mesh.glb's UVs cover, at map size ``shape``."""
        from baker.texels import coverage_mask  # numba: off the `baker schema` / `baker --help` path

        key = tuple(shape)
        if key not in self._covered:
            self._covered[key] = coverage_mask(self.low["uv"], self.low["faces"], *key)
        return self._covered[key]

    # ------------------------------------------------------------------------------- what is found
    def check(self, name, metrics, budgets, *, record=True):
        """Compare ``metrics`` with ``budgets`` (a pydantic model) as checks of ``name``; with
        ``record`` they also go into the result's metrics under ``name``."""
        if record:
            self.result["metrics"][name] = metrics
        self.result["checks"] += compare(metrics, budgets.model_dump(), map_name=name)

    def add_view(self, name, view, kind, pixels):
        """A re-render image for the report: verify/<name>_<view>_<kind>.png (8-bit)."""
        path = f"verify/{name}_{view}_{kind}.png"
        write_image(self.out_dir / path, pixels, fmt="png8", colour="srgb")  # a display image
        self.result["images"].setdefault(name, {}).setdefault(view, {})[kind] = path

    def note(self, text):
        self.result.setdefault("notes", []).append(text)
