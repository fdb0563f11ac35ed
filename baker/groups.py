"""Bake groups: the parts of a multi-part low- and high-poly paired by name, so that a low-poly
part's projection rays see only its own group's high-poly parts (baker.raycast.GroupedCaster).

A part's group is its name up to the first place its side's suffix ends the name or is followed by
a character that is not a letter or digit: with the suffixes ``_low`` / ``_high``, ``barrel_low``,
``barrel_high``, ``barrel_high_1``, ``barrel_high_bolt`` and ``barrel_high.001`` are all in group
``barrel``; ``barrel_highlight_high`` is in ``barrel_highlight``. A name without its suffix is its
own group name. A group with parts on one side only is unmatched: its low parts' rays hit nothing.
"""

import re
from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from baker.errors import BakerError
from baker.options import Distance, Strict


class Groups(Strict):
    """How the parts (glTF/GLB scene nodes, OBJ ``o`` objects and ``g`` groups) of the low- and
    high-poly bake: ``none`` = as one mesh (every ray sees every high-poly part); ``name`` = paired
    by name, each low part's rays seeing only its group's high parts."""

    match: Literal["none", "name"] = Field("none", description=(
        "none: one mesh, every ray sees the whole high-poly; name: parts paired by name (barrel_low with "
        "barrel_high, barrel_high_1, barrel_high_bolt ...), each low part's rays see only its own group's high parts."))
    low_suffix: str = Field("_low", min_length=1, description="Suffix that ends a low-poly part's group name.")
    high_suffix: str = Field("_high", min_length=1, description="Suffix that ends a high-poly part's group name.")
    overrides: dict[str, "GroupOverride"] = Field(default_factory=dict, description=(
        "Per group name, its own ray distances, cage and high-poly shading: "
        "{barrel: {ray: {front: 1%}, cage: barrel_cage.obj, high_normals: face}}."))

    @model_validator(mode="after")
    def _overrides_need_names(self):
        if self.overrides and self.match == "none":
            raise ValueError("overrides: name groups; set match: name")
        return self


class GroupRay(Strict):
    """A group's own projection ray distances (mesh units, or % of the whole high-poly's diagonal);
    unset: the job's ray.front / ray.back."""

    front: Distance | None = Field(None, description="Distance outside the group's low parts the rays start from.")
    back: Distance | None = Field(None, description="Distance inside the group's low parts the rays reach.")


class GroupOverride(Strict):
    """What one bake group bakes differently from the job."""

    ray: GroupRay = GroupRay()
    cage: str | None = Field(None, description=(
        "A cage mesh of the group's low parts (their faces in the low-poly's order, their vertices in its order: "
        "the part exported alone), relative to the YAML file: the group's rays start from it, as from the job's "
        "cage; the other groups keep the job's cage or ray rule."))
    high_normals: Literal["file", "smooth", "face"] | None = Field(None, description=(
        "The group's high-poly shading normals (as maps.normal.high_normals); unset: the job's."))


Groups.model_rebuild()


@dataclass(frozen=True)
class GroupMatch:
    """names: the groups, sorted; low, high: (F,) int32 each low / high face's group index into
    names (-1: a part of an unmatched group); unmatched_low, unmatched_high: the part names of the
    groups with parts on one side only."""

    names: tuple
    low: np.ndarray
    high: np.ndarray
    unmatched_low: tuple
    unmatched_high: tuple

    @property
    def unmatched_parts(self) -> int:
        return len(self.unmatched_low) + len(self.unmatched_high)


def group_name(part, suffix):
    """The group of a part called ``part`` (see the module docstring)."""
    found = re.search(re.escape(suffix) + r"(?=$|[^A-Za-z0-9])", part)
    return part[:found.start()] if found else part


def match_groups(low_part, low_names, high_part, high_names, options: Groups) -> GroupMatch:
    """Pair the low-poly's parts with the high-poly's by group name.

    low_part : (F,) int64 each low face's part, an index into low_names; high_part likewise.
    Returns a GroupMatch; the groups are the names present on both sides.
    """
    low_groups = [group_name(name, options.low_suffix) for name in low_names]
    high_groups = [group_name(name, options.high_suffix) for name in high_names]
    matched = sorted(set(low_groups) & set(high_groups))
    index = {name: i for i, name in enumerate(matched)}
    low_of_part = np.array([index.get(g, -1) for g in low_groups], np.int32)
    high_of_part = np.array([index.get(g, -1) for g in high_groups], np.int32)
    return GroupMatch(
        names=tuple(matched),
        low=low_of_part[low_part], high=high_of_part[high_part],
        unmatched_low=tuple(n for n, g in zip(low_names, low_groups) if g not in index),
        unmatched_high=tuple(n for n, g in zip(high_names, high_groups) if g not in index))


def check_overrides(options: Groups, match: GroupMatch):
    """A BakerError naming an override whose group the parts do not have."""
    for name in options.overrides:
        if name not in match.names:
            raise BakerError(f"groups.overrides.{name}: no bake group of that name (groups: {', '.join(match.names) or 'none'})")


def group_cages(options: Groups, match: GroupMatch | None, low, paths, cage=None):
    """The projection's cage with bake groups' cage overrides, over ``low``'s vertices (the low-poly
    as loaded, faces in match.low's order): (positions (V, 3) float64, caged (F,) bool the low faces
    whose rays start from a cage, or None: every face's). positions: the job's ``cage`` (V, 3)
    where given, else low's own positions, with each overriding group's vertices from its cage file
    (``paths`` {group name: path}). Without cage overrides: (cage, None).

    A group's cage must have its low faces' topology: the vertices its faces use, in low's order,
    and those faces in low's order over them (the group's low parts exported alone). Raises
    MeshError naming the file otherwise, or where a vertex of the group is shared with another
    group's faces (a cage moves it for both)."""
    from baker.errors import MeshError
    from baker.io.mesh import load_mesh

    named = {name: o.cage for name, o in options.overrides.items() if o.cage is not None}
    if match is None or not named:
        return cage, None
    positions = np.array(low.positions if cage is None else cage, np.float64)
    caged = np.full(len(low.faces), cage is not None)
    for name in sorted(named):  # a loop over groups: a handful
        path = paths[name]
        faces = match.low == match.names.index(name)
        used = np.unique(low.faces[faces])
        if np.isin(low.faces[~faces], used).any():
            raise MeshError(f"groups.overrides.{name}.cage: {path}: the group's low-poly vertices are shared with "
                            "other groups' faces; a cage cannot move them for one group only")
        own = load_mesh(path)
        expected = np.searchsorted(used, low.faces[faces])
        if len(own.positions) != len(used) or not np.array_equal(own.faces, expected):
            raise MeshError(f"groups.overrides.{name}.cage: {path}: the cage must have the topology of group "
                            f"{name}'s low parts ({len(used)} vertices, {int(faces.sum())} faces in the same order); "
                            f"it has {len(own.positions)} vertices, {len(own.faces)} faces")
        positions[used] = own.positions
        caged |= faces
    return positions, None if caged.all() else caged


def hit_groups(hit_face, match: GroupMatch | None):
    """Each texel's bake group from its projection hit: (H, W) int32 from hit_face (H, W) (-1: no
    hit, then -1), or None without bake groups."""
    if match is None:
        return None
    return np.where(hit_face >= 0, match.high[np.maximum(hit_face, 0)], -1).astype(np.int32)


def ray_distances(options: Groups, match: GroupMatch | None, front, back, diagonal):
    """The projection's front and back: the job's numbers, or with ray overrides (F,) float64 per
    low face, each group's own (Distance resolved on ``diagonal``) or the job's."""
    if match is None or not any(o.ray.front or o.ray.back for o in options.overrides.values()):
        return front, back
    fronts, backs = np.full(len(match.low), float(front)), np.full(len(match.low), float(back))
    for name, override in options.overrides.items():
        faces = match.low == match.names.index(name)
        if override.ray.front is not None:
            fronts[faces] = override.ray.front.resolve(diagonal)
        if override.ray.back is not None:
            backs[faces] = override.ray.back.resolve(diagonal)
    return fronts, backs


def group_shading(mesh, default, options: Groups, match: GroupMatch | None, sharp_angle=None):
    """The high-poly's shading (baker.mesh.Shading of ``mesh`` as loaded) with each group's own
    high_normals where an override sets one: per face the chosen shading's corner normals (face
    normals for 'face'), one row per corner; ``default`` itself without such overrides."""
    from baker.mesh import Shading, face_normals, shading

    chosen = {name: o.high_normals for name, o in options.overrides.items() if o.high_normals is not None}
    if match is None or not chosen:
        return default

    def corners(s):
        if s.normals is None:
            return np.repeat(face_normals(mesh.positions, mesh.faces)[:, None].astype(np.float32), 3, axis=1)
        return s.corners

    table = corners(default).copy()
    for name, normals in chosen.items():
        faces = match.high == match.names.index(name)
        table[faces] = corners(shading(mesh, normals, sharp_angle))[faces]
    labels = ", ".join(f"{name}: {normals}" for name, normals in sorted(chosen.items()))
    return Shading(table.reshape(-1, 3), np.arange(3 * len(mesh.faces)).reshape(-1, 3), f"{default.label} ({labels})")


def group_caster(mesh, match: GroupMatch):
    """The projection's Embree scenes for bake groups (baker.raycast.GroupedCaster): one per group
    over its faces of ``mesh`` (the high-poly, faces in match.high's order), the unmatched faces in
    one more, which no ray is cast into."""
    from baker.raycast import GroupedCaster  # numba kernels: off the config-loading path

    count = len(match.names)
    return GroupedCaster(mesh.positions, mesh.faces, np.where(match.high < 0, count, match.high), count=count + 1)


class GroupBudgets(Strict):
    """Budgets of the bake groups (``groups.match: name``)."""

    unmatched_parts: int = Field(0, ge=0, description=(
        "Low-poly parts without a high-poly part of their group (their rays hit nothing), plus high-poly parts without a low."))
