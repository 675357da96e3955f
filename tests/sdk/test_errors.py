"""A 422's field errors read as the field, the message and the allowed range."""

from dexfactory_sdk.errors import FieldError


def test_a_bound_is_named_unless_the_message_already_says_it() -> None:
    low = FieldError.parse(
        {"loc": ["body", "num_trajectories"], "msg": "Input should be greater than or equal to 1", "ctx": {"ge": 1}}
    )
    assert str(low) == "num_trajectories: Input should be greater than or equal to 1"
    terse = FieldError.parse({"loc": ["body", "seed"], "msg": "Value error, out of range", "ctx": {"le": 2147483647}})
    assert str(terse) == "seed: Value error, out of range (allowed: ≤ 2147483647)"
    message = "String should match pattern '^[a-z]+$'"
    pattern = FieldError.parse({"loc": ["body", "dataset", "id"], "msg": message, "ctx": {"pattern": "^[a-z]+$"}})
    assert str(pattern) == "dataset.id: String should match pattern '^[a-z]+$'"
