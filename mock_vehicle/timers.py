"""The kinds of entry on ``MockServer``'s timer heap, the vocabulary its links share with it.

An entry is ``(due, counter, kind, obj, msg_id, gen)``: ``_STREAM`` (``obj`` a ``Link``, one
message id; stale once the link's generation for that id is no longer ``gen``), ``_PHYSICS``
(``obj`` a ``MockVehicle``; stale once its ``physics_gen`` is no longer ``gen``), ``_TRUTH`` and
``_HOUSEKEEPING`` (no ``obj``).

Owns these constants only. Must not import anything: ``server.py`` runs the heap, and
``link.py`` puts a stream back on it when SET_MESSAGE_INTERVAL changes it, without importing
the server.
"""

from __future__ import annotations

_STREAM, _PHYSICS, _TRUTH, _HOUSEKEEPING = range(4)
