"""Which YCB-Video classes (1-based ids) are scored with ADD-S in the ADD(-S) column."""

from __future__ import annotations

from data_manifests import symmetric_classes

POSECNN_SYMMETRIC = symmetric_classes("posecnn")
"""PoseCNN / PVNet / DeepIM / CosyPose: bowl, wood block, large clamp, extra large clamp, foam brick
(``data_manifests/ycbv_test.json``, the sets' one home)."""

BOP_SYMMETRIC = symmetric_classes("bop")
"""bop_toolkit's set: the PoseCNN set plus master chef can, mug and large marker."""

SYMMETRIC_SETS = {"posecnn": POSECNN_SYMMETRIC, "bop": BOP_SYMMETRIC}


def symmetric_set(name: str) -> frozenset[int]:
    """The symmetric class ids named ``"posecnn"`` or ``"bop"`` (case-insensitive)."""
    key = str(name).strip().lower()
    if key not in SYMMETRIC_SETS:
        raise ValueError(f"unknown symmetric set {name!r}; choose one of {sorted(SYMMETRIC_SETS)}")
    return SYMMETRIC_SETS[key]
