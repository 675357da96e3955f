"""Command line: ``dexfactory demo`` (the main job, embedded), ``dexfactory pictures`` and the local tools
(training, export, fitting p(z), ``store-init``). The ``dexfactory`` command is these and the groups that drive
a server through the SDK (``dexfactory_cli``, which sits on top of this library and the SDK)."""

from __future__ import annotations

import dexfactory.headless  # noqa: F401 - first: sets MUJOCO_GL before anything imports mujoco

# isort: split
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import typer
from tqdm import tqdm

from dexfactory import spec_files
from dexfactory.config import RenderConfig, SceneConfig
from dexfactory.sim.hand import HAND_VARIANTS

if TYPE_CHECKING:
    from dexfactory.generation.shard import ShardProgress
    from dexfactory.rl.policy_record import PolicyRecord
    from dexfactory.storage import LocalStore

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="dexfactory: dexterous grasp demonstrations from superquadrics in MuJoCo.",
)


def _check_hand(hand: str) -> str:
    if hand not in HAND_VARIANTS:
        raise typer.BadParameter(f"{hand!r} is not a hand variant; choose one of: {', '.join(HAND_VARIANTS)}")
    return hand


def _check_size(size: int) -> int:
    """``demo --size``: the spec's own rule for image sizes (H.264 needs even ones), said as this option's."""
    from pydantic import ValidationError

    from dexfactory.datasets import GenerationSpec

    try:  # the rule is one across the spec's fields (it names none): only this option sets the size here
        GenerationSpec.model_validate({"render": {"width": size, "height": size}})
    except ValidationError as exc:
        typer.echo(
            "error: " + "; ".join(spec_files.field_errors(exc, {"spec": "--size", "render": "--size"})), err=True
        )
        raise typer.Exit(2) from None
    return size


@app.command()
def pictures(
    out: Annotated[Path, typer.Option(help="folder for the PNG files")] = Path("pictures"),
    size: Annotated[int, typer.Option(min=64, max=512, help="tile size, pixels")] = 192,
    grasps: Annotated[int, typer.Option(min=0, max=12, help="successful grasps in the strip")] = 4,
    seed: Annotated[int, typer.Option(min=0)] = 0,
) -> None:
    """Write (a) the superquadric contact sheet (ε2 swept from 0.1 to 2, one row per ε1) and (b) a strip of
    frames from successful reference grasps on different shapes."""
    import numpy as np

    from dexfactory.config import SimConfig
    from dexfactory.distributions import ObjectDistribution, SkillDistribution
    from dexfactory.pictures import grasp_strip, save, shape_sweep, successful_grasps
    from dexfactory.sim.render import FrameRenderer

    renderer = FrameRenderer(size, size)
    typer.echo(f"wrote {save(shape_sweep(size=size, renderer=renderer), out / 'superquadric_sweep.png')}")
    if grasps:
        rng = np.random.default_rng(seed)
        shapes, skills = ObjectDistribution().sample(rng, 4 * grasps), SkillDistribution().sample(rng, 4 * grasps)
        config = SimConfig(render=RenderConfig(width=size, height=size))
        episodes = successful_grasps(shapes, skills, grasps, config, renderer, seed=seed)
        if not episodes:
            typer.echo(f"error: no successful grasp in {len(shapes)} tries; try another --seed", err=True)
            raise typer.Exit(1)
        typer.echo(f"wrote {save(grasp_strip(episodes), out / 'grasp_strip.png')}")


@app.command()
def demo(
    ctx: typer.Context,
    spec_file: Annotated[
        Path | None,
        typer.Option(
            "--spec",
            exists=True,
            dir_okay=False,
            help="a GenerationSpec file (YAML or JSON, as for `jobs submit`): every field of a job; the options "
            "below that are given override its fields, the others leave them as the file says",
        ),
    ] = None,
    count: Annotated[int, typer.Option(min=1, max=10_000, help="accepted trajectories to generate")] = 24,
    seed: Annotated[int, typer.Option(min=0, help="job seed: shapes, approaches, randomization")] = 0,
    out: Annotated[Path, typer.Option(help="object store folder (datasets/, jobs/, pictures/)")] = Path("data"),
    dataset: Annotated[str | None, typer.Option(help="dataset id (default demo-n<count>-s<seed>)")] = None,
    hand: Annotated[str, typer.Option(callback=_check_hand, help="shadow_hand or shadow_lite")] = "shadow_hand",
    size: Annotated[
        int, typer.Option(min=32, max=512, callback=_check_size, help="camera image size, pixels (even)")
    ] = 128,
    shard_size: Annotated[int, typer.Option(min=1, max=1000, help="accepted episodes per shard")] = 8,
    keep_rejected: Annotated[bool, typer.Option(help="also store rejected episodes (<dataset>-rejected)")] = False,
    append: Annotated[bool, typer.Option(help="add to an existing dataset of that id")] = False,
) -> None:
    """The main job on the embedded default: generate a dataset of successful grasps from the seed's
    distributions into a local folder, then print a summary and write pictures. With --spec, the job a spec
    file describes (the same file `dexfactory jobs submit` sends to a server), run here."""
    from pydantic import ValidationError

    from dexfactory.datasets import GenerationSpec, layout
    from dexfactory.datasets import open as open_dataset
    from dexfactory.generation.embedded import ExistingDatasetError, run_job
    from dexfactory.generation.finalize import FinalizeError
    from dexfactory.jobs.lifecycle import resolved
    from dexfactory.pictures import episode_contact_sheet, save, success_plot
    from dexfactory.storage import LocalStore

    if spec_file is not None:
        spec = spec_files.demo_spec(spec_file, ctx, count, seed, dataset, hand, size, shard_size, keep_rejected, append)
        count, hand, dataset_id = spec.num_trajectories, spec.scene.hand, spec.dataset.id  # type: ignore[union-attr]
    else:
        dataset_id = dataset or f"demo-n{count}-s{seed}"
        try:
            spec = GenerationSpec.model_validate(
                {"num_trajectories": count, "seed": seed, "shard_size": shard_size, "keep_rejected": keep_rejected,
                 "scene": {"hand": hand}, "render": {"width": size, "height": size},
                 "dataset": {"id": dataset_id, "append": append}}
            )  # fmt: skip
        except ValidationError as exc:  # each invalid value named by the option that gave it; a usage error
            typer.echo("error: " + "; ".join(spec_files.field_errors(exc, spec_files.DEMO_OPTIONS)), err=True)
            raise typer.Exit(2) from None
    store = LocalStore(out)
    policy = resolved(spec, "job-demo").policy
    policy_note = "reference skill (zero residual)" if policy == "reference" else f"residual policy {policy!r}"
    typer.echo(f"generating {count} accepted grasps with the {hand}, {policy_note}, into {store.root}")
    bar = tqdm(total=count, desc="accepted", unit="traj")
    done_before: dict[int, tuple[int, int]] = {}

    def on_progress(p: ShardProgress) -> None:
        done_before[p.shard_index] = (p.attempted, p.accepted)
        attempted = sum(a for a, _ in done_before.values())
        accepted = sum(b for _, b in done_before.values())
        bar.n = accepted
        bar.set_postfix(attempts=attempted, yield_=f"{accepted / max(1, attempted):.0%}", refresh=False)
        bar.refresh()

    try:
        run = run_job(spec, store, on_progress=on_progress)
    except ExistingDatasetError as exc:
        bar.close()
        in_file = f" (or set dataset.append: true in {spec_file})" if spec_file is not None else ""
        typer.echo(
            f"error: dataset {exc.dataset_id!r} already exists in {store.root}; pass --append{in_file} to add to "
            "it, or choose another --dataset",
            err=True,
        )
        raise typer.Exit(2) from exc
    except FinalizeError as exc:
        bar.close()
        typer.echo(f"error: {exc} (or choose another --dataset)", err=True)
        raise typer.Exit(2) from exc
    job = next(j for j in run.manifest["jobs"] if j["job_id"] == run.record.job_id)
    bar.n = job["accepted"]  # this job's, not the dataset's (an --append adds to earlier episodes)
    bar.close()
    root = store.root / "datasets" / dataset_id
    ds = open_dataset(root)
    attempts = [
        a for k in range(spec.num_shards) for a in store.get_json(layout.shard_record_key(job["job_id"], k))["attempts"]
    ]
    pictures_dir = store.root / "pictures" / dataset_id
    sheet = save(episode_contact_sheet(ds), pictures_dir / "episodes_first_last.png")
    plot = success_plot(attempts, pictures_dir / "success_vs_shape.png")
    typer.echo(f"attempts {job['attempted']}, accepted {job['accepted']}, yield {job['yield']:.0%}")
    if run.shards_reused == spec.num_shards:
        typer.echo(f"nothing generated: job {job['job_id']} in {store.root} had finished this spec already")
    else:
        rate = run.accepted_now / max(run.wall_s, 1e-9) * 60
        reused = (
            f"; {run.shards_reused} of {spec.num_shards} shards reused from an earlier run" if run.shards_reused else ""
        )
        typer.echo(f"generated {run.accepted_now} accepted in {run.wall_s:.1f} s ({rate:.0f} accepted/min){reused}")
    if job["accepted"] < count:
        typer.echo(f"warning: attempt budget exhausted, {job['accepted']} of {count} accepted", err=True)
    typer.echo(f"dataset  {root}  ({ds.num_episodes} episodes, {ds.info['total_frames']} frames, LeRobot v3.0)")
    typer.echo(f"pictures {sheet}\n         {plot}")
    typer.echo(f"open it  python -c \"import dexfactory.datasets as d; print(d.open('{root}').episodes)\"")


@app.command("train-residual")
def train_residual(
    timesteps: Annotated[int, typer.Option(min=64, help="PPO environment steps")] = 200_000,
    n_envs: Annotated[int, typer.Option(min=1, max=64, help="parallel environments (processes)")] = 2,
    seed: Annotated[int, typer.Option(min=0)] = 0,
    eval_every: Annotated[int, typer.Option(min=64, help="timesteps between held-out evaluations")] = 20_000,
    eval_shapes: Annotated[int, typer.Option(min=1, help="held-out shapes per evaluation")] = 50,
    validation_shapes: Annotated[
        int, typer.Option(min=0, max=10_000, help="fresh shapes the chosen checkpoint is validated on (0: none)")
    ] = 200,
    policy_id: Annotated[str, typer.Option(help="id of the policy in the store")] = "residual",
    store_dir: Annotated[Path, typer.Option("--store", help="object store folder")] = Path("data"),
    export: Annotated[Path | None, typer.Option(help="also copy the best checkpoint and its record here")] = None,
    hand: Annotated[str, typer.Option(callback=_check_hand, help="shadow_hand or shadow_lite")] = "shadow_hand",
    max_minutes: Annotated[
        float | None, typer.Option(min=0.1, help="stop after this many minutes of wall time (then evaluate)")
    ] = None,
    hard_replay: Annotated[
        float, typer.Option(min=0.0, max=1.0, help="probability that a reset replays a recently failed shape")
    ] = 0.5,
    lr_schedule: Annotated[Literal["constant", "linear"], typer.Option(help="PPO learning-rate schedule")] = "constant",
    wrist_residual_cm: Annotated[
        float, typer.Option(min=0.0, max=10.0, help="largest wrist displacement the residual may add, cm")
    ] = 2.0,
    observe_shape: Annotated[bool, typer.Option(help="the policy also observes the object's shape φ")] = False,
    objects: Annotated[
        list[Path] | None,
        typer.Option(help="train on these mesh or point cloud files (repeat it) instead of superquadrics"),
    ] = None,
    objects_units: Annotated[str, typer.Option(help="the object files' length unit: m, cm or mm")] = "m",
    objects_scale: Annotated[tuple[float, float], typer.Option(help="the objects are scaled by U[low, high]")] = (
        0.9,
        1.1,
    ),
) -> None:
    """Train a residual PPO policy locally (no services), with a progress bar; checkpoints go to the store."""

    from dexfactory.distributions import AnyObjectDistribution, ObjectDistribution, Uniform
    from dexfactory.objects.local_library import add_local_objects
    from dexfactory.objects.object_file import Units
    from dexfactory.rl.spec import HardEpisodeReplay, PPOParams, TrainingSpec
    from dexfactory.rl.train import train
    from dexfactory.skill.params import ResidualBounds
    from dexfactory.storage import LocalStore

    store = LocalStore(store_dir)
    shapes: AnyObjectDistribution = ObjectDistribution()
    if objects:
        scale = Uniform(low=objects_scale[0], high=objects_scale[1])
        shapes = add_local_objects(store, objects, units=Units(objects_units), scale=scale)
    spec = TrainingSpec(
        object_distribution=shapes,
        total_timesteps=timesteps,
        n_envs=n_envs,
        seed=seed,
        eval_every_timesteps=eval_every,
        eval_shapes=eval_shapes,
        validation_shapes=validation_shapes,
        scene=SceneConfig.model_validate({"hand": hand}),  # a str from the command line, checked here
        replay=HardEpisodeReplay(prob=hard_replay),
        ppo=PPOParams(lr_schedule=lr_schedule),
        bounds=ResidualBounds(wrist_position_m=wrist_residual_cm / 100),
        shape_in_observation=observe_shape,
        max_wall_s=None if max_minutes is None else max_minutes * 60,
    )
    bar = tqdm(total=timesteps, desc="training", unit="step")

    def progress(done: int, total: int, latest: dict[str, object]) -> None:
        bar.n = done
        if "validating_shapes" in latest:
            bar.set_description(f"validating on {latest['validating_shapes']} fresh shapes", refresh=False)
        if latest:
            bar.set_postfix(
                residual=f"{latest['residual_success']:.0%}",
                reference=f"{latest['reference_success']:.0%}",
                refresh=False,
            )
        bar.refresh()

    record = train(spec, policy_id, store, progress=progress, log_dir=store.root / "tensorboard")
    bar.close()
    best = record.best or {}
    typer.echo(
        f"best checkpoint at {best['timesteps']} steps: residual {best['residual_success']:.0%} vs reference "
        f"{best['reference_success']:.0%} on {eval_shapes} held-out shapes ({(record.train_wall_s or 0) / 60:.1f} min)"
    )
    if record.validation:
        _echo_validation(record.validation)
    typer.echo(f"record   {store.root / 'policies' / policy_id / 'policy.json'}")
    typer.echo(f"curve    {store.root / 'policies' / policy_id / 'learning_curve.png'}")
    if export is not None:
        export_policy(policy_id=policy_id, store_dir=store_dir, out=export)


@app.command("export-policy")
def export_policy(
    policy_id: Annotated[str, typer.Option(help="id of the policy in the store")],
    store_dir: Annotated[Path, typer.Option("--store", help="object store folder")] = Path("data"),
    out: Annotated[Path, typer.Option(help="folder to write model.zip, policy.json, learning_curve.png")] = Path(
        "checkpoints/default"
    ),
) -> None:
    """Copy a policy's best checkpoint so far (by held-out success) and its record out of the store, e.g. to
    ship it as checkpoints/default. Works on a finished run and on one still training or stopped."""
    from dexfactory.rl.policy_record import PolicyRecord
    from dexfactory.storage import LocalStore

    store = LocalStore(store_dir)
    record = _evaluated_policy(store, policy_id)
    best = record.best
    assert best is not None
    out.mkdir(parents=True, exist_ok=True)
    store.get_file(best["checkpoint"]["key"], out / "model.zip")
    store.get_file(f"policies/{policy_id}/learning_curve.png", out / "learning_curve.png")
    note = None
    if record.status != "succeeded":
        note = f"exported while {record.status}: best of {record.timesteps_done} timesteps"
    exported = PolicyRecord.model_validate({**record.model_dump(), "checkpoint": best["checkpoint"], "note": note})
    (out / "policy.json").write_text(exported.model_dump_json(indent=2))
    typer.echo(
        f"exported {policy_id} at {best['timesteps']} steps (residual {best['residual_success']:.0%}, "
        f"reference {best['reference_success']:.0%}) to {out}"
    )


@app.command("validate-policy")
def validate_policy(
    policy_id: Annotated[str, typer.Option(help="id of the policy in the store")],
    store_dir: Annotated[Path, typer.Option("--store", help="object store folder")] = Path("data"),
    shapes: Annotated[
        int | None, typer.Option(min=1, max=10_000, help="validation shapes (default: the training spec's)")
    ] = None,
) -> None:
    """Measure a policy's best checkpoint beside the reference skill on fresh shapes checkpoint selection never
    saw, and write the figure into its record (``validation``): generation's ``auto`` trusts it over the
    selection's own. Training does this itself; this is for a run trained before it did, or to measure again."""
    from dexfactory.rl.checkpoints import CheckpointIntegrityError
    from dexfactory.rl.policy_record import update_policy_record
    from dexfactory.rl.train import validate_checkpoint
    from dexfactory.storage import LocalStore

    store = LocalStore(store_dir)
    record = _evaluated_policy(store, policy_id)
    assert record.best is not None
    spec = record.spec if shapes is None else record.spec.model_copy(update={"validation_shapes": shapes})
    if not spec.validation_shapes:
        raise typer.BadParameter(f"policy {policy_id!r} was trained with validation_shapes 0: pass --shapes N")
    typer.echo(f"validating {policy_id} on {spec.validation_shapes} fresh shapes (reference, then residual) ...")
    try:
        result = validate_checkpoint(store, policy_id, spec, record.best["checkpoint"])
    except CheckpointIntegrityError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(1) from exc
    update_policy_record(store, policy_id, validation=result)
    _echo_validation(result)


def _evaluated_policy(store: LocalStore, policy_id: str) -> PolicyRecord:
    """A policy's record in the local store, refused as a bad parameter unless it has an evaluated checkpoint."""
    from dexfactory.rl.policy_record import PolicyRecord, policy_record_key
    from dexfactory.storage.base import ObjectNotFoundError

    try:
        record = PolicyRecord.model_validate(store.get_json(policy_record_key(policy_id)))
    except ObjectNotFoundError:
        raise typer.BadParameter(f"no policy {policy_id!r} in {store.root}") from None
    if not record.best:
        raise typer.BadParameter(f"policy {policy_id!r} has no evaluated checkpoint yet")
    return record


def _echo_validation(v: dict[str, Any]) -> None:
    typer.echo(
        f"validated: residual {v['residual_success']:.1%} vs reference {v['reference_success']:.1%} on {v['n']} "
        f"fresh shapes (seed {v['seed']}; {v['fixed']} fixed, {v['lost']} lost)"
    )


@app.command()
def evaluate(
    spec_file: Annotated[
        Path,
        typer.Argument(
            exists=True,
            dir_okay=False,
            help="an EvaluationSpec as YAML or JSON, as for `evaluations submit` (policy, objects, domain, trials, "
            "seed)",
        ),
    ],
    store_dir: Annotated[
        Path, typer.Option("--store", help="object store folder (policies in, frame strips out)")
    ] = Path("data"),
    out: Annotated[Path | None, typer.Option(help="write the results here as JSON")] = None,
    tenant: Annotated[str, typer.Option(help="whose BC runs the policy id names")] = "local",
) -> None:
    """Run a policy in closed loop on the spec's objects (locally, no server) and print the success table."""
    from dexfactory.bc.evaluation import evaluate as run_evaluation
    from dexfactory.bc.evaluation import local_evaluation_id
    from dexfactory.bc.evaluation_record import EvaluationSpec
    from dexfactory.storage import LocalStore

    # Read and checked as `evaluations submit` reads it: YAML or JSON, each invalid field named (exit code 8).
    spec = spec_files.validated(spec_file, EvaluationSpec, spec_files.read_spec_file(spec_file))
    assert isinstance(spec, EvaluationSpec)
    store = LocalStore(store_dir)
    bar = tqdm(total=spec.total_trials, desc="trials", unit="trial")

    def progress(done: int, total: int) -> None:
        bar.update(done - bar.n)

    results = run_evaluation(spec, store, tenant, evaluation_id=local_evaluation_id(spec), progress=progress)
    bar.close()
    typer.echo(results.text())
    for obj in results.objects:
        if obj.strip:
            typer.echo(f"{obj.name}: frames in {store.root / obj.strip}")
    if out is not None:
        out.write_text(results.model_dump_json(indent=2))
        typer.echo(f"wrote {out}")


@app.command("fit-skill-distribution")
def fit_skill_distribution(
    dataset: Annotated[str, typer.Argument(help="dataset folder, or s3://bucket/[prefix/]datasets/<id>")],
    as_json: Annotated[bool, typer.Option("--json", help="print the fit as one JSON object")] = False,
    per_episode: Annotated[bool, typer.Option(help="with --json, also list each episode's estimate")] = False,
) -> None:
    """Fit p(z) (a skill_distribution for a job spec) to a dataset's wrist trajectories: imported demos too."""
    import json
    from urllib.parse import urlparse

    from dexfactory.datasets.skill_fit import SkillFitError
    from dexfactory.datasets.skill_fit import fit_skill_distribution as fit
    from dexfactory.storage import LocalStore
    from dexfactory.storage.base import ObjectStore, StorageError
    from dexfactory.storage.uri import open_store

    store: ObjectStore
    if not dataset.startswith("s3://"):
        folder = Path(dataset.removeprefix("file://"))
        if not folder.is_dir():
            raise typer.BadParameter(f"{folder} is not a folder")
    try:
        if dataset.startswith("s3://"):  # no DEXFACTORY_S3_ENDPOINT, or no bucket: a ValueError saying so
            parsed = urlparse(dataset)
            store = open_store(f"s3://{parsed.netloc}/{parsed.path.strip('/')}")
        else:
            store = LocalStore(folder)
        result = fit(store)
    except (SkillFitError, StorageError, ValueError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc
    if as_json:
        typer.echo(json.dumps(result.to_json(per_episode=per_episode)))
        return
    el, az = result.elevation_deg, result.azimuth_deg
    typer.echo(f"{result.episodes} episodes fitted ({result.skipped} skipped: no approach before contact)")
    typer.echo(f"elevation  mean {el.mean:.1f}°  std {el.std:.1f}°  range [{el.min:.1f}, {el.max:.1f}]")
    if az is not None:
        typer.echo(f"azimuth    mean {az.mean:.1f}°  std {az.std:.1f}°  range [{az.min:.1f}, {az.max:.1f}]")
    typer.echo("skill_distribution " + result.skill_distribution.model_dump_json())


@app.command("store-init")
def store_init(
    presign_user: Annotated[
        bool,
        typer.Option(help="make the DEXFACTORY_S3_PRESIGN_* key a read-only service account on the MinIO server"),
    ] = True,
) -> None:
    """Create the configured object store (an S3 store's bucket) and the read-only key presigned URLs are
    signed with; compose's store-init service runs this before the factory starts."""
    from minio.error import MinioAdminException

    from dexfactory.settings import get_settings
    from dexfactory.storage.base import StorageError
    from dexfactory.storage.presign_access import presign_scope, provision_minio_presigner

    settings = get_settings()
    try:
        typer.echo(f"store {settings.open_store().uri}")
    except (StorageError, ValueError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(1) from exc
    presign = settings.presign_s3_settings()
    if presign is None:
        typer.echo("presigned URLs are signed with the store's own key (no DEXFACTORY_S3_PRESIGN_ACCESS_KEY)")
        return
    if not presign_user:
        typer.echo(f"presigned URLs are signed with {presign.access_key} (its access is not set up here)")
        return
    try:
        done = provision_minio_presigner(settings.s3_settings(), presign)
    except (MinioAdminException, OSError) as exc:  # OSError: an answer that is not MinIO's (it cannot decrypt it)
        typer.echo(
            f"error: the S3 server refused to set up the presign key {presign.access_key}: {exc}. On MinIO the "
            "store's key must be an admin; elsewhere create a read-only key yourself and pass --no-presign-user",
            err=True,
        )
        raise typer.Exit(1) from exc
    typer.echo(
        f"presigned URLs are signed with {presign.access_key}: {done}, reads "
        f"s3://{presign_scope(presign.bucket, presign.prefix)} only"
    )


if __name__ == "__main__":
    app()
