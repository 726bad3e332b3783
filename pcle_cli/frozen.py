"""Frozen dataclass instances built without the dataclass's per-field ``object.__setattr__``.

A frozen dataclass's ``__init__`` sets each field through ``object.__setattr__``, about 0.1 us a
field. The loop builds a few such instances on every control tick (the operator's
``HandIntent`` and ``Percept``, the ``Observation``, the frameworks' ``Command``, the QP's
``QPSolution``; issue 15), so their constructors there go through :func:`frozen_instance`:
one ``__dict__`` assignment: for an ``Observation``'s 17 fields about 0.8 us, against 1.9 us
for ``Observation(*values)`` and 3.9 us by keyword, as the loop built it before (``timeit``).
"""

from __future__ import annotations

from typing import Any, TypeVar

T = TypeVar("T")

_new_object = object.__new__
_set_attribute = object.__setattr__


def frozen_instance(cls: type[T], fields: dict[str, Any]) -> T:
    """An instance of the frozen dataclass ``cls`` whose ``__dict__`` is ``fields``.

    ``fields`` must name every field of ``cls`` in declaration order: then the instance is the one
    ``cls(**fields)`` makes (equality, hashing and ``repr`` read the fields), with no
    ``__post_init__`` run and no default filled in. Each caller's test pins it against the class.
    """
    obj = _new_object(cls)
    _set_attribute(obj, "__dict__", fields)
    return obj
