"""``dexfactory jobs|datasets|policies|bc-runs|evaluations …``: the CLI for a running server, over the SDK.

``group`` builds a resource's commands from its row of the SDK's table (``dexfactory_sdk.table``) and its
``View`` (``dexfactory_cli.groups``: how the group shows it): ``submit`` (``train`` for policies) where the
row creates, ``ls``, ``get`` (with ``--wait`` where it runs), ``cancel`` where it cancels; ``datasets
download`` is its own.

Every command talks to the API through ``dexfactory_sdk.Client`` (retries, idempotent POSTs, typed errors,
waits with a progress bar, resumable parallel downloads); none sends HTTP of its own. The server and key come
from ``--api-url`` / ``--api-key`` or ``DEXFACTORY_API_URL`` / ``DEXFACTORY_API_KEY``; the key is never
printed. ``--json`` prints one JSON document on stdout and nothing else there (progress bars and errors go to
stderr). An error is one line on stderr and an exit code per kind (``ExitCode``).
"""

from __future__ import annotations

import itertools
import json
import sys
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import AbstractContextManager, contextmanager
from dataclasses import dataclass, field
from enum import IntEnum
from inspect import Parameter, Signature
from pathlib import Path
from typing import Annotated, Any

import typer
from dexfactory.spec_files import INVALID as INVALID_SPEC
from dexfactory.spec_files import fail, read_spec_file, validated
from dexfactory_sdk import (
    ApiConnectionError,
    ApiError,
    AuthenticationError,
    BadRequestError,
    Client,
    ConflictError,
    DexfactoryError,
    DownloadError,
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
from dexfactory_sdk.table import Resource
from pydantic import BaseModel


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
    INVALID = INVALID_SPEC  # 422, a spec file not valid locally (the message names the field), an id no path can carry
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
CONNECTION_OPTIONS = [
    ("as_json", AsJson, False),
    ("api_url", ApiUrl, None),
    ("api_key", ApiKey, None),
    ("retries", Retries, 5),
]


# Talking to the server.


#: What an SDK error says (one line on stderr) and its exit code: the first row whose class the error is.
ERRORS: list[tuple[type[DexfactoryError], ExitCode, str]] = [
    (InvalidIdError, ExitCode.INVALID, "invalid argument: {e}"),  # refused before anything was sent
    (ApiConnectionError, ExitCode.CONNECTION, "cannot reach the dexfactory API at {url} ({e}); " + URL_HINT),
    (ValidationError, ExitCode.INVALID, "invalid request (422): {e.message}"),
    (
        AuthenticationError,
        ExitCode.AUTH,
        "the API at {url} refused the key ({e.status_code}: {e.message}); " + KEY_HINT,
    ),
    (NotFoundError, ExitCode.NOT_FOUND, "not found (404): {e.message}"),
    (ConflictError, ExitCode.CONFLICT, "conflict (409): {e.message}"),
    (RateLimitError, ExitCode.RATE_LIMITED, "the factory is busy (429): {e.message}{after}"),
    (NotSupportedError, ExitCode.NOT_SUPPORTED, "not supported by this server (501): {e.message}"),
    (ServerError, ExitCode.SERVER, "the API failed ({e.status_code}): {e.message}"),
    (BadRequestError, ExitCode.BAD_REQUEST, "bad request (400): {e.message}"),
    (ApiError, ExitCode.ERROR, "the API answered {e.status_code}: {e.message}"),
    (ResourceFailedError, ExitCode.FAILED, "{e}"),
    (WaitTimeoutError, ExitCode.WAIT_TIMEOUT, "{e} (it goes on running on the server)"),
    (DownloadError, ExitCode.DOWNLOAD, "download failed: {e} (run it again: complete files are kept)"),
    (DexfactoryError, ExitCode.ERROR, "{e}"),
]


def _describe(exc: DexfactoryError, url: str) -> tuple[ExitCode, str]:
    retry_after = getattr(exc, "retry_after", None)
    after = f"; retry after {retry_after:g} s" if retry_after is not None else ""
    code, words = next((code, words) for kind, code, words in ERRORS if isinstance(exc, kind))
    return code, words.format(e=exc, url=url, after=after)


@contextmanager
def connect(api_url: str | None, api_key: str | None, retries: int, as_json: bool) -> Iterator[Client]:
    """A client for the API, turning every SDK error into one line on stderr and its exit code. With ``--json``
    a run that ended badly is still printed (its last view) before the error."""
    url = (api_url or "").strip().rstrip("/")
    if not url:
        fail(ExitCode.CONFIG, f"no API URL: {URL_HINT}")
    if "://" not in url:
        fail(ExitCode.CONFIG, f"API URL {url!r} has no scheme (http:// or https://): {URL_HINT}")
    if not api_key:
        fail(ExitCode.CONFIG, f"no API key: {KEY_HINT}")
    try:
        with Client(url, api_key, retry=Retry(attempts=retries)) as client:
            yield client
    except KeyboardInterrupt:
        fail(ExitCode.INTERRUPTED, "interrupted: what was submitted goes on on the server (see its `get`)")
    except DexfactoryError as exc:
        resource = getattr(exc, "resource", None)
        if as_json and isinstance(resource, BaseModel):
            print_json(resource)
        fail(*_describe(exc, url))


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


def emit(as_json: bool, value: Any, human: Callable[[], str]) -> None:
    if as_json:
        print_json(value)
    else:
        typer.echo(human())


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


# A group: how it shows its resource, and its commands.


@dataclass(frozen=True)
class View:
    """How the CLI shows one row of the SDK's resource table: its group's help, the columns of ``ls``, the
    text of ``get`` (and of ``submit --wait``), and its commands' help where it says more than the default."""

    row: Resource
    help: str
    columns: dict[str, Callable[[Any], object]]
    text: Callable[[Any], str]
    docs: dict[str, str] = field(default_factory=dict)  # by command: submit, ls, get, cancel
    plural: str = ""  # in words, when not the kind with an "s"
    id_hint: str = ""  # what its ids look like ("job-…")
    submit: str = "submit"
    filter_help: str = ""
    local_spec: Callable[[], type[BaseModel]] | None = None  # the spec's local check, when not the SDK's model
    submitted: Callable[[Any], str] = lambda _: ""  # said after "submitted <kind> <id> (<state>)"


# The groups, built from the views.

Session = Callable[[], AbstractContextManager[Client]]


def command(
    group: typer.Typer, name: str, doc: str, options: list[tuple[str, Any, Any]], body: Callable[..., None]
) -> None:
    """``body(session, as_json, **options)`` as the command ``name``: its ``options`` (name, typer annotation,
    default), then the connection options every remote command takes; ``session()`` connects."""
    every = [*options, *CONNECTION_OPTIONS]
    params = [Parameter(n, Parameter.KEYWORD_ONLY, annotation=a, default=d) for n, a, d in every]

    def run(as_json: bool, api_url: str | None, api_key: str | None, retries: int, **values: Any) -> None:
        body(lambda: connect(api_url, api_key, retries, as_json), as_json, **values)

    run.__signature__ = Signature(params)  # type: ignore[attr-defined]
    run.__doc__ = doc
    group.command(name, epilog=EXIT_CODES_HELP)(run)


def group(view: View) -> typer.Typer:
    row, name = view.row, view.row.path.strip("/")
    plural = view.plural or f"{row.kind}s"
    app = typer.Typer(no_args_is_help=True, help=view.help, epilog=EXIT_CODES_HELP)
    id_help = f"the {row.kind}'s id" + (f" ({view.id_hint})" if view.id_hint else "")
    by_id = (row.id_field, Annotated[str, typer.Argument(help=id_help)], Parameter.empty)
    waiting = [("wait", Wait, False), ("wait_timeout", WaitTimeout, None), ("progress", Progress, True)]

    def state(item: Any) -> str:
        return str(getattr(item, row.state))

    def ended(item: Any, wait: bool, wait_timeout: float | None, progress: bool) -> Any:
        return item.wait(progress=progress, timeout=wait_timeout) if wait else item

    def submit(session: Session, as_json: bool, spec_file: Path, **o: Any) -> None:
        data = read_spec_file(spec_file)  # checked before anything else: no server needed to refuse it
        assert row.spec is not None
        validated(spec_file, view.local_spec() if view.local_spec else row.spec, data)
        key = {"idempotency_key": o.pop("idempotency_key")} if row.deduplicated else {}
        with session() as client:
            item = getattr(client, row.method("create"))(data, **key)
            if not as_json:
                typer.echo(f"submitted {row.kind} {item.id} ({state(item)}){view.submitted(item)}", err=o["wait"])
            item = ended(item, **o)
            if as_json:
                print_json(item)
            elif o["wait"]:
                typer.echo(view.text(item))
            else:
                typer.echo(f"follow it: dexfactory {name} get {item.id}")

    def ls(session: Session, as_json: bool, limit: int, every: bool, **by: Any) -> None:
        with session() as client:
            pages = getattr(client, row.method("list"))(page_size=100 if every else min(100, limit), **by)
            items = list(pages) if every else list(itertools.islice(pages, limit))
            rows = [[show(item) for show in view.columns.values()] for item in items]
            emit(as_json, items, lambda: table(list(view.columns), rows) if rows else f"no {plural}")

    def get(session: Session, as_json: bool, **o: Any) -> None:
        with session() as client:
            item = getattr(client, row.method("get"))(o.pop(row.id_field))
            item = ended(item, **o) if row.wait else item
            emit(as_json, item, lambda: view.text(item))

    def cancel(session: Session, as_json: bool, **o: Any) -> None:
        with session() as client:
            item = getattr(client, row.method("cancel"))(o[row.id_field])
            emit(as_json, item, lambda: f"{row.kind} {item.id} {state(item)}")

    if row.spec is not None:
        key_help = (
            "send this Idempotency-Key (default: a new one): running the same command again with it answers the "
            f"same {row.kind} instead of making a second"
        )
        key = [("idempotency_key", Annotated[str | None, typer.Option(help=key_help)], None)]
        options = [
            ("spec_file", SpecFile, Parameter.empty),
            *waiting[:2],
            *(key if row.deduplicated else []),
            waiting[2],
        ]
        command(app, view.submit, view.docs["submit"], options, submit)
    by_status = Annotated[models.RunStatus | None, typer.Option(help=view.filter_help)]
    filters = [(row.filter, by_status, None)] if row.filter else []
    listing = [*filters, ("limit", Limit, 20), ("every", ListAll, False)]
    command(app, "ls", view.docs.get("ls", f"List the key's {plural}, newest first."), listing, ls)
    command(app, "get", view.docs["get"], [by_id, *(waiting if row.wait else [])], get)
    if row.cancel:
        doc = f"Cancel a queued or running {row.kind} (an ended one is a conflict, exit code 7)."
        command(app, "cancel", view.docs.get("cancel", doc), [by_id], cancel)
    return app


def download(session: Session, as_json: bool, dataset_id: str, dest: Path | None, workers: int, progress: bool) -> None:
    target = dest if dest is not None else Path(dataset_id)
    with session() as client:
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


def upload(session: Session, as_json: bool, file: str, wait: bool, wait_timeout: float | None, progress: bool,
           **properties: Any) -> None:  # fmt: skip
    remote = file.startswith(("s3://", "local:"))  # read by the server from a store
    if not remote and not Path(file).is_file():
        raise typer.BadParameter(f"no file {file!r}", param_hint="FILE")
    given = {k: v for k, v in properties.items() if v is not None}
    with session() as client:
        item = client.import_object(file, **given) if remote else client.upload_object(Path(file), **given)
        typer.echo(f"uploaded {item.id} ({item.status})", err=True)
        if wait:
            item = item.wait(progress=progress, timeout=wait_timeout)
        emit(as_json, item, lambda: f"object {item.id} {item.status}" + (f": {item.error}" if item.error else ""))


def pictures(session: Session, as_json: bool, object_id: str, out: Path | None) -> None:
    with session() as client:
        png = client.object_pictures(object_id)
    if out is None:
        sys.stdout.buffer.write(png)
    else:
        out.write_bytes(png)
        typer.echo(f"wrote {out}", err=True)


def remove(session: Session, as_json: bool, object_id: str) -> None:
    with session() as client:
        client.delete_object(object_id)
    emit(as_json, {"object_id": object_id, "deleted": True}, lambda: f"deleted {object_id}")


def fit_distribution(
    session: Session, as_json: bool, object_ids: list[str], axis_spread: float, eps_spread: float
) -> None:
    with session() as client:
        fit = client.fit_object_distribution(object_ids, axis_spread=axis_spread, eps_spread=eps_spread)
    distribution = fit.object_distribution.model_dump(mode="json", exclude_none=True)
    lines = [f"{o.object_id} {o.name}: " + ", ".join(f"{k} {v:.3g}" for k, v in o.superquadric.shape.items())
             for o in fit.objects]  # fmt: skip
    text = "\n".join([*lines, "", "object_distribution:", json.dumps(distribution, indent=2)])
    emit(as_json, {"object_distribution": distribution}, lambda: text)


ObjectId = Annotated[str, typer.Argument(help="the object's id (obj-…)")]
FIT = [
    ("object_ids", Annotated[list[str], typer.Argument(help="the objects' ids (obj-…)")], Parameter.empty),
    ("axis_spread", Annotated[float, typer.Option(min=0.0, max=0.5, help="relative σ of each semi-axis")], 0.1),
    ("eps_spread", Annotated[float, typer.Option(min=0.0, max=0.5, help="σ of each exponent")], 0.1),
]
UPLOAD = [
    (
        "file",
        Annotated[str, typer.Argument(help="the mesh or point cloud file, or s3://… / local:… read by the server")],
        Parameter.empty,
    ),
    ("units", Annotated[str, typer.Option(help="the file's length unit: m, cm or mm")], "m"),
    ("name", Annotated[str | None, typer.Option(help="a label (default: the file's name)")], None),
    ("density_kg_m3", Annotated[float | None, typer.Option("--density", help="kg/m³ (or --mass)")], None),
    ("mass_kg", Annotated[float | None, typer.Option("--mass", help="kg")], None),
    ("friction", Annotated[float | None, typer.Option(help="sliding friction against the hand")], None),
    ("wait", Wait, False),
    ("wait_timeout", WaitTimeout, None),
    ("progress", Progress, True),
]
PICTURES = [
    ("object_id", ObjectId, Parameter.empty),
    ("out", Annotated[Path | None, typer.Option("--out", "-o", help="PNG file (default: stdout)")], None),
]
RM = [("object_id", ObjectId, Parameter.empty)]

DOWNLOAD = [
    ("dataset_id", Annotated[str, typer.Argument(help="the dataset's id")], Parameter.empty),
    (
        "dest",
        Annotated[
            Path | None, typer.Argument(help="folder to download into (default: ./<dataset id>)", show_default=False)
        ],
        None,
    ),
    ("workers", Annotated[int, typer.Option(min=1, max=64, help="files downloaded in parallel")], 8),
    ("progress", Progress, True),
]
