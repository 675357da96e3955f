"""``dexfactory jobs|datasets|policies|bc-runs|evaluations …``: the CLI for a running server, over the SDK.

Every command talks to the API through ``dexfactory_sdk.Client`` (retries, idempotent POSTs, typed errors,
waits with a progress bar, resumable parallel downloads); none sends HTTP of its own. The server and key come
from ``--api-url`` / ``--api-key`` or ``DEXFACTORY_API_URL`` / ``DEXFACTORY_API_KEY``; the key is never
printed. ``--json`` prints one JSON document on stdout and nothing else there (progress bars and errors go to
stderr). An error is one line on stderr and an exit code per kind (``ExitCode``).
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from enum import IntEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, NoReturn

import typer
from dexfactory_sdk import (
    ApiConnectionError,
    ApiError,
    AuthenticationError,
    BadRequestError,
    Client,
    ConflictError,
    DexfactoryError,
    DownloadError,
    FieldError,
    InvalidIdError,
    NotFoundError,
    NotSupportedError,
    RateLimitError,
    ResourceFailedError,
    Retry,
    ServerError,
    ValidationError,
    WaitTimeoutError,
    models,
)
from pydantic import BaseModel
from pydantic import ValidationError as PydanticValidationError

from dexfactory import schema_numbers

if TYPE_CHECKING:
    from dexfactory.datasets import GenerationSpec


class ExitCode(IntEnum):
    """The exit status of a remote command, one per kind of failure (scripts can tell them apart)."""

    OK = 0
    ERROR = 1  # any other error answer of the API
    USAGE = 2  # click's own: an unknown option, a missing argument, a spec file that does not exist
    CONFIG = 3  # no API URL or no API key
    CONNECTION = 4  # the API could not be reached (after the retries)
    AUTH = 5  # 401 / 403: the key is missing on the server's side, wrong, or may not do this
    NOT_FOUND = 6  # 404: no such job, dataset, policy, BC run or evaluation (for this key's tenant)
    CONFLICT = 7  # 409: e.g. the dataset exists (no append), or the job has already ended
    INVALID = 8  # 422, a spec file not valid locally (the message names the field), an id no path can carry
    RATE_LIMITED = 9  # 429: too busy, the message says when to retry
    NOT_SUPPORTED = 10  # 501: e.g. downloads from a server whose store is a local folder
    SERVER = 11  # 5xx: the API failed (503: Redis or the store unreachable)
    BAD_REQUEST = 12  # 400
    FAILED = 13  # --wait saw the job / run / evaluation fail or be cancelled
    WAIT_TIMEOUT = 14  # --wait-timeout passed first
    DOWNLOAD = 15  # a dataset file could not be downloaded or failed its SHA-256 check
    INTERRUPTED = 130  # Ctrl-C (as a shell reports SIGINT)


EXIT_CODES_HELP = (
    "Exit codes: 0 ok, 1 other API error, 2 usage, 3 no API URL or key, 4 connection, 5 authentication (401/403), "
    "6 not found (404), 7 conflict (409), 8 invalid spec or request (422), 9 busy (429), 10 not supported (501), "
    "11 server error (5xx), 12 bad request (400), 13 waited-for run failed or cancelled, 14 wait timed out, "
    "15 download failed, 130 interrupted."
)

URL_HINT = "set DEXFACTORY_API_URL or pass --api-url (`make up` serves http://127.0.0.1:8000)"
KEY_HINT = "set DEXFACTORY_API_KEY or pass --api-key (`make up` writes a development key to .dexfactory/dev-api-key)"


# Options every remote command takes.
ApiUrl = Annotated[
    str | None,
    typer.Option(
        "--api-url", envvar="DEXFACTORY_API_URL", show_default=False, help="the API's base URL, e.g. http://host:8000"
    ),
]
ApiKey = Annotated[
    str | None,
    typer.Option(
        "--api-key",
        envvar="DEXFACTORY_API_KEY",
        show_default=False,
        show_envvar=True,
        help="the Bearer API key (never printed)",
    ),
]
AsJson = Annotated[
    bool, typer.Option("--json", help="print one JSON document on stdout (nothing else there) for scripts")
]
Retries = Annotated[
    int,
    typer.Option(
        min=1,
        max=20,
        envvar="DEXFACTORY_RETRIES",
        help="tries per request on connection errors, 429 and 5xx (backoff, honouring Retry-After)",
    ),
]
Limit = Annotated[int, typer.Option(min=1, help="list at most this many, newest first (pages fetched as needed)")]
ListAll = Annotated[bool, typer.Option("--all", help="list every one (ignores --limit)")]
Wait = Annotated[bool, typer.Option("--wait", help="wait until it ends, with a progress bar on stderr")]
WaitTimeout = Annotated[
    float | None, typer.Option(min=1.0, help="with --wait: give up after this many seconds (exit code 14)")
]
Progress = Annotated[bool, typer.Option(help="draw progress bars on stderr (with --wait and downloads)")]
SpecFile = Annotated[
    Path, typer.Argument(exists=True, dir_okay=False, readable=True, help="the spec as a YAML or JSON file")
]


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


def _fail(code: ExitCode, message: str) -> NoReturn:
    typer.echo(f"error: {_one_line(message)}", err=True)
    raise typer.Exit(int(code))


# Spec files (shared with ``dexfactory demo --spec``).


def read_spec_file(path: Path) -> dict[str, Any]:
    """A spec file's mapping: JSON (``.json``) or YAML (anything else; JSON is YAML too), UTF-8 (a BOM is
    allowed). Numbers are read as the API reads a body (``dexfactory.schema_numbers``): ``16.0`` is the integer
    16, so a file the server would accept passes the local check too. Exit code 8 when it is not readable as
    a mapping."""
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        _fail(ExitCode.INVALID, f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start}); save it as UTF-8")
    except OSError as exc:
        _fail(ExitCode.INVALID, f"{path}: cannot be read: {exc.strerror or exc}")
    data: Any
    if path.suffix.lower() == ".json":
        try:
            data = schema_numbers.loads(text)
        except ValueError as exc:
            _fail(ExitCode.INVALID, f"{path}: not valid JSON: {exc}")
    else:
        try:
            import yaml
        except ImportError:  # pragma: no cover - PyYAML ships with the dev setup
            _fail(ExitCode.INVALID, f"{path}: reading YAML needs PyYAML (pip install PyYAML); or give a .json file")
        try:
            data = schema_numbers.integral_floats(yaml.safe_load(text))
        except yaml.YAMLError as exc:
            _fail(ExitCode.INVALID, f"{path}: not valid YAML: {exc}")
    if data is None:
        data = {}
    if not isinstance(data, dict):
        _fail(ExitCode.INVALID, f"{path}: a spec is a mapping of fields, got {type(data).__name__}")
    return data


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


def field_errors(exc: PydanticValidationError, names: Mapping[str, str] | None = None) -> list[str]:
    """Each invalid value of a spec as ``field: message (allowed: range)``, named as the API's 422 names it
    (``spec`` for a rule across fields), or as ``names`` calls the field or a field it is inside (a command
    line option: ``{"render": "--size"}`` names ``render.width`` ``--size``)."""
    lines = []
    for item in exc.errors(include_url=False):
        error = FieldError.parse({**item, "loc": ("body", *item["loc"])})
        msg = error.msg.removeprefix("Value error, ")
        allowed = error.allowed
        if allowed and "pattern" in error.ctx and str(error.ctx["pattern"]) in msg:
            allowed = None  # the message quotes it already
        where = error.field if item["loc"] else "spec"
        where = next((n for f, n in (names or {}).items() if where == f or where.startswith(f + ".")), where)
        text = f"{where}: {msg}"
        lines.append(text + (f" (allowed: {allowed})" if allowed and allowed not in msg else ""))
    return lines


def invalid_spec(
    path: Path, kind: str, exc: PydanticValidationError, names: Mapping[str, str] | None = None
) -> NoReturn:
    _fail(ExitCode.INVALID, f"{path} is not a valid {kind}: " + "; ".join(field_errors(exc, names)))


def validated(
    path: Path,
    model: type[BaseModel],
    data: dict[str, Any],
    kind: str | None = None,
    names: Mapping[str, str] | None = None,
) -> BaseModel:
    try:
        return model.model_validate(data)
    except PydanticValidationError as exc:
        invalid_spec(path, kind or model.__name__, exc, names)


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


# Talking to the server.


def _describe(exc: DexfactoryError, url: str) -> tuple[ExitCode, str]:
    if isinstance(exc, InvalidIdError):  # refused before anything was sent
        return ExitCode.INVALID, f"invalid argument: {exc}"
    if isinstance(exc, ApiConnectionError):
        return ExitCode.CONNECTION, f"cannot reach the dexfactory API at {url} ({exc}); {URL_HINT}"
    if isinstance(exc, ValidationError):
        return ExitCode.INVALID, f"invalid request (422): {exc.message}"
    if isinstance(exc, AuthenticationError):
        return ExitCode.AUTH, f"the API at {url} refused the key ({exc.status_code}: {exc.message}); {KEY_HINT}"
    if isinstance(exc, NotFoundError):
        return ExitCode.NOT_FOUND, f"not found (404): {exc.message}"
    if isinstance(exc, ConflictError):
        return ExitCode.CONFLICT, f"conflict (409): {exc.message}"
    if isinstance(exc, RateLimitError):
        after = f"; retry after {exc.retry_after:g} s" if exc.retry_after is not None else ""
        return ExitCode.RATE_LIMITED, f"the factory is busy (429): {exc.message}{after}"
    if isinstance(exc, NotSupportedError):
        return ExitCode.NOT_SUPPORTED, f"not supported by this server (501): {exc.message}"
    if isinstance(exc, ServerError):
        return ExitCode.SERVER, f"the API failed ({exc.status_code}): {exc.message}"
    if isinstance(exc, BadRequestError):
        return ExitCode.BAD_REQUEST, f"bad request (400): {exc.message}"
    if isinstance(exc, ApiError):
        return ExitCode.ERROR, f"the API answered {exc.status_code}: {exc.message}"
    if isinstance(exc, ResourceFailedError):
        return ExitCode.FAILED, str(exc)
    if isinstance(exc, WaitTimeoutError):
        return ExitCode.WAIT_TIMEOUT, f"{exc} (it goes on running on the server)"
    if isinstance(exc, DownloadError):
        return ExitCode.DOWNLOAD, f"download failed: {exc} (run it again: complete files are kept)"
    return ExitCode.ERROR, str(exc)


@contextmanager
def connect(api_url: str | None, api_key: str | None, retries: int, as_json: bool) -> Iterator[Client]:
    """A client for the API, turning every SDK error into one line on stderr and its exit code. With ``--json``
    a run that ended badly is still printed (its last view) before the error."""
    url = (api_url or "").strip().rstrip("/")
    if not url:
        _fail(ExitCode.CONFIG, f"no API URL: {URL_HINT}")
    if "://" not in url:
        _fail(ExitCode.CONFIG, f"API URL {url!r} has no scheme (http:// or https://): {URL_HINT}")
    if not api_key:
        _fail(ExitCode.CONFIG, f"no API key: {KEY_HINT}")
    try:
        with Client(url, api_key, retry=Retry(attempts=retries)) as client:
            yield client
    except KeyboardInterrupt:
        _fail(ExitCode.INTERRUPTED, "interrupted: what was submitted goes on on the server (see its `get`)")
    except DexfactoryError as exc:
        resource = getattr(exc, "resource", None)
        if as_json and isinstance(resource, BaseModel):
            print_json(resource)
        code, message = _describe(exc, url)
        _fail(code, message)


def to_json(value: Any) -> Any:
    if isinstance(value, BaseModel):
        return value.model_dump(mode="json", by_alias=True)
    if isinstance(value, list | tuple):
        return [to_json(v) for v in value]
    if isinstance(value, dict):
        return {k: to_json(v) for k, v in value.items()}
    if isinstance(value, Path):
        return str(value)
    return value


def print_json(value: Any) -> None:
    typer.echo(json.dumps(to_json(value), indent=2, ensure_ascii=False))


def table(headers: Sequence[str], rows: Iterable[Sequence[object]]) -> str:
    """Plain-text columns, left-aligned, two spaces apart."""
    cells = [[str(h) for h in headers], *[["" if c is None else str(c) for c in r] for r in rows]]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in cells)


def fields(pairs: Iterable[tuple[str, object]]) -> str:
    shown = [(k, v) for k, v in pairs if v is not None and v != ""]
    width = max(len(k) for k, _ in shown)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in shown)


def when(value: Any) -> str:
    return "" if value is None else value.astimezone().strftime("%Y-%m-%d %H:%M:%S")  # local time


def take(items: Iterable[Any], limit: int, every: bool) -> list[Any]:
    return list(items) if every else list(itertools.islice(items, limit))


def page_size(limit: int, every: bool) -> int:
    return 100 if every else min(100, limit)


def emit(as_json: bool, value: Any, human: Callable[[], str]) -> None:
    if as_json:
        print_json(value)
    else:
        typer.echo(human())


# Jobs

jobs_app = typer.Typer(no_args_is_help=True, help="Generation jobs on a server.", epilog=EXIT_CODES_HELP)


def job_text(job: models.Job) -> str:
    p, r = job.progress, job.result
    eta = f"{p.eta_s:.0f} s" if p.eta_s is not None and job.state == "running" else None
    return fields(
        [
            ("job", job.job_id),
            ("state", job.state),
            ("dataset", job.dataset_id),
            ("policy", job.spec.policy),
            ("accepted", f"{p.accepted}/{p.target}"),
            ("attempts", p.attempted),
            ("yield", f"{p.yield_:.0%}"),
            ("shards", f"{p.shards_done}/{p.shards_total} done, {p.shards_running} running, {p.shards_failed} failed"),
            ("eta", eta),
            ("created", when(job.created_at)),
            ("updated", when(job.updated_at)),
            (
                "result",
                None
                if r is None
                else f"{r.accepted} accepted of {r.attempted} attempts; dataset "
                f"{r.dataset_id} now has {r.dataset_episodes} episodes",
            ),
            ("rejected", None if r is None else r.rejected_dataset_id),
            ("errors", "; ".join(job.errors)),
        ]
    )


def jobs_table(jobs: list[models.Job]) -> str:
    rows = [
        [
            j.job_id,
            j.state,
            j.dataset_id,
            f"{j.progress.accepted}/{j.progress.target}",
            f"{j.progress.yield_:.0%}",
            when(j.created_at),
        ]
        for j in jobs
    ]
    return table(["job", "state", "dataset", "accepted", "yield", "created"], rows) if rows else "no jobs"


@jobs_app.command("submit", epilog=EXIT_CODES_HELP)
def jobs_submit(
    spec_file: SpecFile,
    wait: Wait = False,
    wait_timeout: WaitTimeout = None,
    idempotency_key: Annotated[
        str | None,
        typer.Option(
            help="send this Idempotency-Key (default: a new one): running the same command again with it "
            "answers the same job instead of making a second"
        ),
    ] = None,
    progress: Progress = True,
    as_json: AsJson = False,
    api_url: ApiUrl = None,
    api_key: ApiKey = None,
    retries: Retries = 5,
) -> None:
    """Submit a generation job from a GenerationSpec file (YAML or JSON: docs/examples/job.yaml).

    The spec is checked locally first (every invalid field named with its allowed range, exit code 8), then
    sent as written: fields it leaves out take the server's defaults."""
    from dexfactory.datasets import GenerationSpec

    data = read_spec_file(spec_file)
    validated(spec_file, GenerationSpec, data)
    with connect(api_url, api_key, retries, as_json) as client:
        job = client.create_job(data, idempotency_key=idempotency_key)
        if not as_json:
            typer.echo(f"submitted job {job.job_id} ({job.state}) into dataset {job.dataset_id}", err=wait)
        if wait:
            job = job.wait(progress=progress, timeout=wait_timeout)
        if as_json:
            print_json(job)
        elif wait:
            typer.echo(job_text(job))
        else:
            typer.echo(f"follow it: dexfactory jobs get {job.job_id}")


@jobs_app.command("ls", epilog=EXIT_CODES_HELP)
def jobs_ls(
    state: Annotated[models.RunStatus | None, typer.Option(help="only jobs in this state")] = None,
    limit: Limit = 20,
    every: ListAll = False,
    as_json: AsJson = False,
    api_url: ApiUrl = None,
    api_key: ApiKey = None,
    retries: Retries = 5,
) -> None:
    """List the key's jobs, newest first."""
    with connect(api_url, api_key, retries, as_json) as client:
        items = take(client.list_jobs(state=state, page_size=page_size(limit, every)), limit, every)
        emit(as_json, items, lambda: jobs_table(items))


@jobs_app.command("get", epilog=EXIT_CODES_HELP)
def jobs_get(
    job_id: Annotated[str, typer.Argument(help="the job's id (job-…)")],
    wait: Wait = False,
    wait_timeout: WaitTimeout = None,
    progress: Progress = True,
    as_json: AsJson = False,
    api_url: ApiUrl = None,
    api_key: ApiKey = None,
    retries: Retries = 5,
) -> None:
    """A job's state and progress: shards, attempts, accepted, yield, ETA, errors, result."""
    with connect(api_url, api_key, retries, as_json) as client:
        job = client.get_job(job_id)
        if wait:
            job = job.wait(progress=progress, timeout=wait_timeout)
        emit(as_json, job, lambda: job_text(job))


@jobs_app.command("cancel", epilog=EXIT_CODES_HELP)
def jobs_cancel(
    job_id: Annotated[str, typer.Argument(help="the job's id (job-…)")],
    as_json: AsJson = False,
    api_url: ApiUrl = None,
    api_key: ApiKey = None,
    retries: Retries = 5,
) -> None:
    """Cancel a queued or running job (an ended one is a conflict, exit code 7)."""
    with connect(api_url, api_key, retries, as_json) as client:
        job = client.cancel_job(job_id)
        emit(as_json, job, lambda: f"job {job.job_id} {job.state}")


# Datasets

datasets_app = typer.Typer(no_args_is_help=True, help="Datasets on a server.", epilog=EXIT_CODES_HELP)


def _size(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    raise AssertionError("unreachable")


@datasets_app.command("ls", epilog=EXIT_CODES_HELP)
def datasets_ls(
    limit: Limit = 20,
    every: ListAll = False,
    as_json: AsJson = False,
    api_url: ApiUrl = None,
    api_key: ApiKey = None,
    retries: Retries = 5,
) -> None:
    """List the key's datasets: episodes, frames, yield, the jobs that wrote them."""
    with connect(api_url, api_key, retries, as_json) as client:
        items = take(client.list_datasets(page_size=page_size(limit, every)), limit, every)
        rows = [[d.dataset_id, d.episodes, d.frames, f"{d.yield_:.0%}", len(d.jobs), when(d.updated_at)] for d in items]
        emit(
            as_json,
            items,
            lambda: (
                table(["dataset", "episodes", "frames", "yield", "jobs", "updated"], rows) if rows else "no datasets"
            ),
        )


@datasets_app.command("get", epilog=EXIT_CODES_HELP)
def datasets_get(
    dataset_id: Annotated[str, typer.Argument(help="the dataset's id")],
    as_json: AsJson = False,
    api_url: ApiUrl = None,
    api_key: ApiKey = None,
    retries: Retries = 5,
) -> None:
    """A dataset's manifest: counts, cameras, jobs, policies, files (with --json: everything, SHA-256s too)."""
    with connect(api_url, api_key, retries, as_json) as client:
        m = client.get_dataset(dataset_id)

        def human() -> str:
            counts = ", ".join(f"{k} {v}" for k, v in m.counts.items())
            return fields(
                [
                    ("dataset", m.dataset_id),
                    ("kind", m.kind),
                    ("episodes", m.info.get("total_episodes")),
                    ("frames", m.info.get("total_frames")),
                    ("counts", counts),
                    ("cameras", ", ".join(m.cameras)),
                    ("jobs", ", ".join(str(j.get("job_id", "?")) for j in m.jobs)),
                    ("policies", ", ".join(m.policies)),
                    ("files", f"{len(m.files)} ({_size(sum(f.size for f in m.files.values()))})"),
                    ("code", m.code_version),
                    ("updated", when(m.updated_at)),
                ]
            )

        emit(as_json, m, human)


@datasets_app.command("download", epilog=EXIT_CODES_HELP)
def datasets_download(
    dataset_id: Annotated[str, typer.Argument(help="the dataset's id")],
    dest: Annotated[
        Path | None, typer.Argument(help="folder to download into (default: ./<dataset id>)", show_default=False)
    ] = None,
    workers: Annotated[int, typer.Option(min=1, max=64, help="files downloaded in parallel")] = 8,
    progress: Progress = True,
    as_json: AsJson = False,
    api_url: ApiUrl = None,
    api_key: ApiKey = None,
    retries: Retries = 5,
) -> None:
    """Download a dataset (LeRobot v3.0 layout) in parallel: each file's SHA-256 checked before it takes its
    name, complete files kept and partial ones resumed when run again, expired URLs renewed. The folder then
    opens with dexfactory.datasets.open(folder) or LeRobotDataset."""
    target = dest if dest is not None else Path(dataset_id)
    with connect(api_url, api_key, retries, as_json) as client:
        report = client.download_dataset_report(dataset_id, target, workers=workers, progress=progress)
        summary = {
            "dataset_id": dataset_id,
            "path": str(report.root),
            "downloaded": report.downloaded,
            "resumed": report.resumed,
            "skipped": report.skipped,
            "url_refreshes": report.refreshes,
        }
        emit(
            as_json,
            summary,
            lambda: (
                f"downloaded {dataset_id} to {report.root}: {len(report.downloaded)} files fetched "
                f"({len(report.resumed)} resumed), {len(report.skipped)} already complete"
            ),
        )


# Policies (residual RL)

policies_app = typer.Typer(no_args_is_help=True, help="Residual RL policies on a server.", epilog=EXIT_CODES_HELP)


def policy_text(p: models.Policy) -> str:
    last = p.learning_curve[-1] if p.learning_curve else {}
    latest = None
    if "residual_success" in last:
        latest = f"residual {last['residual_success']:.0%} vs reference {last.get('reference_success', 0):.0%}"
    return fields(
        [
            ("policy", p.policy_id),
            ("status", p.status),
            ("timesteps", f"{p.timesteps_done}/{p.spec.total_timesteps}"),
            ("latest eval", latest),
            ("checkpoint", None if not p.checkpoint else p.checkpoint.get("key")),
            ("evaluations", len(p.evaluations) or None),
            ("created", when(p.created_at)),
            ("error", p.error),
        ]
    )


@policies_app.command("train", epilog=EXIT_CODES_HELP)
def policies_train(
    spec_file: SpecFile,
    wait: Wait = False,
    wait_timeout: WaitTimeout = None,
    progress: Progress = True,
    as_json: AsJson = False,
    api_url: ApiUrl = None,
    api_key: ApiKey = None,
    retries: Retries = 5,
) -> None:
    """Train a residual policy on the server from a TrainingSpec file (YAML or JSON; {} for the defaults)."""
    data = read_spec_file(spec_file)
    validated(spec_file, models.TrainingSpec, data)
    with connect(api_url, api_key, retries, as_json) as client:
        policy = client.create_policy(data)
        if not as_json:
            typer.echo(f"submitted policy {policy.policy_id} ({policy.status})", err=wait)
        if wait:
            policy = policy.wait(progress=progress, timeout=wait_timeout)
        if as_json:
            print_json(policy)
        elif wait:
            typer.echo(policy_text(policy))
        else:
            typer.echo(f"follow it: dexfactory policies get {policy.policy_id}")


@policies_app.command("ls", epilog=EXIT_CODES_HELP)
def policies_ls(
    limit: Limit = 20,
    every: ListAll = False,
    as_json: AsJson = False,
    api_url: ApiUrl = None,
    api_key: ApiKey = None,
    retries: Retries = 5,
) -> None:
    """List the key's policies, newest first."""
    with connect(api_url, api_key, retries, as_json) as client:
        items = take(client.list_policies(page_size=page_size(limit, every)), limit, every)
        rows = [
            [p.policy_id, p.status, f"{p.timesteps_done}/{p.spec.total_timesteps}", when(p.created_at)] for p in items
        ]
        emit(
            as_json, items, lambda: table(["policy", "status", "timesteps", "created"], rows) if rows else "no policies"
        )


@policies_app.command("get", epilog=EXIT_CODES_HELP)
def policies_get(
    policy_id: Annotated[str, typer.Argument(help="the policy's id")],
    wait: Wait = False,
    wait_timeout: WaitTimeout = None,
    progress: Progress = True,
    as_json: AsJson = False,
    api_url: ApiUrl = None,
    api_key: ApiKey = None,
    retries: Retries = 5,
) -> None:
    """A policy's status, timesteps, latest held-out evaluation and checkpoint (--json: the learning curve)."""
    with connect(api_url, api_key, retries, as_json) as client:
        policy = client.get_policy(policy_id)
        if wait:
            policy = policy.wait(progress=progress, timeout=wait_timeout)
        emit(as_json, policy, lambda: policy_text(policy))


# BC runs

bc_runs_app = typer.Typer(no_args_is_help=True, help="Behaviour-cloning runs on a server.", epilog=EXIT_CODES_HELP)


def bc_run_text(run: models.BCRun) -> str:
    last = run.curves[-1] if run.curves else {}
    losses = ", ".join(f"{k} {v:.4g}" for k, v in last.items() if "loss" in k and isinstance(v, int | float))
    return fields(
        [
            ("run", run.run_id),
            ("status", run.status),
            ("datasets", ", ".join(f"{d.id}×{d.weight:g}" for d in run.spec.datasets)),
            ("epochs", f"{run.epochs_done}/{run.spec.optimisation.epochs} ({run.progress:.0%})"),
            ("samples", run.samples_seen),
            ("last losses", losses),
            ("init from", run.spec.init_from),
            ("checkpoint", None if run.checkpoint is None else run.checkpoint.key),
            ("evaluations", ", ".join(run.evaluations)),
            ("created", when(run.created_at)),
            ("error", run.error),
        ]
    )


@bc_runs_app.command("submit", epilog=EXIT_CODES_HELP)
def bc_runs_submit(
    spec_file: SpecFile,
    wait: Wait = False,
    wait_timeout: WaitTimeout = None,
    progress: Progress = True,
    as_json: AsJson = False,
    api_url: ApiUrl = None,
    api_key: ApiKey = None,
    retries: Retries = 5,
) -> None:
    """Start a vision BC run from a BCRunSpec file (YAML or JSON: datasets with weights, inputs, model, ...)."""
    data = read_spec_file(spec_file)
    validated(spec_file, models.BCRunSpec, data)
    with connect(api_url, api_key, retries, as_json) as client:
        run = client.create_bc_run(data)
        if not as_json:
            typer.echo(f"submitted BC run {run.run_id} ({run.status})", err=wait)
        if wait:
            run = run.wait(progress=progress, timeout=wait_timeout)
        if as_json:
            print_json(run)
        elif wait:
            typer.echo(bc_run_text(run))
        else:
            typer.echo(f"follow it: dexfactory bc-runs get {run.run_id}")


@bc_runs_app.command("ls", epilog=EXIT_CODES_HELP)
def bc_runs_ls(
    status: Annotated[models.RunStatus | None, typer.Option(help="only runs with this status")] = None,
    limit: Limit = 20,
    every: ListAll = False,
    as_json: AsJson = False,
    api_url: ApiUrl = None,
    api_key: ApiKey = None,
    retries: Retries = 5,
) -> None:
    """List the key's BC runs, newest first."""
    with connect(api_url, api_key, retries, as_json) as client:
        items = take(client.list_bc_runs(status=status, page_size=page_size(limit, every)), limit, every)
        rows = [
            [
                r.run_id,
                r.status,
                f"{r.epochs_done}/{r.spec.optimisation.epochs}",
                ", ".join(d.id for d in r.spec.datasets),
                when(r.created_at),
            ]
            for r in items
        ]
        emit(
            as_json,
            items,
            lambda: table(["run", "status", "epochs", "datasets", "created"], rows) if rows else "no BC runs",
        )


@bc_runs_app.command("get", epilog=EXIT_CODES_HELP)
def bc_runs_get(
    run_id: Annotated[str, typer.Argument(help="the run's id (bc-…)")],
    wait: Wait = False,
    wait_timeout: WaitTimeout = None,
    progress: Progress = True,
    as_json: AsJson = False,
    api_url: ApiUrl = None,
    api_key: ApiKey = None,
    retries: Retries = 5,
) -> None:
    """A BC run's status, epochs, latest losses and checkpoint (--json: curves and manifests too)."""
    with connect(api_url, api_key, retries, as_json) as client:
        run = client.get_bc_run(run_id)
        if wait:
            run = run.wait(progress=progress, timeout=wait_timeout)
        emit(as_json, run, lambda: bc_run_text(run))


@bc_runs_app.command("cancel", epilog=EXIT_CODES_HELP)
def bc_runs_cancel(
    run_id: Annotated[str, typer.Argument(help="the run's id (bc-…)")],
    as_json: AsJson = False,
    api_url: ApiUrl = None,
    api_key: ApiKey = None,
    retries: Retries = 5,
) -> None:
    """Cancel a queued or running BC run (an ended one is a conflict, exit code 7)."""
    with connect(api_url, api_key, retries, as_json) as client:
        run = client.cancel_bc_run(run_id)
        emit(as_json, run, lambda: f"BC run {run.run_id} {run.status}")


# Evaluations

evaluations_app = typer.Typer(
    no_args_is_help=True, help="Closed-loop policy evaluations on a server.", epilog=EXIT_CODES_HELP
)


def results_text(results: models.EvaluationResults) -> str:
    """The seed's Table form, as ``dexfactory evaluate`` prints it: one line per object, then the groups."""
    width = max([len(o.name) for o in results.objects] + [5])
    lines = [f"{'object':<{width}}  group  success"]
    lines += [f"{o.name:<{width}}  {o.group:<5}  {o.table}" for o in results.objects]
    lines += [f"{'all ' + g:<{width}}  {g:<5}  {r.table}" for g, r in results.groups.items()]
    return "\n".join(lines)


def evaluation_text(e: models.Evaluation) -> str:
    policy = e.spec.policy.kind + (f" {e.spec.policy.id}" if e.spec.policy.id else "")
    domain = e.spec.domain if isinstance(e.spec.domain, str) else "custom"
    head = fields(
        [
            ("evaluation", e.evaluation_id),
            ("status", e.status),
            ("policy", policy),
            ("domain", domain),
            ("trials", f"{e.progress.trials_done}/{e.progress.trials_total}"),
            ("created", when(e.created_at)),
            ("error", e.error),
        ]
    )
    return head if e.results is None else f"{head}\n\n{results_text(e.results)}"


@evaluations_app.command("submit", epilog=EXIT_CODES_HELP)
def evaluations_submit(
    spec_file: SpecFile,
    wait: Wait = False,
    wait_timeout: WaitTimeout = None,
    progress: Progress = True,
    as_json: AsJson = False,
    api_url: ApiUrl = None,
    api_key: ApiKey = None,
    retries: Retries = 5,
) -> None:
    """Evaluate a policy in closed loop from an EvaluationSpec file (YAML or JSON: policy, objects, domain,
    trials, seed); with --wait it prints the success table."""
    data = read_spec_file(spec_file)
    validated(spec_file, models.EvaluationSpec, data)
    with connect(api_url, api_key, retries, as_json) as client:
        evaluation = client.create_evaluation(data)
        if not as_json:
            typer.echo(f"submitted evaluation {evaluation.evaluation_id} ({evaluation.status})", err=wait)
        if wait:
            evaluation = evaluation.wait(progress=progress, timeout=wait_timeout)
        if as_json:
            print_json(evaluation)
        elif wait:
            typer.echo(evaluation_text(evaluation))
        else:
            typer.echo(f"follow it: dexfactory evaluations get {evaluation.evaluation_id}")


@evaluations_app.command("ls", epilog=EXIT_CODES_HELP)
def evaluations_ls(
    limit: Limit = 20,
    every: ListAll = False,
    as_json: AsJson = False,
    api_url: ApiUrl = None,
    api_key: ApiKey = None,
    retries: Retries = 5,
) -> None:
    """List the key's evaluations, newest first."""
    with connect(api_url, api_key, retries, as_json) as client:
        items = take(client.list_evaluations(page_size=page_size(limit, every)), limit, every)
        rows = [
            [
                e.evaluation_id,
                e.status,
                e.spec.policy.kind + (f" {e.spec.policy.id}" if e.spec.policy.id else ""),
                f"{e.progress.trials_done}/{e.progress.trials_total}",
                when(e.created_at),
            ]
            for e in items
        ]
        emit(
            as_json,
            items,
            lambda: table(["evaluation", "status", "policy", "trials", "created"], rows) if rows else "no evaluations",
        )


@evaluations_app.command("get", epilog=EXIT_CODES_HELP)
def evaluations_get(
    evaluation_id: Annotated[str, typer.Argument(help="the evaluation's id")],
    wait: Wait = False,
    wait_timeout: WaitTimeout = None,
    progress: Progress = True,
    as_json: AsJson = False,
    api_url: ApiUrl = None,
    api_key: ApiKey = None,
    retries: Retries = 5,
) -> None:
    """An evaluation's status and, once done, its success table per object and per group (ID, OOD)."""
    with connect(api_url, api_key, retries, as_json) as client:
        evaluation = client.get_evaluation(evaluation_id)
        if wait:
            evaluation = evaluation.wait(progress=progress, timeout=wait_timeout)
        emit(as_json, evaluation, lambda: evaluation_text(evaluation))


@evaluations_app.command("cancel", epilog=EXIT_CODES_HELP)
def evaluations_cancel(
    evaluation_id: Annotated[str, typer.Argument(help="the evaluation's id")],
    as_json: AsJson = False,
    api_url: ApiUrl = None,
    api_key: ApiKey = None,
    retries: Retries = 5,
) -> None:
    """Cancel an evaluation: a queued one at once, a running one between trials (ended: exit code 7)."""
    with connect(api_url, api_key, retries, as_json) as client:
        evaluation = client.cancel_evaluation(evaluation_id)
        emit(as_json, evaluation, lambda: f"evaluation {evaluation.evaluation_id} {evaluation.status}")


def register(app: typer.Typer) -> None:
    """Add the remote sub-apps to the ``dexfactory`` app."""
    app.add_typer(jobs_app, name="jobs")
    app.add_typer(datasets_app, name="datasets")
    app.add_typer(policies_app, name="policies")
    app.add_typer(bc_runs_app, name="bc-runs")
    app.add_typer(evaluations_app, name="evaluations")
