"""bench/fuzz.py's reading of a 422: only written rules (pydantic's value_error) pass as a rule's refusal."""

from bench.fuzz_hooks import rule_messages


def test_a_422_of_written_rules_only_is_a_rule_s_refusal() -> None:
    rule = {"type": "value_error", "loc": ["body", "eval_shapes"], "msg": "this server allows at most 20000"}
    assert rule_messages(422, {"detail": [rule, {**rule, "msg": "low must be <= high"}]}) == [
        "this server allows at most 20000",
        "low must be <= high",
    ]


def test_a_schema_mismatch_or_another_status_is_not() -> None:
    rule = {"type": "value_error", "loc": ["body", "x"], "msg": "a rule"}
    mismatch = {"type": "int_type", "loc": ["body", "seed"], "msg": "Input should be a valid integer"}
    assert rule_messages(422, {"detail": [rule, mismatch]}) is None
    assert rule_messages(422, {"detail": []}) is None
    assert rule_messages(422, {"detail": "no"}) is None
    assert rule_messages(400, {"detail": [rule]}) is None
