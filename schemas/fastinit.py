"""``written_out_init``: a frozen dataclass's ``__init__``, written out once (a 36-field Prediction: 6.3 → 3.9 µs).

A frozen dataclass's ``__init__`` sets each field with ``object.__setattr__`` (its own
``__setattr__`` refuses), a call per field. For a frozen, slotted dataclass without
``__post_init__`` every field can instead be set through its slot's descriptor, which is
what ``object.__setattr__`` ends in. :func:`written_out_init` gives the class such an
``__init__``: the same signature (parameters, kinds, defaults; default factories called
when a value is not given, in field order), the same object; still frozen. The events are
built on every decode, prediction and stamp, the predictor's small values on every
interaction (``tests/test_events_init.py`` holds it to the init it replaces, kept in
:data:`DATACLASS_INITS`).
"""

from __future__ import annotations

import inspect
from dataclasses import MISSING, fields

__all__ = ["written_out_init", "slot", "DATACLASS_INITS"]

_NOTHING = object()  # "not given", for a field with a default factory
DATACLASS_INITS: dict[type, object] = {}  # the replaced dataclass __init__ per class (the tests' reference)


def slot(cls: type, name: str):
    """The slot descriptor of field ``name`` (on ``cls`` or the base that declares it)."""
    return next(k.__dict__[name] for k in cls.__mro__ if name in k.__dict__)


def written_out_init(cls: type) -> type:
    """Replace the ``__init__`` of ``cls`` (a frozen, slotted dataclass without
    ``__post_init__``) by one that sets each slot through its descriptor; → ``cls`` (a
    class decorator, under ``@dataclass``)."""
    params_ = cls.__dataclass_params__  # what @dataclass was asked for
    if not (params_.frozen and "__slots__" in cls.__dict__) or hasattr(cls, "__post_init__"):
        raise TypeError(f"{cls.__name__}: written_out_init needs a frozen, slotted dataclass without __post_init__")
    sig = inspect.signature(cls.__init__)
    by_name = {f.name: f for f in fields(cls)}
    params, body, scope, star = [], [], {"_NOTHING": _NOTHING}, False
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
        body.append(f"    _s{i}(self, {name})")
    src = f"def __init__(self, {', '.join(params)}):\n" + ("\n".join(body) or "    pass") + "\n"
    exec(compile(src, f"<{cls.__name__}.__init__, written out>", "exec"), scope)
    init = scope["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    DATACLASS_INITS[cls] = cls.__init__
    cls.__init__ = init
    return cls
