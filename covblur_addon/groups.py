"""Read a PropertyGroup pointer (``scene.covblur``, ``object.cycles``) without creating it.

Reading such a pointer through RNA creates its ID-property storage on first access, which changes
the saved .blend; a render must not. ``peek`` returns the group when it exists and otherwise a
read-only namespace holding the group's declared defaults.
"""
from __future__ import annotations

from types import SimpleNamespace


def defaults(struct_rna) -> SimpleNamespace:
    """Declared defaults of every property of an RNA struct type, as attributes."""
    values = {}
    for prop in struct_rna.properties:
        if prop.identifier == "rna_type":
            continue
        if getattr(prop, "is_array", False):
            values[prop.identifier] = tuple(prop.default_array)
        else:
            values[prop.identifier] = getattr(prop, "default", None)
    return SimpleNamespace(**values)


def peek(owner, attr: str):
    """``getattr(owner, attr)`` if that PropertyGroup exists on ``owner``, else its defaults;
    None when ``owner`` has no such property (e.g. Cycles disabled). An evaluated ID is read through
    its original (evaluated copies do not carry the group)."""
    if owner is None:
        return None
    owner = getattr(owner, "original", None) or owner
    prop = owner.bl_rna.properties.get(attr)
    if prop is None:
        return None
    if owner.is_property_set(attr):
        return getattr(owner, attr)
    return defaults(prop.fixed_type)
