"""The transfer function's part of the viewer state (scenes with a classified medium)."""

from __future__ import annotations


def factory_for(service):
    """The transfer-function adapter for ``service``'s scene, or None if it has no
    classified medium."""
    return None
