"""Which YCB-Video classes (1-based ids) are scored with ADD-S in the ADD(-S) column."""
from __future__ import annotations

POSECNN_SYMMETRIC = frozenset({13, 16, 19, 20, 21})
"""PoseCNN / PVNet / DeepIM / CosyPose: bowl, wood block, large clamp, extra large clamp, foam brick."""

BOP_SYMMETRIC = frozenset({1, 13, 14, 16, 18, 19, 20, 21})
"""bop_toolkit's set: the PoseCNN set plus master chef can, mug and large marker."""

SYMMETRIC_SETS = {"posecnn": POSECNN_SYMMETRIC, "bop": BOP_SYMMETRIC}


def symmetric_set(name: str) -> frozenset[int]:
    """The symmetric class ids named ``"posecnn"`` or ``"bop"`` (case-insensitive)."""
    key = str(name).strip().lower()
    if key not in SYMMETRIC_SETS:
        raise ValueError(f"unknown symmetric set {name!r}; choose one of {sorted(SYMMETRIC_SETS)}")
    return SYMMETRIC_SETS[key]
