"""Strict field types shared by the scenario schema and the controllers' settings tables.

They sit below every layer (like ``so3`` and ``errors``): a controller module defines its
own ``[controller.<kind>]`` settings model with them (iap.control.registry), and the
schema, a layer above the controllers, builds its ``[controller]`` section from the
registry.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, Strict

#: Largest magnitude of any number in a scenario: beyond it the physics and the solvers
#: overflow (1e308 values), and no platform of this kind comes near it.
MAX_ABS = 1.0e6

# Strict numbers: an int or a float (not a bool, not a string), finite, |x| <= MAX_ABS.
Number = Annotated[float, Strict(), Field(ge=-MAX_ABS, le=MAX_ABS)]
StrictBool = Annotated[bool, Strict()]
PositiveFloat = Annotated[float, Strict(), Field(gt=0.0, le=MAX_ABS)]
NonNegFloat = Annotated[float, Strict(), Field(ge=0.0, le=MAX_ABS)]


class StrictModel(BaseModel):
    """Unknown fields are errors; NaN and infinities are rejected everywhere."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)
