"""The procedural CAD catalog (docs/architecture.md): parametric model families for every category in
``common.catalog.CATEGORIES``, built once into a cache directory and read through
``common.catalog.Catalog``.

``build_catalog`` writes a catalog; ``ensure_catalog`` returns the cached one, building it when it
is missing or was built with other parameters (or by another generator version or other mesh
library versions: its build key). A catalog's identity is its hash, which covers its meshes.
``sim.catalog.imported`` writes a catalog of a user's meshes through the same code
(``recompose catalog import``); ``ensure_catalog`` never rebuilds over one.
"""

from sim.catalog.build import (
    GENERATOR_VERSION,
    build_catalog,
    build_key,
    catalog_parameters,
    ensure_catalog,
    open_catalog,
)

__all__ = ["GENERATOR_VERSION", "build_catalog", "build_key", "catalog_parameters", "ensure_catalog", "open_catalog"]
