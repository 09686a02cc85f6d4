"""The procedural object set (7 categories, 34 instances) and user meshes."""

from quadwbg_ms.objects.catalog import (
    CATEGORIES,
    OBJECT_SPECS,
    TRANSPARENT_CATEGORIES,
    ObjectAssetError,
    build_object_set,
    check_mesh,
    load_catalog,
    names_in_category,
    prepare_user_object,
)

__all__ = [
    "CATEGORIES", "OBJECT_SPECS", "TRANSPARENT_CATEGORIES", "ObjectAssetError", "build_object_set",
    "check_mesh", "load_catalog", "names_in_category", "prepare_user_object",
]
