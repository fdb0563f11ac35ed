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
from pydantic import Field

from baker.options import Strict


class Groups(Strict):
    """How the parts (glTF/GLB scene nodes, OBJ ``o`` objects and ``g`` groups) of the low- and
    high-poly bake: ``none`` = as one mesh (every ray sees every high-poly part); ``name`` = paired
    by name, each low part's rays seeing only its group's high parts."""

    match: Literal["none", "name"] = Field("none", description=(
        "none: one mesh, every ray sees the whole high-poly; name: parts paired by name (barrel_low with "
        "barrel_high, barrel_high_1, barrel_high_bolt ...), each low part's rays see only its own group's high parts."))
    low_suffix: str = Field("_low", min_length=1, description="Suffix that ends a low-poly part's group name.")
    high_suffix: str = Field("_high", min_length=1, description="Suffix that ends a high-poly part's group name.")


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
