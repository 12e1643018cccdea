"""Named slices of a flat parameter vector (what a generated solver takes as ``p``)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class ParamLayout:
    """Ordered named blocks; ``pack`` builds the vector, ``sym`` the CasADi symbols."""

    blocks: list[tuple[str, int]] = field(default_factory=list)

    def add(self, name: str, size: int) -> ParamLayout:
        self.blocks.append((name, size))
        return self

    @property
    def size(self) -> int:
        return sum(s for _, s in self.blocks)

    def slices(self) -> dict[str, slice]:
        out, i = {}, 0
        for name, s in self.blocks:
            out[name] = slice(i, i + s)
            i += s
        return out

    def split(self, p) -> dict:
        """Split a flat vector or CasADi symbol into its named blocks."""
        return {name: p[sl] for name, sl in self.slices().items()}

    def pack(self, **values) -> np.ndarray:
        """The flat vector from named values (each flattened row-major); all required."""
        out = np.empty(self.size)
        sl = self.slices()
        missing = set(sl) - set(values)
        if missing:
            raise KeyError(f"parameter blocks missing: {sorted(missing)}")
        for name, s in sl.items():
            v = np.ravel(np.asarray(values[name], dtype=float))
            if v.size != s.stop - s.start:
                raise ValueError(f"parameter block {name!r}: expected {s.stop - s.start} values")
            out[s] = v
        return out
