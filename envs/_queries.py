"""Chipmunk's ray and overlap queries without pymunk's per-call Python objects: the hot path of a step.

``pymunk.Space.segment_query_first`` allocates a query record, wraps the hit shape and builds two
``Vec2d`` and a ``SegmentQueryInfo`` per ray; ``Space.shape_query`` allocates a handle and calls back
into Python for every overlapping shape. The environments need one number per ray (the hit fraction)
and one bool per step (any overlap), so :class:`SpaceQueries` makes the same Chipmunk calls
(``cpSpaceSegmentQueryFirst``, ``cpSpaceShapeQuery``) through pymunk's own cffi module with a
preallocated record and no callback. The answers are the C library's, bit for bit:
``tests/test_env_queries.py`` compares them with pymunk's public queries on random poses in every
bundled world. Where pymunk's private module is missing or differs (another pymunk version), the
class falls back to the public queries. docs/performance.md ("Environment step rate") has the figures.
"""
from __future__ import annotations

import pymunk

try:  # pymunk's cffi module: present in pymunk 6 and 7 (private, hence the fallback)
    from pymunk._chipmunk import ffi as _ffi
    from pymunk._chipmunk import lib as _lib

    _FAST = all(hasattr(_lib, name) for name in ("cpSpaceSegmentQueryFirst", "cpSpaceShapeQuery",
                                                 "cpBodySetPosition", "cpBodySetAngle"))
except ImportError:  # pragma: no cover - another pymunk build
    _ffi = _lib = None
    _FAST = False

__all__ = ["SpaceQueries"]


class SpaceQueries:
    """The two queries of an environment step against one static ``space`` and ``shape_filter``.

    Args:
        space: the world's space (its shapes must not be pymunk sensors where ``shape_filter``
            lets them through: Chipmunk's overlap answer ignores sensors; the worlds' goal markers
            are sensors and are filtered out by category).
        shape_filter: the filter of every query.
        fast: use the direct Chipmunk calls where available (False: pymunk's public queries).
    """

    def __init__(self, space: pymunk.Space, shape_filter: pymunk.ShapeFilter, *, fast: bool = True) -> None:
        self.space = space
        self.shape_filter = shape_filter
        self.fast = bool(fast) and _FAST and hasattr(space, "_space")
        if self.fast:
            self._cp_space = space._space
            self._info = _ffi.new("cpSegmentQueryInfo *")
            self._filter = tuple(shape_filter)

    def __reduce__(self):  # the cffi records do not pickle; rebuild them from the space
        return (_rebuild, (self.space, self.shape_filter, self.fast))

    def segment_query_first_args(self) -> tuple:
        """``(cpSpaceSegmentQueryFirst, space, filter, record, NULL)`` for a caller that inlines
        :meth:`ray_fraction`'s call in its own loop (fast mode only)."""
        return _lib.cpSpaceSegmentQueryFirst, self._cp_space, self._filter, self._info, _ffi.NULL

    def ray_fraction(self, x0: float, y0: float, x1: float, y1: float, radius: float) -> float:
        """The fraction of the segment ``(x0, y0) -> (x1, y1)`` before its first hit, 1.0 if none
        (``segment_query_first(...).alpha``)."""
        if self.fast:
            shape = _lib.cpSpaceSegmentQueryFirst(self._cp_space, (x0, y0), (x1, y1), radius, self._filter, self._info)
            return 1.0 if shape == _ffi.NULL else self._info.alpha
        hit = self.space.segment_query_first((x0, y0), (x1, y1), radius, self.shape_filter)
        return 1.0 if hit is None else hit.alpha

    def overlaps(self, body: pymunk.Body, shape: pymunk.Shape, x: float, y: float, theta: float) -> bool:
        """Whether ``shape`` on ``body`` (not in the space) at pose ``(x, y, theta)`` touches a shape of
        the space that the filter lets through (``bool(space.shape_query(shape))``)."""
        if self.fast:
            cp_body = body._body
            _lib.cpBodySetPosition(cp_body, (x, y))
            _lib.cpBodySetAngle(cp_body, theta)
            return bool(_lib.cpSpaceShapeQuery(self._cp_space, shape._shape, _ffi.NULL, _ffi.NULL))
        body.position = (x, y)
        body.angle = theta
        return bool(self.space.shape_query(shape))


def _rebuild(space: pymunk.Space, shape_filter: pymunk.ShapeFilter, fast: bool) -> SpaceQueries:
    return SpaceQueries(space, shape_filter, fast=fast)
