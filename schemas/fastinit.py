"""``written_out_init``: a frozen dataclass's ``__init__``, written out once (a 36-field Prediction: 8.4 → 2.8 µs, same run).

A frozen dataclass's ``__init__`` sets each field with ``object.__setattr__`` (its own
``__setattr__`` refuses), a call per field. :func:`written_out_init` gives a frozen,
slotted dataclass without ``__post_init__`` an ``__init__`` with the same signature
(parameters, kinds, defaults; default factories called when a value is not given, in field
order) that makes the same object, still frozen, by way of its *twin* (:func:`twin`): a
class with the very same slots (same names, same base, so CPython lets an object change
between the two by ``__class__`` assignment) and the plain ``__setattr__`` of ``object``.
The object becomes its twin, each field is one ``STORE_ATTR`` into its slot (what the
interpreter specialises for slots), and it becomes the frozen class again. That is ~2x
cheaper than a call of the slot descriptor's ``__set__`` per field (7 fields: 365 → 163 ns).
The events are built on every decode, prediction and stamp, the
predictor's small values on every interaction (``tests/test_events_init.py`` holds it to the
init it replaces, kept in :data:`DATACLASS_INITS`). A class whose layout does not allow it
(CPython refuses the ``__class__`` assignment when it is checked once) keeps an ``__init__``
that sets each slot through its descriptor.
"""

from __future__ import annotations

import inspect
from dataclasses import MISSING, fields

__all__ = ["written_out_init", "slot", "twin", "DATACLASS_INITS"]

_NOTHING = object()  # "not given", for a field with a default factory
DATACLASS_INITS: dict[type, object] = {}  # the replaced dataclass __init__ per class (the tests' reference)


def slot(cls: type, name: str):
    """The slot descriptor of field ``name`` (on ``cls`` or the base that declares it)."""
    return next(k.__dict__[name] for k in cls.__mro__ if name in k.__dict__)


_TWINS: dict[type, type | None] = {}
_set = object.__setattr__


def twin(cls: type) -> type | None:
    """The mutable twin of a slotted class (same base, same ``__slots__``, ``object``'s
    ``__setattr__``), between which an object may change by ``__class__`` assignment; None
    if CPython refuses that for this class (checked once, on a probe object)."""
    if cls in _TWINS:
        return _TWINS[cls]
    t = None
    slots = cls.__dict__.get("__slots__")
    if isinstance(slots, tuple) and "__dict__" not in slots and "__weakref__" not in slots:
        t = type(f"_{cls.__name__}Mutable", (cls.__base__,), {"__slots__": slots, "__setattr__": _set,
                                                           "__delattr__": object.__delattr__,
                                                           "__module__": cls.__module__})
        try:
            probe = object.__new__(t)
            probe.__class__ = cls
            _set(probe, "__class__", t)
        except TypeError:
            t = None
    _TWINS[cls] = t
    return t


def written_out_init(cls: type) -> type:
    """Replace the ``__init__`` of ``cls`` (a frozen, slotted dataclass without
    ``__post_init__``) by one that sets each slot as its `twin` (through its descriptor if it
    has none); → ``cls`` (a class decorator, under ``@dataclass``)."""
    params_ = cls.__dataclass_params__  # what @dataclass was asked for
    if not (params_.frozen and "__slots__" in cls.__dict__) or hasattr(cls, "__post_init__"):
        raise TypeError(f"{cls.__name__}: written_out_init needs a frozen, slotted dataclass without __post_init__")
    sig = inspect.signature(cls.__init__)
    by_name = {f.name: f for f in fields(cls)}
    params, body, scope, star = [], [], {"_NOTHING": _NOTHING}, False
    tw = twin(cls)
    by_slot: list[str] = []
    by_twin: list[str] = []
    for i, (name, p) in enumerate(list(sig.parameters.items())[1:]):
        f = by_name[name]
        if p.kind is p.KEYWORD_ONLY and not star:
            params.append("*")
            star = True
        if f.default is not MISSING:
            scope[f"_d{i}"] = f.default
            params.append(f"{name}=_d{i}")
        elif f.default_factory is not MISSING:
            scope[f"_f{i}"] = f.default_factory
            params.append(f"{name}=_NOTHING")
            body.append(f"    if {name} is _NOTHING:\n        {name} = _f{i}()")
        else:
            params.append(name)
        scope[f"_s{i}"] = slot(cls, name).__set__
        by_slot.append(f"_s{i}(self, {name})")
        by_twin.append(f"self.{name} = {name}")
    if tw is not None and by_slot:  # as its twin (one STORE_ATTR a slot), then frozen again; an
        # instance of a subclass keeps its class: its slots are set through their descriptors
        scope.update(_twin=tw, _cls=cls, _set=_set)
        body += ["    if type(self) is _cls:", "        _set(self, '__class__', _twin)",
                 *(f"        {x}" for x in by_twin), "        self.__class__ = _cls", "    else:",
                 *(f"        {x}" for x in by_slot)]
    else:
        body += [f"    {x}" for x in by_slot]
    src = f"def __init__(self, {', '.join(params)}):\n" + ("\n".join(body) or "    pass") + "\n"
    exec(compile(src, f"<{cls.__name__}.__init__, written out>", "exec"), scope)
    init = scope["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    DATACLASS_INITS[cls] = cls.__init__
    cls.__init__ = init
    return cls
