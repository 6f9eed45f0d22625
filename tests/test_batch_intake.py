"""`feed_many` leaves an Intake exactly as `feed` one by one does, and accepts the same events.

Mixed corpora — valid single- and multi-row payloads, fuzz mutations, bad and misrouted
keys, duplicates, conflicting duplicates, gaps, seq jumps, a second detection source for
one interaction, payloads over the size and rate budgets, dead letters over their budget,
unannounced events then a plan that announces them (released) or not (evicted, expired),
``require_plan`` — go through two fresh intakes, one payload at a time and in batches;
after every batch their whole state is compared field by field, and so is everything their
callbacks saw, in order (event times of the intake's own DeadLetters/Gaps/Alerts aside).
"""

from __future__ import annotations

import collections
import random
from dataclasses import fields, is_dataclass, replace

import pytest

from imrisk.schemas import encode
from imrisk.schemas.batch_intake import feed_many
from imrisk.schemas.codec import from_table
from imrisk.schemas.events import Detection, Outcome
from imrisk.schemas.onerow import event_of_values
from imrisk.schemas.intake import Admission, Intake, SeqTracker
from imrisk.schemas.plans import Plans
from imrisk.schemas.testing import example_events

from fuzz_support import FAMILIES, mutate

MISSIONS = ("m1", "m2")
KINDS = ("detection", "outcome", "prediction", "metrics", "alert")
PLANNER = "mission-1"  # a mission driver's source (the one plans are trusted from)


class Clock:
    def __init__(self):
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def _z(x):
    """A value with the t_ns of every event in it zeroed (the intake stamps its own events now)."""
    if is_dataclass(x) and hasattr(x, "t_ns"):
        return replace(x, t_ns=0)
    if isinstance(x, tuple):
        return tuple(_z(v) for v in x)
    return x


def _intake(clock: Clock, *, require_plan: bool, alert_every_s: float):
    log: list = []
    it = Intake(lambda e, k: log.append(("event", e, k)), component="rec",
                on_reject=lambda dl: log.append(("dead", _z(dl))), on_gap=lambda g: log.append(("gap", _z(g))),
                on_alert=lambda a: log.append(("alert", _z(a))), tracker=SeqTracker(max_jump=40),
                admission=Admission(max_payload_bytes=9000, bytes_per_s=60_000, burst_bytes=120_000,
                                    dead_letters_per_s=3, dead_letter_burst=8, max_sources=6, clock=clock),
                conflict_window=50, claims_window=40, alert_every_s=alert_every_s, keep_gaps=30,
                keep_dead_letters=25, keep_dead_letter_bytes=4000, plans=Plans(require_plan=require_plan),
                hold_unannounced_s=3.0, max_held=6, max_held_bytes=30_000, clock=clock)
    return it, log


def _state(it: Intake) -> dict:
    buckets = lambda t: [(s, b.tokens, b.t) for s, b in t.items()]  # noqa: E731
    return {
        "counters": it.counters.snapshot(),
        "next_seq": dict(it.tracker.next_seq),
        "missing": {s: list(r) for s, r in it.tracker.missing.items()},
        "forgotten": it.tracker.forgotten,
        "gaps": [_z(g) for g in it.gaps],
        "dead_letters": [_z(d) for d in it.dead_letters],
        "dl_bytes": it._dl_bytes,
        "alerts": [_z(a) for a in it.alerts],
        "alerted": list(it._alerted),
        "digests": list(it._digests.items()),
        "claims": list(it._claims.items()),
        "held": [(since, e, key, _z(dl), n, why) for since, e, key, dl, n, why in it._held],
        "held_bytes": it._held_bytes,
        "held_peak": it.held_peak,
        "plans": dict(it.plans._plans),
        "admission.bytes": buckets(it.admission._bytes),
        "admission.dls": buckets(it.admission._dls),
    }


class Corpus:
    """Batches of (payload, key): every case of the module docstring, shuffled in time."""

    def __init__(self, seed: int):
        self.rng = random.Random(seed)
        self.ex = example_events()
        self.next: dict[tuple, int] = {}
        self.sent: list[tuple[bytes, str]] = []  # valid payloads, to send again
        self.made: dict[tuple, object] = {}  # (mission, kind, source, seq) -> event sent

    def _event(self, mission, kind, source, seq):
        rng = self.rng
        iid = rng.randint(1, 14) if kind in ("detection", "outcome", "prediction") else 0
        ev = replace(self.ex[kind], mission_id=mission, source=source, seq=seq, t_ns=10**18 + rng.randrange(10**9))
        if iid:
            ev = replace(ev, interaction_id=iid)
        if kind == "detection":
            ev = replace(ev, sigma=tuple(round(rng.random() * 0.05, 6) for _ in range(6)))
        return ev

    def valid(self, kind=None) -> tuple[bytes, str]:
        rng = self.rng
        kind = kind or rng.choice(KINDS)
        mission, source = rng.choice(MISSIONS), rng.choice(("s1", "s2", "s3"))
        stream = (mission, kind, source)
        nxt = self.next.get(stream, 1)
        n = rng.choice((1, 1, 1, 2, 3))
        r = rng.random()
        if r < 0.04:
            seq = nxt + rng.randint(41, 10**6)  # beyond the seq window (max_jump 40): rejected
        else:
            seq = nxt + (rng.randint(1, 4) if r < 0.14 else 0)  # sometimes a gap
            self.next[stream] = seq + n
        evs = [self._event(mission, kind, source, seq + i) for i in range(n)]
        for e in evs:
            self.made[(mission, kind, source, e.seq)] = e
        item = (encode(evs), f"imrisk/{mission}/{kind}/{source}")
        self.sent.append(item)
        return item

    def item(self) -> tuple[bytes, str]:
        rng = self.rng
        r = rng.random()
        if r < 0.45:
            return self.valid()
        if r < 0.52 and self.sent:
            return rng.choice(self.sent)  # a duplicate, byte for byte
        if r < 0.58 and self.made:  # the same (stream, seq) with another event: a conflict
            (mission, kind, source, seq), ev = rng.choice(list(self.made.items()))
            other = replace(ev, t_ns=ev.t_ns + 1)
            return encode(other), f"imrisk/{mission}/{kind}/{source}"
        if r < 0.66:  # a plan, announcing few or many interactions, any source or one
            mission = rng.choice(MISSIONS)
            srcs = rng.choice(("", "s1", "s1,s2"))
            seq = self.next.get((mission, "plan", PLANNER), 1)
            self.next[(mission, "plan", PLANNER)] = seq + 1
            plan = replace(self.ex["plan"], mission_id=mission, source=PLANNER, seq=seq,
                           interactions=rng.randint(2, 12), detection_sources=srcs)
            return encode(plan), f"imrisk/{mission}/plan/{PLANNER}"
        if r < 0.80:  # malformed
            kind = rng.choice(KINDS)
            good = encode(self.ex[kind])
            return mutate(rng, rng.choice(FAMILIES), kind, good), f"imrisk/{rng.choice(MISSIONS)}/{kind}/s1"
        if r < 0.86:  # a bad key, a misrouted payload, an envelope that is not its key's
            p, key = self.valid()
            m, k, s = key.split("/")[1:]
            return p, rng.choice([f"imrisk/{m}/{k}", f"imrisk/{m}/bogus/{s}", f"imrisk/{m}/outcome/{s}"
                                  if k != "outcome" else f"imrisk/{m}/alert/{s}", f"imrisk/{m}/{k}/other",
                                  f"imrisk/m9/{k}/{s}", "imrisk//x/y", f"imrisk/{m}/{k}/{s}/extra"])
        if r < 0.90:  # over the size limit (9000 B): refused unread
            return rng.randbytes(rng.randint(9001, 12000)), f"imrisk/{rng.choice(MISSIONS)}/detection/s{rng.randint(1, 3)}"
        if r < 0.95:  # a second source's detection for an interaction another source claimed
            return self.valid("detection")
        return self.valid("outcome")

    def batches(self, n: int) -> list[list[tuple[bytes, str]]]:
        return [[self.item() for _ in range(self.rng.choice((1, 2, 7, 30, 64)))] for _ in range(n)]


def _split(accepted, items, fed):
    """The accepted (event, key) pairs per item, by the counts `feed_many` gave."""
    out, at = [], 0
    for n in fed.accepted:
        out.append(accepted[at:at + n])
        at += n
    assert at == len(accepted) and len(out) == len(items)
    return out


def _without(accepted, others):
    """The accepted events that are not among `others` (each accepted once)."""
    rest = collections.Counter(others)
    out = []
    for e, _ in accepted:
        if rest[e]:
            rest[e] -= 1
        else:
            out.append(e)
    assert not +rest
    return out


def _run(seed: int, *, require_plan: bool, alert_every_s: float, deliver: bool, admitted: bool = False,
         columnar_from: int = 1, events: bool = True):
    corpus = Corpus(seed)
    batches = corpus.batches(30)
    steps = [corpus.rng.choice((0.0, 0.0, 0.5, 1.0, 4.0)) for _ in batches]
    ca, cb = Clock(), Clock()
    a, log_a = _intake(ca, require_plan=require_plan, alert_every_s=alert_every_s)
    b, log_b = _intake(cb, require_plan=require_plan, alert_every_s=alert_every_s)
    columnar_batches = trusted_rows = 0
    for batch, step in zip(batches, steps):
        ca.t += step
        cb.t += step
        accepted_a, rejected_a, first_a, released_a = [], [], [], []
        for payload, key in batch:
            n0 = len(log_a)
            if admitted and a.admit(key, len(payload)) == "over_rate":
                continue  # refused by the receive callback: never fed
            acc, rej = a.ingest(payload, key, admitted=admitted)
            calls = [x for x in log_a[n0:] if x[0] == "event"]
            released_a += calls[:len(calls) - len(acc)]  # a plan's releases come before its payload's events
            accepted_a += [(e, key) for e in acc]
            rejected_a.append(rej)
            first_a.append(acc[0].t_ns if acc else None)
        n0 = len(log_b)
        items = [(p, k) for p, k in batch if not admitted or b.admit(k, len(p)) != "over_rate"]
        fed = feed_many(b, items, admitted=admitted, deliver=deliver, columnar_from=columnar_from, events=events)
        assert fed.rejected == rejected_a
        assert fed.first_t_ns == first_a
        assert fed.accepted == [len(x) for x in _split(accepted_a, items, fed)]
        if events:
            assert fed.events == accepted_a
            loose = {id(e) for e in fed.loose}
            assert fed.loose == [e for e, _ in fed.events if id(e) in loose]
            tabled_all = [e for e, _ in fed.events if id(e) not in loose]
        else:  # only the loose rows were made events; the rest are in the tables and the rows alone
            assert [e for e, _ in fed.events] == fed.loose
            rows = {kind: [event_of_values(kind, v) for v in vs] for kind, vs in fed.rows.items()}
            for kind, evs in rows.items():  # each in arrival order
                assert evs == [e for e, _ in accepted_a if e.KIND == kind and e in evs]
            tabled_all = _without(accepted_a, fed.loose + [e for evs in rows.values() for e in evs])
        # the tables and the loose events hold exactly the accepted rows, each in arrival order
        for kind in {e.KIND for e, _ in accepted_a} | set(fed.tables):
            tabled = [e for e in tabled_all if e.KIND == kind]
            assert (from_table(fed.tables[kind], kind) if kind in fed.tables else []) == tabled
        if not fed.columnar:
            assert fed.tables == {}
        columnar_batches += fed.columnar
        trusted_rows += sum(len(v) for v in fed.rows.values())
        if deliver:
            assert log_b == log_a
        else:
            assert [x for x in log_b[n0:] if x[0] == "event"] == released_a
            assert [x for x in log_b if x[0] != "event"] == [x for x in log_a if x[0] != "event"]
        assert _state(b) == _state(a)
    c = a.counters.snapshot()
    names = ("unannounced.held", "unannounced.released", "unannounced.evicted", "conflicts", "rejects.seq_jump",
             "rejects.too_large", "dropped.over_rate", "dead_letters_suppressed", "rejects.key_mismatch", "gaps",
             "duplicates")
    return {n: c.get(n, 0) for n in names} | {"columnar_batches": columnar_batches, "trusted_rows": trusted_rows}


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize("deliver", [False, True])
def test_feed_many_equals_feed_one_by_one(seed, deliver):
    seen = _run(seed, require_plan=False, alert_every_s=1e9, deliver=deliver)
    # the corpus reached every rule it is meant to exercise (releases: with require_plan below)
    assert all(v > 0 for k, v in seen.items() if k not in ("unannounced.released", "trusted_rows")), seen


@pytest.mark.parametrize("seed, plan_seed", [(1, 7), (4, 13)])
def test_rows_kept_as_columns_leave_the_same_state(seed, plan_seed):
    """``events=False`` (the recorder): the same state, verdicts and tables, events made of none
    of the columnar rows but those held or handed over."""
    seen = _run(seed, require_plan=False, alert_every_s=1e9, deliver=False, events=False)
    assert seen["columnar_batches"] > 0 and seen["trusted_rows"] > 0 and seen["conflicts"] and seen["duplicates"], seen
    seen = _run(plan_seed, require_plan=True, alert_every_s=0.0, deliver=False, events=False)
    assert seen["unannounced.held"] and seen["unannounced.released"], seen


def _count_made(monkeypatch, classes) -> collections.Counter:
    """Counts the events of ``classes`` made from now on: by their constructor, or by
    `onerow`'s makers (which build them as their twins, without calling it)."""
    from imrisk.schemas import onerow
    from imrisk.schemas.events import EVENT_TYPES
    made: collections.Counter = collections.Counter()
    for cls in classes:
        def counting(self, *a, _init=cls.__init__, _name=cls.__name__, **kw):
            made[_name] += 1
            _init(self, *a, **kw)
        monkeypatch.setattr(cls, "__init__", counting)
    makers = dict(onerow._MAKERS)
    for kind, cls in EVENT_TYPES.items():
        if cls in classes:
            def counted(vals, _make=onerow._maker(onerow._plan(kind)), _name=cls.__name__):
                made[_name] += 1
                return _make(vals)
            makers[kind] = counted
    monkeypatch.setattr(onerow, "_MAKERS", makers)
    return made


def test_the_event_counter_sees_both_ways_of_making_one():
    from imrisk.schemas import onerow
    det = example_events()["detection"]
    vals = onerow._values(onerow._plan("detection"), det)
    with pytest.MonkeyPatch.context() as mp:
        made = _count_made(mp, (Detection,))
        replace(det, seq=2)  # the constructor
        assert made["Detection"] == 1
        assert event_of_values("detection", vals) == det  # a maker: the twin, no constructor
        assert made["Detection"] == 2, made


def test_rows_kept_as_columns_are_not_made_events(monkeypatch):
    """The recorder's way (``events=False``): several-row payloads are booked from their
    columns; not one of their rows becomes an event, and the intake ends as with events."""
    ex = example_events()
    items = []
    for b in range(8):
        for kind in ("detection", "outcome"):
            evs = [replace(ex[kind], mission_id="m1", source="s1", seq=8 * b + i, interaction_id=8 * b + i)
                   for i in range(1, 9)]
            items.append((encode(evs), f"imrisk/m1/{kind}/s1"))
    items.append(items[3])  # a duplicate, byte for byte
    made = _count_made(monkeypatch, (Detection, Outcome))
    it, _ = _intake(Clock(), require_plan=False, alert_every_s=1e9)
    fed = feed_many(it, items, events=False)
    assert fed.columnar and fed.events == [] and fed.loose == [] and not made
    assert {k: t.num_rows for k, t in fed.tables.items()} == {"detection": 64, "outcome": 64}
    assert fed.accepted == [8] * 16 + [0] and it.counters["duplicates"] == 8
    with_events, _ = _intake(Clock(), require_plan=False, alert_every_s=1e9)
    again = feed_many(with_events, items)
    assert made == {"Detection": 64, "Outcome": 72} and len(again.events) == 128  # the duplicate's rows too
    assert again.tables == fed.tables and _state(with_events) == _state(it)


def test_one_event_payloads_kept_as_rows_are_not_made_events(monkeypatch):
    """One-event payloads whose batch metadata Arrow has judged are read without Arrow; with
    ``events=False`` their rows' values are booked and kept (``Fed.rows``), never made events,
    and they are the rows the events path accepts."""
    ex = example_events()
    one = [(encode(replace(ex["detection"], mission_id="m1", source="s1", seq=i, interaction_id=i)),
            "imrisk/m1/detection/s1") for i in range(1, 21)]  # within the intake's byte budget
    seed, _ = _intake(Clock(), require_plan=False, alert_every_s=1e9)
    feed_many(seed, one[:4])  # Arrow reads these (columnar): their metadata is trusted from now on
    made = _count_made(monkeypatch, (Detection,))
    it, _ = _intake(Clock(), require_plan=False, alert_every_s=1e9)
    fed = feed_many(it, one + one[:3], events=False)  # three duplicates
    assert not made and fed.events == [] and fed.tables == {} and list(fed.rows) == ["detection"]
    assert fed.accepted == [1] * 20 + [0] * 3 and it.counters["duplicates"] == 3
    with_events, _ = _intake(Clock(), require_plan=False, alert_every_s=1e9)
    again = feed_many(with_events, one + one[:3])
    assert [event_of_values("detection", v) for v in fed.rows["detection"]] == [e for e, _ in again.events]
    assert _state(with_events) == _state(it)


def test_feed_many_equals_feed_with_require_plan_and_every_alert():
    seen = _run(7, require_plan=True, alert_every_s=0.0, deliver=False)
    assert seen["unannounced.held"] and seen["unannounced.released"] and seen["unannounced.evicted"], seen


def test_feed_many_of_admitted_payloads_equals_ingest_admitted():
    _run(11, require_plan=False, alert_every_s=1e9, deliver=False, admitted=True)


@pytest.mark.parametrize("columnar_from", [3, 10**9])
def test_small_batches_decoded_by_codec_leave_the_same_state(columnar_from):
    seen = _run(5, require_plan=False, alert_every_s=1e9, deliver=False, columnar_from=columnar_from)
    assert (seen["columnar_batches"] > 0) == (columnar_from == 3)


def test_feed_many_of_nothing():
    it, log = _intake(Clock(), require_plan=False, alert_every_s=1.0)
    fed = feed_many(it, [])
    assert fed.events == [] and fed.tables == {} and log == [] and it.counters.snapshot() == {}
