"""The end of a history answer (issue #18): the key it comes on, its attachment, and the
``end`` parameter, in the pure contract (the bus behaviour is tested in test_recorder.py
and, under the ACL, test_denials.py)."""

from __future__ import annotations

import pytest

from imrisk.schemas.errors import SchemaError
from imrisk.schemas.keys import history_end_key, history_reply_key, is_history_end_key, parse_history_query
from imrisk.schemas.transport.history import end_attachment, parse_end


def test_the_end_key_lies_under_the_query_and_is_never_a_reply_key():
    assert history_end_key("imrisk/m-1/history/outcome/**", "rec-1") == "imrisk/m-1/history/outcome/~end/rec-1"
    assert history_end_key("imrisk/m-1/history/outcome/cam-1/**", "rec-1") == "imrisk/m-1/history/outcome/cam-1/~end/rec-1"
    assert history_end_key("imrisk/*/history/outcome/**", "rec-1") == "imrisk/~all/history/outcome/~end/rec-1"
    assert history_end_key("imrisk/m-1/history/outcome", "rec-1") is None  # plain: its one reply is the end
    assert is_history_end_key("imrisk/m-1/history/outcome/~end/rec-1")
    assert not is_history_end_key(history_reply_key("m-1", "outcome", "end", 1))  # a source named "end" is data
    with pytest.raises(SchemaError):
        history_end_key("imrisk/m-1/history/outcome/**", "a/b")


def test_the_end_attachment_round_trips_and_a_bad_one_is_a_typed_error():
    assert parse_end(end_attachment(0)) == 0 and parse_end(end_attachment(1234)) == 1234
    assert parse_end(None) is None
    for bad in (b"junk", b'{"history_end": -1}', b'{"history_end": true}', b"[1]", b'{"history_end": "3"}'):
        with pytest.raises(SchemaError) as err:
            parse_end(bad)
        assert err.value.reason == "bad_end" and err.value.field == "attachment"


def test_the_end_parameter_is_asked_for_and_checked():
    assert parse_history_query("imrisk/m-1/history/outcome/**", {"end": "1"}).end is True
    assert parse_history_query("imrisk/m-1/history/outcome/**", {}).end is False  # older clients: no end reply
    with pytest.raises(SchemaError) as err:
        parse_history_query("imrisk/m-1/history/outcome/**", {"end": "yes"})
    assert err.value.field == "end" and err.value.value == "yes"
