"""The remote groups: each row of the SDK's resource table (``dexfactory_sdk.table``) as the CLI shows it, a
``View`` each (the columns of ``ls``, the text of ``get``, the help of its commands), and ``register``, which
adds them to the ``dexfactory`` app. A new resource is a row there and a view here."""

from __future__ import annotations

import typer
from dexfactory_sdk import models
from dexfactory_sdk.table import BC_RUNS, DATASETS, EVALUATIONS, JOBS, OBJECTS, POLICIES
from pydantic import BaseModel

from dexfactory_cli.remote import (
    DOWNLOAD,
    FIT,
    PICTURES,
    RM,
    UPLOAD,
    View,
    command,
    download,
    fields,
    fit_distribution,
    group,
    pictures,
    remove,
    upload,
    when,
)  # fmt: skip


def _size(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    raise AssertionError("unreachable")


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


def dataset_text(m: models.DatasetManifest) -> str:
    return fields(
        [
            ("dataset", m.dataset_id),
            ("kind", m.kind),
            ("episodes", m.info.get("total_episodes")),
            ("frames", m.info.get("total_frames")),
            ("counts", ", ".join(f"{k} {v}" for k, v in m.counts.items())),
            ("cameras", ", ".join(m.cameras)),
            ("jobs", ", ".join(str(j.get("job_id", "?")) for j in m.jobs)),
            ("policies", ", ".join(m.policies)),
            ("files", f"{len(m.files)} ({_size(sum(f.size for f in m.files.values()))})"),
            ("code", m.code_version),
            ("updated", when(m.updated_at)),
        ]
    )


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


def bc_run_text(run: models.BCRun) -> str:
    last = run.curves[-1] if run.curves else {}
    losses = ", ".join(f"{k} {v:.4g}" for k, v in last.items() if "loss" in k and isinstance(v, int | float))
    return fields(
        [
            ("run", run.run_id),
            ("status", run.status),
            ("datasets", ", ".join(f"{d.id}×{d.weight:g}" for d in run.spec.datasets)),
            ("epochs", f"{run.progress.epochs_done}/{run.spec.optimisation.epochs} ({run.progress.fraction:.0%})"),
            ("samples", run.progress.samples_seen),
            ("losses", f"train {run.progress.train_loss}, val {run.progress.val_loss}"),
            ("eta", "-" if run.progress.eta_s is None else f"{run.progress.eta_s:.0f} s"),
            ("last losses", losses),
            ("init from", run.spec.init_from),
            ("checkpoint", None if run.checkpoint is None else run.checkpoint.key),
            ("evaluations", ", ".join(run.evaluations)),
            ("created", when(run.created_at)),
            ("error", run.error),
        ]
    )


def results_text(results: models.EvaluationResults) -> str:
    """The seed's Table form, as ``dexfactory evaluate`` prints it: one line per object, then the groups."""
    width = max([len(o.name) for o in results.objects] + [5])
    lines = [f"{'object':<{width}}  group  success"]
    lines += [f"{o.name:<{width}}  {o.group:<5}  {o.table}" for o in results.objects]
    lines += [f"{'all ' + g:<{width}}  {g:<5}  {r.table}" for g, r in results.groups.items()]
    return "\n".join(lines)


def _policy_of(e: models.Evaluation) -> str:
    return e.spec.policy.kind + (f" {e.spec.policy.id}" if e.spec.policy.id else "")


def object_text(o: models.ObjectView) -> str:
    head = [("object", o.object_id), ("name", o.name), ("status", o.status), ("file", f"{o.filename} ({o.kind})"),
            ("units", o.properties.units), ("created", when(o.created_at)), ("error", o.error)]  # fmt: skip
    r = o.results
    if r is None:
        return fields(head)
    sq = r.superquadric
    shape = sq.shape
    return fields([
        *head,
        ("extents", " × ".join(f"{e * 100:.1f}" for e in r.extents_m) + " cm"),
        ("mass", f"{r.mass_kg * 1000:.0f} g ({r.density_kg_m3:.0f} kg/m³, {r.volume_m3 * 1e6:.1f} cm³)"),
        ("watertight", "yes" if r.watertight else "no"),
        ("repairs", "; ".join(r.repairs) or "none"),
        ("collision", f"{r.collision.parts} parts, {r.collision.hull_vertices} hull vertices" if r.collision else
         "its fitted superquadric (a point cloud)"),
        ("superquadric", f"a = {shape['a1'] * 100:.1f}, {shape['a2'] * 100:.1f}, {shape['a3'] * 100:.1f} cm, "
         f"ε = {shape['eps1']:.2f}, {shape['eps2']:.2f} (RMS error {sq.rms_error_m * 1000:.1f} mm)"),
        ("rest poses", r.rest_poses),
        ("pictures", f"dexfactory objects pictures {o.object_id} > {o.name}.png"),
    ])  # fmt: skip


def evaluation_text(e: models.Evaluation) -> str:
    head = fields(
        [
            ("evaluation", e.evaluation_id),
            ("status", e.status),
            ("policy", _policy_of(e)),
            ("domain", e.spec.domain if isinstance(e.spec.domain, str) else "custom"),
            ("trials", f"{e.progress.trials_done}/{e.progress.trials_total}"),
            ("created", when(e.created_at)),
            ("error", e.error),
        ]
    )
    return head if e.results is None else f"{head}\n\n{results_text(e.results)}"


def _generation_spec() -> type[BaseModel]:
    from dexfactory.datasets import GenerationSpec  # the library's own: its rules across fields too

    return GenerationSpec


OBJECT_VIEW = View(
    OBJECTS,
    "Your object library on a server: meshes and point clouds to grasp.",
    {
        "object": lambda o: o.object_id,
        "name": lambda o: o.name,
        "status": lambda o: o.status,
        "kind": lambda o: o.kind,
        "parts": lambda o: o.results.collision.parts if o.results and o.results.collision else "",
        "created": lambda o: when(o.created_at),
    },
    object_text,
    {"get": "An object: its sizes, mass, repairs, collision parts and fitted superquadric (--wait: once imported)."},
    id_hint="obj-…",
)


VIEWS = (
    View(
        JOBS,
        "Generation jobs on a server.",
        {
            "job": lambda j: j.job_id,
            "state": lambda j: j.state,
            "dataset": lambda j: j.dataset_id,
            "accepted": lambda j: f"{j.progress.accepted}/{j.progress.target}",
            "yield": lambda j: f"{j.progress.yield_:.0%}",
            "created": lambda j: when(j.created_at),
        },
        job_text,
        {
            "submit": "Submit a generation job from a GenerationSpec file (YAML or JSON: docs/examples/job.yaml).\n\n"
            "The spec is checked locally first (every invalid field named with its allowed range, exit code 8), "
            "then sent as written: fields it leaves out take the server's defaults.",
            "get": "A job's state and progress: shards, attempts, accepted, yield, ETA, errors, result.",
        },
        id_hint="job-…",
        filter_help="only jobs in this state",
        local_spec=_generation_spec,
        submitted=lambda j: f" into dataset {j.dataset_id}",
    ),
    View(
        DATASETS,
        "Datasets on a server.",
        {
            "dataset": lambda d: d.dataset_id,
            "episodes": lambda d: d.episodes,
            "frames": lambda d: d.frames,
            "yield": lambda d: f"{d.yield_:.0%}",
            "jobs": lambda d: len(d.jobs),
            "updated": lambda d: when(d.updated_at),
        },
        dataset_text,
        {
            "ls": "List the key's datasets: episodes, frames, yield, the jobs that wrote them.",
            "get": "A dataset's manifest: counts, cameras, jobs, policies, files (with --json: everything, SHA-256s "
            "too).",
        },
    ),
    View(
        POLICIES,
        "Residual RL policies on a server.",
        {
            "policy": lambda p: p.policy_id,
            "status": lambda p: p.status,
            "timesteps": lambda p: f"{p.timesteps_done}/{p.spec.total_timesteps}",
            "created": lambda p: when(p.created_at),
        },
        policy_text,
        {
            "submit": "Train a residual policy on the server from a TrainingSpec file (YAML or JSON; {} for the "
            "defaults).",
            "get": "A policy's status, timesteps, latest held-out evaluation and checkpoint (--json: the learning "
            "curve).",
        },
        plural="policies",
        submit="train",
    ),
    View(
        BC_RUNS,
        "Behaviour-cloning runs on a server.",
        {
            "run": lambda r: r.run_id,
            "status": lambda r: r.status,
            "epochs": lambda r: f"{r.progress.epochs_done}/{r.spec.optimisation.epochs}",
            "datasets": lambda r: ", ".join(d.id for d in r.spec.datasets),
            "created": lambda r: when(r.created_at),
        },
        bc_run_text,
        {
            "submit": "Start a vision BC run from a BCRunSpec file (YAML or JSON: datasets with weights, inputs, "
            "model, ...).",
            "get": "A BC run's status, epochs, latest losses and checkpoint (--json: curves and manifests too).",
        },
        id_hint="bc-…",
        filter_help="only runs with this status",
    ),
    View(
        EVALUATIONS,
        "Closed-loop policy evaluations on a server.",
        {
            "evaluation": lambda e: e.evaluation_id,
            "status": lambda e: e.status,
            "policy": _policy_of,
            "trials": lambda e: f"{e.progress.trials_done}/{e.progress.trials_total}",
            "created": lambda e: when(e.created_at),
        },
        evaluation_text,
        {
            "submit": "Evaluate a policy in closed loop from an EvaluationSpec file (YAML or JSON: policy, objects, "
            "domain, trials, seed); with --wait it prints the success table.",
            "get": "An evaluation's status and, once done, its success table per object and per group (ID, OOD).",
            "cancel": "Cancel an evaluation: a queued one at once, a running one between trials (ended: exit code 7).",
        },
    ),
    OBJECT_VIEW,
)


def register(app: typer.Typer) -> None:
    """Add the remote groups to the ``dexfactory`` app."""
    for view in VIEWS:
        group_app = group(view)
        if view.row is DATASETS:
            doc = (
                "Download a dataset (LeRobot v3.0 layout) in parallel: each file's SHA-256 checked before it takes "
                "its name, complete files kept and partial ones resumed when run again, expired URLs renewed. The "
                "folder then opens with dexfactory.datasets.open(folder) or LeRobotDataset."
            )
            command(group_app, "download", doc, DOWNLOAD, download)
        if view.row is OBJECTS:
            doc = (
                "Upload a mesh (OBJ, STL, PLY, GLB/glTF, OFF) or a point cloud (PLY, NPY, NPZ) to your library; a "
                "bad file is refused at once with what was measured. --wait waits for its import."
            )
            command(group_app, "upload", doc, UPLOAD, upload)
            command(group_app, "pictures", "Write an object's pictures (PNG) to a file or stdout.", PICTURES, pictures)
            command(group_app, "rm", "Delete an object (its content stays for the datasets that name it).", RM, remove)
            doc = (
                "Fit p(φ) to library objects: superquadrics drawn around their fitted ones, printed as a job's "
                "object_distribution (--json: just that)."
            )
            command(group_app, "fit-distribution", doc, FIT, fit_distribution)
        app.add_typer(group_app, name=view.row.path.strip("/"))
