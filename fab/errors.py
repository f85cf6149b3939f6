"""Exceptions raised by the fabrication package.

All of them derive from :class:`ValueError`, so a caller that reports ``ValueError`` as a
one-line message (the ``layered3d`` CLI does) shows them without a traceback.
"""

from __future__ import annotations


class FabricationError(ValueError):
    """Invalid input to a fabrication step; the message names the field and the problem."""


class ProfileError(FabricationError):
    """A printer profile that cannot be used; the message names the file and the key."""


class LayoutError(FabricationError):
    """Masks, marks or a target that do not fit the requested sheet."""
