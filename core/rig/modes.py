"""The solve modes of a bone (or a marker set's segment): the one definition of each.

Every place that knows the modes reads them from here: the marker-set reader
(:mod:`core.rig.markerset`: which modes a segment may use and the least markers each
needs), the mapping's check (:mod:`core.rig.mapping`: the least and most markers, the
extra keys), the solver (:mod:`core.rig.solve`: which bones are solved from their markers
alone) and the add-on's Rig panel (the items of its solve-mode menu).

* ``rigid``: at least 3 markers, a rigid fit (Kabsch); solved from its markers alone.
* ``aim``: 1 or 2 markers and a ``roll`` marker; aims along the markers (from the bone's
  head with one), the roll marker sets the rotation about the aim line; with two markers
  solved from them alone. Mappings only.
* ``hinge``: 1 marker and an ``axis``: rotation about a local axis of the bone.
* ``interpolate``: no markers, ``between`` two bones: the chain between them shares one
  joint rotation.
* ``fixed``: no markers: at rest relative to the parent.

(a marker set's ``hinge`` segment needs at least one marker and may carry more, and its
``interpolate`` and ``fixed`` segments may carry markers: the labelling uses them.)
"""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import InputError

__all__ = ["AXES", "SolveMode", "SOLVE_MODES", "MARKERSET_MODES", "solve_mode", "enum_items"]

AXES = ("X", "Y", "Z")
"""The local axes a hinge may turn about."""


@dataclass(frozen=True)
class SolveMode:
    """How a bone follows the markers.

    Attributes
    ----------
    name : str
        The value of ``solve = ...`` in the files.
    label, description : str
        For menus (the Rig panel).
    least : int
        The least number of markers the mode takes.
    most : int or None
        The most markers a mapping's bone may name (None: no limit).
    needs : tuple of str
        The extra keys the mode needs: ``"roll"`` (a neighbour marker), ``"axis"`` (one of
        :data:`AXES`), ``"between"`` (an ancestor and a descendant-or-self bone).
    in_markerset : bool
        Whether a marker set's segment may use the mode.
    alone : int or None
        A bone with at least this many markers is solved from them alone (without its
        parent's pose); None: never.
    """

    name: str
    label: str
    description: str
    least: int
    most: int | None
    needs: tuple[str, ...] = ()
    in_markerset: bool = True
    alone: int | None = None

    def takes(self, count: int) -> bool:
        """Whether a mapping's bone may name ``count`` markers."""
        return count >= self.least and (self.most is None or count <= self.most)

    @property
    def count_text(self) -> str:
        """The markers it takes, in words: "at least 3", "1 or 2", "1", "0"."""
        if self.most is None:
            return f"at least {self.least}"
        if self.most == self.least:
            return f"{self.least}"
        return f"{self.least} or {self.most}"

    def solved_alone(self, count: int) -> bool:
        """Whether a bone with ``count`` markers is solved from them without its parent."""
        return self.alone is not None and count >= self.alone


SOLVE_MODES: dict[str, SolveMode] = {m.name: m for m in (
    SolveMode("rigid", "Rigid", "Three or more markers: a rigid fit", 3, None, alone=3),
    SolveMode("aim", "Aim", "Aim at one marker from the head, or from a first to a second; "
              "roll from a neighbour", 1, 2, ("roll",), in_markerset=False, alone=2),
    SolveMode("hinge", "Hinge", "One marker: rotation about a local axis", 1, 1, ("axis",)),
    SolveMode("interpolate", "Interpolate", "No markers: share the rotation between two bones",
              0, 0, ("between",)),
    SolveMode("fixed", "Fixed", "No markers: stay at rest relative to the parent", 0, 0),
)}
"""Every solve mode by name, in the order the menus and messages list them."""

MARKERSET_MODES: tuple[str, ...] = tuple(n for n, m in SOLVE_MODES.items() if m.in_markerset)
"""The modes a marker set's segment may use."""


def solve_mode(name, *, subject: str, error=InputError, markerset: bool = False) -> SolveMode:
    """The mode called ``name``.

    Parameters
    ----------
    name : str
    subject : str
        What has the mode, for the message (e.g. ``"bone 'pelvis'"``).
    error : type
        The exception to raise (the file readers raise FileFormatError).
    markerset : bool
        Only the modes a marker set may use.

    Raises
    ------
    error
        ``"{subject} has solve = 'x'; use one of rigid, ..."``.
    """
    names = MARKERSET_MODES if markerset else tuple(SOLVE_MODES)
    if name not in names:
        raise error(f"{subject} has solve = {name!r}; use one of {', '.join(names)}")
    return SOLVE_MODES[name]


def enum_items() -> list[tuple[str, str, str]]:
    """``(name, label, description)`` of every mode: the items of a Blender EnumProperty."""
    return [(m.name, m.label, m.description) for m in SOLVE_MODES.values()]
