"""messages.py is what the generator makes of docs/api-schema.json, which is what `shaker api
schema` prints (the Rust test cli::api::tests::the_committed_schema_is_the_types_schema)."""

from pathlib import Path

from conftest import REPO
from shaker_client import codegen, messages as m


def test_messages_py_is_generated_from_the_committed_schema():
    text = (REPO / "docs" / "api-schema.json").read_text()
    want = codegen.generate(text)
    have = (Path(m.__file__)).read_text()
    assert have == want, (
        "python/shaker_client/messages.py is not generated from docs/api-schema.json: run "
        "`python3 -m shaker_client.codegen` in python/ and commit it"
    )


def test_every_method_has_a_request_class_and_a_reply_class():
    requests = {cls.METHOD: cls for cls in m.Request._VARIANTS.values()}
    assert set(requests) == set(m.REPLIES) == set(m.ROLES)
    assert m.ROLES["status"] == "watching" and m.ROLES["queue_start"] == "operating"


def test_validation_names_what_is_wrong_and_where():
    import pytest
    from shaker_client import SchemaError

    ok = {"success": True, "msg": "moved to 1", "pos": 1, "id": 3}
    assert m.MovedReply.from_json(ok).pos == 1
    with pytest.raises(SchemaError, match=r"MovedReply.pos: .*-1 is below the minimum 0"):
        m.MovedReply.from_json({**ok, "pos": -1})
    with pytest.raises(SchemaError, match=r"missing `pos`"):
        m.MovedReply.from_json({"success": True, "msg": ""})
    fault = m.InjectedFault.from_json({"kind": "accel_gain", "factor": 1.5})
    assert isinstance(fault, m.AccelGainFault) and fault.to_json() == {"kind": "accel_gain",
                                                                       "factor": 1.5}
    with pytest.raises(SchemaError):
        m.InjectedFault.from_json({"kind": "accel_gain"})
    req = m.QueueItemMoveRequest(uid="a", pos=2)
    assert (req.METHOD, req.params_json()) == ("queue_item_move", {"uid": "a", "pos": 2})
    assert m.StatusRequest().params_json() is None
