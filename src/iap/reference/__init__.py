"""The reference layer: what the outer controllers track, below iap.control.

:class:`ReferenceSource` (``at(t)``, ``preview(t, ahead)``) with the scenario's target
(:func:`reference_from_scenario`: :class:`Constant`, :class:`Waypoints`,
:class:`FigureEight`) and the wrapper that lets a ground station or a controlled descent
replace it (:class:`Overridden` with a :class:`TargetOverride`). Imports nothing of
iap above numpy, scipy and iap.so3.
"""

from iap.reference.base import Reference, ReferenceSource, extrapolate
from iap.reference.override import Overridden, TargetOverride
from iap.reference.trajectory import (
    Constant,
    FigureEight,
    Waypoints,
    reference_from_scenario,
)

__all__ = [
    "Constant",
    "FigureEight",
    "Overridden",
    "Reference",
    "ReferenceSource",
    "TargetOverride",
    "Waypoints",
    "extrapolate",
    "reference_from_scenario",
]
