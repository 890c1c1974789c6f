"""The family registry of the procedural CAD catalog: which parametric families build each category.

Variant ``v`` of a category is built by family ``v mod len(families)`` with parameters drawn from
a generator seeded by (catalog seed, category, v), so a category's first variants are the same
in a small catalog and in a large one. docs/architecture.md explains why the catalog is procedural.
"""

from __future__ import annotations

from common.catalog import CATEGORIES
from sim.catalog.bathroom import BATHTUB_FAMILIES, TOILET_FAMILIES
from sim.catalog.beds import BED_FAMILIES
from sim.catalog.fixtures import DISPLAY_FAMILIES, LAMP_FAMILIES
from sim.catalog.household import PLANT_FAMILIES, TRASH_BIN_FAMILIES
from sim.catalog.seating import CHAIR_FAMILIES, SOFA_FAMILIES
from sim.catalog.shapes import Family
from sim.catalog.storage import BOOKSHELF_FAMILIES, CABINET_FAMILIES, NIGHTSTAND_FAMILIES
from sim.catalog.tables import DESK_FAMILIES, TABLE_FAMILIES

FAMILIES: dict[str, tuple[Family, ...]] = {
    "chair": CHAIR_FAMILIES,
    "table": TABLE_FAMILIES,
    "desk": DESK_FAMILIES,
    "sofa": SOFA_FAMILIES,
    "bed": BED_FAMILIES,
    "cabinet": CABINET_FAMILIES,
    "bookshelf": BOOKSHELF_FAMILIES,
    "nightstand": NIGHTSTAND_FAMILIES,
    "display": DISPLAY_FAMILIES,
    "lamp": LAMP_FAMILIES,
    "trash_bin": TRASH_BIN_FAMILIES,
    "toilet": TOILET_FAMILIES,
    "bathtub": BATHTUB_FAMILIES,
    "plant": PLANT_FAMILIES,
}
"""Category -> its families, in the order variants cycle through them."""

if tuple(FAMILIES) != CATEGORIES:
    raise RuntimeError(f"catalog families {tuple(FAMILIES)} do not match common.catalog.CATEGORIES {CATEGORIES}")


def family_of(category: str, variant: int) -> Family:
    """The family that builds ``variant`` (>= 0) of ``category``."""
    if category not in FAMILIES:
        raise ValueError(f"category: expected one of {CATEGORIES}, got {category!r}")
    if variant < 0:
        raise ValueError(f"variant: expected >= 0, got {variant}")
    families = FAMILIES[category]
    return families[variant % len(families)]
