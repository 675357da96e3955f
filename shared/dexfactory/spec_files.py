"""Spec files as the command line reads them: ``dexfactory demo --spec`` and ``dexfactory evaluate`` here, and
the remote commands' ``jobs submit`` … (``dexfactory_cli.remote``) before they send one. An invalid value is
named by its field (or by the option that gave it) with its allowed range; the exit code is 8 (``INVALID``).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

import typer
from pydantic import BaseModel
from pydantic import ValidationError as PydanticValidationError

from dexfactory import schema_numbers

if TYPE_CHECKING:
    from dexfactory.datasets import GenerationSpec

#: The exit code of a spec file that is not valid (the remote commands' ``ExitCode.INVALID``).
INVALID = 8


def fail(code: int, message: str) -> NoReturn:
    """One line on stderr (``error: …``), then exit with ``code``."""
    typer.echo("error: " + " ".join(str(message).split()), err=True)
    raise typer.Exit(int(code))


def read_spec_file(path: Path) -> dict[str, Any]:
    """A spec file's mapping: JSON (``.json``) or YAML (anything else; JSON is YAML too), UTF-8 (a BOM is
    allowed). Numbers are read as the API reads a body (``dexfactory.schema_numbers``): ``16.0`` is the integer
    16, so a file the server would accept passes the local check too. Exit code 8 when it is not readable as
    a mapping."""
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        fail(INVALID, f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start}); save it as UTF-8")
    except OSError as exc:
        fail(INVALID, f"{path}: cannot be read: {exc.strerror or exc}")
    data: Any
    if path.suffix.lower() == ".json":
        try:
            data = schema_numbers.loads(text)
        except ValueError as exc:
            fail(INVALID, f"{path}: not valid JSON: {exc}")
    else:
        import yaml

        try:
            data = schema_numbers.integral_floats(yaml.safe_load(text))
        except yaml.YAMLError as exc:
            fail(INVALID, f"{path}: not valid YAML: {exc}")
    if data is None:
        data = {}
    if not isinstance(data, dict):
        fail(INVALID, f"{path}: a spec is a mapping of fields, got {type(data).__name__}")
    return data


#: How a validation error's context states the allowed range or rule (as the SDK's ``FieldError`` says a 422's).
BOUNDS = {"ge": "≥", "gt": ">", "le": "≤", "lt": "<"}
RULES = {
    "pattern": "matching {}",
    "expected": "one of {}",
    "min_length": "at least {} long",
    "max_length": "at most {} long",
}


def allowed(ctx: Mapping[str, Any]) -> str | None:
    bounds = [f"{sign} {ctx[key]}" for key, sign in BOUNDS.items() if key in ctx]
    if bounds:
        return " and ".join(bounds)
    return next((words.format(ctx[key]) for key, words in RULES.items() if key in ctx), None)


def field_errors(exc: PydanticValidationError, names: Mapping[str, str] | None = None) -> list[str]:
    """Each invalid value of a spec as ``field: message (allowed: range)``, named as the API's 422 names it
    (``spec`` for a rule across fields), or as ``names`` calls the field or a field it is inside (a command
    line option: ``{"render": "--size"}`` names ``render.width`` ``--size``)."""
    lines = []
    for item in exc.errors(include_url=False):
        msg = str(item["msg"]).removeprefix("Value error, ")
        ctx = item.get("ctx") or {}
        rule = allowed(ctx)
        if rule and "pattern" in ctx and str(ctx["pattern"]) in msg:
            rule = None  # the message quotes it already
        where = ".".join(str(part) for part in item["loc"]) or "spec"
        where = next((n for f, n in (names or {}).items() if where == f or where.startswith(f + ".")), where)
        lines.append(f"{where}: {msg}" + (f" (allowed: {rule})" if rule and rule not in msg else ""))
    return lines


def validated(
    path: Path,
    model: type[BaseModel],
    data: dict[str, Any],
    kind: str | None = None,
    names: Mapping[str, str] | None = None,
) -> BaseModel:
    """``data`` as ``model``; exit code 8 naming every invalid field when it is not one."""
    try:
        return model.model_validate(data)
    except PydanticValidationError as exc:
        fail(INVALID, f"{path} is not a valid {kind or model.__name__}: " + "; ".join(field_errors(exc, names)))


#: The fields of a GenerationSpec that ``dexfactory demo``'s options set, by the API's name of the field.
DEMO_OPTIONS = {
    "num_trajectories": "--count",
    "seed": "--seed",
    "shard_size": "--shard-size",
    "keep_rejected": "--keep-rejected",
    "scene.hand": "--hand",
    "render": "--size",
    "dataset.id": "--dataset",
    "dataset.append": "--append",
}


def demo_spec(
    path: Path,
    ctx: typer.Context,
    count: int,
    seed: int,
    dataset: str | None,
    hand: str,
    size: int,
    shard_size: int,
    keep_rejected: bool,
    append: bool,
) -> GenerationSpec:
    """``dexfactory demo --spec``: the file's job, with the demo options given on the command line (or in the
    environment) written over its fields; options left at their defaults change nothing. A spec that names no
    dataset gets demo's ``demo-n<count>-s<seed>``."""
    from dexfactory.datasets import GenerationSpec

    data = read_spec_file(path)
    explicit = {"COMMANDLINE", "ENVIRONMENT"}  # typer's ParameterSource (it carries its own click)
    given = [
        n
        for n in ("count", "seed", "dataset", "hand", "size", "shard_size", "keep_rejected", "append")
        if getattr(ctx.get_parameter_source(n), "name", None) in explicit
    ]

    def section(name: str) -> dict[str, Any]:
        value = data.get(name)
        return dict(value) if isinstance(value, dict) else {}

    # An invalid value an option gave is named by the option ("--size: ..."), one from the file by its field.
    names = {f: o for f, o in DEMO_OPTIONS.items() if o.removeprefix("--").replace("-", "_") in given}
    flat = {"count": "num_trajectories", "seed": "seed", "shard_size": "shard_size", "keep_rejected": "keep_rejected"}
    values = {"count": count, "seed": seed, "shard_size": shard_size, "keep_rejected": keep_rejected}
    for name in given:
        if name in flat:
            data[flat[name]] = values[name]
    if "hand" in given:
        data["scene"] = {**section("scene"), "hand": hand}
    if "size" in given:
        data["render"] = {**section("render"), "width": size, "height": size}
    if "dataset" in given or "append" in given or not data.get("dataset"):
        target = section("dataset")
        if "dataset" in given:
            target["id"] = dataset
        if "append" in given:
            target["append"] = append
        if not target.get("id"):
            first = validated(path, GenerationSpec, {**data, "dataset": None}, "GenerationSpec", names)
            assert isinstance(first, GenerationSpec)
            target["id"] = f"demo-n{first.num_trajectories}-s{first.seed}"
        data["dataset"] = target
    spec = validated(path, GenerationSpec, data, "GenerationSpec", names)
    assert isinstance(spec, GenerationSpec)
    overridden = ", ".join("--" + n.replace("_", "-") for n in given)
    typer.echo(f"spec {path}" + (f" (overridden by {overridden})" if given else ""))
    return spec
