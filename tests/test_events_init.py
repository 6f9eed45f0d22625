"""The events' written-out ``__init__`` builds what dataclass's did (schemas/events.py).

Every event class and Pose get an ``__init__`` that sets each slot through its descriptor;
these tests hold it to the dataclass ``__init__`` it replaced: the same objects from the
same arguments, the same defaults, the same refusals, still frozen."""

from __future__ import annotations

import dataclasses
import inspect

import pytest

from imrisk.schemas.events import EVENT_TYPES, Pose, _stamped
from imrisk.schemas.fastinit import DATACLASS_INITS, written_out_init
from imrisk.schemas.testing import example_events

EXAMPLES = example_events("m-init")


def _by_dataclass(cls, *args, **kw):
    obj = object.__new__(cls)
    DATACLASS_INITS[cls](obj, *args, **kw)
    return obj


def _values(e) -> dict:
    return {f.name: getattr(e, f.name) for f in dataclasses.fields(e)}


def test_every_event_class_and_pose_have_it_and_the_predictors_values_too():
    from imrisk.consumers.core.aggregate import EnsembleView
    from imrisk.consumers.core.decision import Decision
    from imrisk.consumers.core.model import Assessment
    from imrisk.consumers.core.predictor import _Conformed
    assert set(DATACLASS_INITS) == {Pose, *EVENT_TYPES.values(), Assessment, EnsembleView, Decision, _Conformed}
    for cls, orig in DATACLASS_INITS.items():
        assert inspect.signature(cls.__init__).parameters.keys() == inspect.signature(orig).parameters.keys()
        assert [p.kind for p in inspect.signature(cls.__init__).parameters.values()] == \
            [p.kind for p in inspect.signature(orig).parameters.values()]


@pytest.mark.parametrize("kind", sorted(EXAMPLES))
def test_the_same_event_from_the_same_arguments(kind):
    e = EXAMPLES[kind]
    cls = type(e)
    kw = _values(e)
    assert cls(**kw) == _by_dataclass(cls, **kw) == e
    required = {f.name: kw[f.name] for f in dataclasses.fields(cls)
                if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING}
    fast, ref = cls(**required), _by_dataclass(cls, **required)
    a, b = _values(fast), _values(ref)
    assert abs(a.pop("t_ns") - b.pop("t_ns")) < 60 * 10**9  # the default factory ran (now), for both
    assert a == b


@pytest.mark.parametrize("kind", sorted(EXAMPLES))
def test_the_same_refusals(kind):
    e = EXAMPLES[kind]
    cls = type(e)
    kw = _values(e)
    for bad in ({**kw, "no_such_field": 1}, {k: v for k, v in kw.items() if k != "mission_id"}):
        for build in (lambda: cls(**bad), lambda: _by_dataclass(cls, **bad)):
            with pytest.raises(TypeError):
                build()
    with pytest.raises(TypeError):
        cls("positional", **kw)  # keyword-only, as dataclass made it
    with pytest.raises(dataclasses.FrozenInstanceError):
        e.seq = 2


def test_the_predictors_values_take_positions_and_defaults_as_before():
    from imrisk.consumers.core.model import Assessment
    args = ("ok", 3, 0.25, 0.75, -1.5, 0.5, False)
    assert Assessment(*args) == _by_dataclass(Assessment, *args)
    assert Assessment(*args, ood_tests=("evidence",)) == _by_dataclass(Assessment, *args, ood_tests=("evidence",))
    with pytest.raises(TypeError):
        Assessment("ok")


def test_only_a_frozen_slotted_dataclass_without_post_init_takes_it():
    @dataclasses.dataclass
    class Loose:
        x: int

    @dataclasses.dataclass(frozen=True, slots=True)
    class Checked:
        x: int

        def __post_init__(self):
            pass

    for cls in (Loose, Checked):
        with pytest.raises(TypeError, match="written_out_init"):
            written_out_init(cls)


def test_pose_is_positional_as_before():
    args = (1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0)
    assert Pose(*args) == _by_dataclass(Pose, *args)
    assert Pose(1.0, 2.0, 3.0) == _by_dataclass(Pose, 1.0, 2.0, 3.0)


@pytest.mark.parametrize("kind", sorted(EXAMPLES))
def test_a_stamp_is_replace(kind):
    e = EXAMPLES[kind]
    assert _stamped(e, "m-other", "src-2", 77) == dataclasses.replace(e, mission_id="m-other", source="src-2", seq=77)


def test_built_as_its_twin_and_frozen_again():
    """An event is set as its twin (`fastinit.twin`: same base, same slots) and ends as
    its own class, frozen; an instance of a subclass keeps its class; a class whose layout
    has a ``__weakref__`` slot gets no twin (and its init sets each slot through its
    descriptor)."""
    import weakref

    from imrisk.schemas.fastinit import twin
    for cls in (Pose, *EVENT_TYPES.values()):
        t = twin(cls)
        assert t is not None and t.__slots__ == cls.__slots__ and t.__base__ is cls.__base__
    e = EXAMPLES["prediction"]
    assert type(e) is EVENT_TYPES["prediction"] and type(_stamped(e, "m2", "s2", 7)) is type(e)
    with pytest.raises(dataclasses.FrozenInstanceError):
        e.seq = 2

    class Marked(Pose):
        __slots__ = ()
    m = Marked(1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0)
    assert type(m) is Marked and (m.x_m, m.qw) == (1.0, 1.0)

    @written_out_init
    @dataclasses.dataclass(frozen=True, slots=True, weakref_slot=True)
    class Referable:
        a: int
        b: str = "x"
    assert twin(Referable) is None
    r = Referable(3)
    assert (r.a, r.b) == (3, "x") and weakref.ref(r)() is r
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.a = 4
