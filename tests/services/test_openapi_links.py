"""The committed OpenAPI document's links (services/api/openapi_links.py): each one names an operation, gives
exactly that operation's path parameters, and takes the id from a field every response of its source has; every
operation that takes an id is reached by one; schemathesis's stateful phase reads them all."""

import json
from collections.abc import Iterator
from typing import Any

import schemathesis
from schemathesis.core.result import Ok
from schemathesis.specs.openapi.stateful import collect_transitions

from services.api.export_openapi import DEFAULT_PATH
from services.api.openapi_links import RESOURCES

DOCUMENT: dict[str, Any] = json.loads(DEFAULT_PATH.read_text())
OPERATIONS: dict[str, dict[str, Any]] = {
    op["operationId"]: op for ops in DOCUMENT["paths"].values() for op in ops.values()
}
TYPES = {"string": str, "integer": int}


def _path_parameters(operation: dict[str, Any]) -> dict[str, dict[str, Any]]:
    return {p["name"]: p["schema"] for p in operation.get("parameters", []) if p["in"] == "path"}


def _links() -> Iterator[tuple[str, str, str, dict[str, Any]]]:
    """(source operation, status code, link name, link) for every link in the document."""
    for source, op in OPERATIONS.items():
        for code, response in op["responses"].items():
            for name, link in response.get("links", {}).items():
                yield source, code, name, link


def _deref(schema: dict[str, Any]) -> dict[str, Any]:
    while "$ref" in schema:
        schema = DOCUMENT["components"]["schemas"][schema["$ref"].removeprefix("#/components/schemas/")]
    return schema


def _field(schema: dict[str, Any], pointer: str) -> dict[str, Any]:
    """The schema of what ``pointer`` points at, failing unless every response that conforms to ``schema`` has it
    (each object key is a required property; an array index goes through the items' schema)."""
    for token in pointer.removeprefix("/").split("/"):
        schema = _deref(schema)
        if token.isdigit():
            assert schema["type"] == "array", (pointer, token)
            schema = schema["items"]
        else:
            assert token in schema.get("properties", {}), (pointer, token)
            assert token in schema.get("required", []), (pointer, token)
            schema = schema["properties"][token]
    return _deref(schema)


def test_the_links_are_the_resources_creates_and_lists_to_every_operation_that_takes_their_id() -> None:
    linked: dict[tuple[str, str], set[str]] = {}
    for source, code, name, _ in _links():
        linked.setdefault((source, code), set()).add(name)
    expected = {}
    for id_name, sources in RESOURCES.items():
        takes_id = {target for target, op in OPERATIONS.items() if id_name in _path_parameters(op)}
        assert takes_id, id_name
        for source in sources:
            [code] = [c for c in OPERATIONS[source]["responses"] if c.startswith("2")]
            assert code in (("201", "202") if source.startswith(("create_", "import_")) else ("200",)), source
            expected[source, code] = takes_id
    assert linked == expected
    assert sum(len(targets) for targets in linked.values()) == 34


def test_every_link_names_an_operation_with_its_path_parameters_and_a_field_of_the_response() -> None:
    links = list(_links())
    assert links
    for source, code, name, link in links:
        where = f"{source} {code} → {name}"
        assert set(link) <= {"operationId", "parameters", "description"}, where
        assert link["operationId"] == name and name in OPERATIONS, where
        parameters = _path_parameters(OPERATIONS[name])
        assert set(link["parameters"]) == set(parameters), where
        response_schema = OPERATIONS[source]["responses"][code]["content"]["application/json"]["schema"]
        expressions = {k: v for k, v in link["parameters"].items() if isinstance(v, str) and v.startswith("$")}
        assert len(expressions) == 1, where  # the id; any other path parameter is a constant
        for parameter, value in link["parameters"].items():
            expected_type = parameters[parameter]["type"]
            if parameter in expressions:
                assert value.startswith("$response.body#/"), where
                field = _field(response_schema, value.removeprefix("$response.body#"))
                assert value.endswith(f"/{parameter}"), where  # the id's field has the path parameter's name
                assert field["type"] == expected_type, where
            else:
                assert isinstance(value, TYPES[expected_type]), where
                assert value >= parameters[parameter].get("minimum", value), where


def test_every_operation_that_takes_a_path_parameter_is_reached_by_a_link() -> None:
    takes_one = {name for name, op in OPERATIONS.items() if _path_parameters(op)}
    reached = {link["operationId"] for _, _, _, link in _links()}
    assert takes_one == reached
    assert len(takes_one) == 17


def test_schemathesis_stateful_phase_reads_every_link() -> None:
    schema = schemathesis.openapi.from_dict(DOCUMENT)
    results = list(schema.get_all_operations())
    operations = [result.ok() for result in results if isinstance(result, Ok)]
    assert len(operations) == len(results)  # every operation loads
    transitions = collect_transitions(operations)  # raises on a link it cannot follow
    explicit = {
        (link.source.definition.raw["operationId"], link.status_code, link.name)
        for entry in transitions.operations.values()
        for link in entry.outgoing
    }
    assert explicit == {(source, code, name) for source, code, name, _ in _links()}
