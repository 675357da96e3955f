"""Train a vision BC policy on a run's dataset mix: ``train_bc`` (the bc trainer's task calls it; so can a
script, on a local folder store).

Plain behaviour cloning as robomimic's BC: MSE on z-scored actions (a chunk of them with ``chunk`` > 1),
Adam with a cosine learning-rate schedule over the planned steps, random-crop and colour-jitter augmentation.
An epoch is as many batches as the mix has training frames (``ceil(frames / batch_size)``), whatever the
mixing weights. The record is updated after every epoch; the checkpoint is written once at the end (also
when the wall-time budget ends training early). A fixed seed gives the same losses on the same machine.
"""

from __future__ import annotations

import hashlib
import io
import math
import tempfile
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.nn import functional

from dexfactory.bc.data import MixedBCData, Normalization, build_data, open_store_dataset
from dexfactory.bc.modeling_vision_bc import VisionBCNet
from dexfactory.bc.plots import loss_curve_png
from dexfactory.bc.policy import CHECKPOINT_FORMAT, BCPolicyError, build_net, checkpoint_key, read_checkpoint
from dexfactory.bc.record import (
    BCCheckpointRef,
    BCRunProgress,
    BCRunRecord,
    ManifestRef,
    init_from_problem,
    read_bc_run,
    update_bc_run,
    write_bc_run,
)
from dexfactory.bc.spec import BCRunSpec
from dexfactory.code_version import code_version
from dexfactory.datasets import layout
from dexfactory.storage.base import ObjectStore

#: ``progress(epochs_done, epochs, latest curve point)``, after every epoch.
ProgressFn = Callable[[int, int, dict[str, Any]], None]


class BCInitError(ValueError):
    """``init_from`` names a run this one cannot continue: missing, another tenant's, not succeeded, or
    trained with other inputs or model."""


def _now() -> datetime:
    return datetime.now(UTC)


def _ensure_record(store: ObjectStore, spec: BCRunSpec, run_id: str, tenant: str) -> None:
    """The API writes the record before queueing; a direct call (a script, a test) gets one here."""
    record = read_bc_run(store, run_id)
    if record is None:
        new = BCRunRecord(run_id=run_id, tenant=tenant, status="queued", spec=spec, created_at=_now())
        write_bc_run(store, new)
    elif record.tenant != tenant:
        raise ValueError(f"BC run {run_id!r} belongs to another tenant")


def _parent(store: ObjectStore, spec: BCRunSpec, tenant: str) -> dict[str, Any] | None:
    """The checkpoint of the run ``init_from`` names, once it is the tenant's, succeeded and compatible."""
    if spec.init_from is None:
        return None
    problem = init_from_problem(read_bc_run(store, spec.init_from), spec, tenant)
    if problem:
        raise BCInitError(f"init_from: {problem}")
    try:
        _, payload = read_checkpoint(store, spec.init_from, tenant)
    except BCPolicyError as exc:  # the checkpoint is not the one its record names
        raise BCInitError(f"init_from: {exc}") from exc
    return payload


def _validation_loss(net: VisionBCNet, data: MixedBCData, batch_size: int) -> float | None:
    """MSE over every validation frame, per dataset, averaged by the mix's weights (the training objective's
    weighting); None when no dataset holds episodes out."""
    sums = np.zeros(len(data.val))
    counts = np.zeros(len(data.val))
    net.eval()
    with torch.no_grad():
        for d, batch in data.validation_batches(batch_size):
            pred = net(batch.images, batch.state, batch.contacts)
            sums[d] += float(functional.mse_loss(pred, batch.actions, reduction="mean")) * len(batch)
            counts[d] += len(batch)
    net.train()
    held = counts > 0
    if not held.any():
        return None
    w = data.weights[held]
    return float((sums[held] / counts[held] * w).sum() / w.sum())


def _checkpoint_bytes(
    net: VisionBCNet,
    spec: BCRunSpec,
    normalization: Normalization,
    data: MixedBCData,
    run_id: str,
    tenant: str,
    manifests: list[ManifestRef],
) -> bytes:
    payload = {
        "format": CHECKPOINT_FORMAT,
        "run_id": run_id,
        "tenant": tenant,
        "spec": spec.model_dump(mode="json"),
        "state_dict": {k: v.detach().clone() for k, v in net.state_dict().items()},
        "normalization": normalization.stats,
        "dims": {"state": data.state_dim, "contacts": data.contacts_dim, "action": data.action_dim},
        "manifests": [m.model_dump(mode="json") for m in manifests],
        "code_version": code_version(),
    }
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    return buffer.getvalue()


def train_bc(
    spec: BCRunSpec,
    run_id: str,
    store: ObjectStore,
    tenant: str,
    *,
    progress: ProgressFn | None = None,
    should_stop: Callable[[], bool] | None = None,
    should_interrupt: Callable[[], bool] | None = None,
    log_dir: Path | None = None,
) -> BCRunRecord:
    """Train run ``run_id`` of ``tenant`` and keep its record up to date; returns the final record.

    Datasets are the tenant's (``datasets/<tenant>/<id>/``). ``should_stop`` is asked before every step: true,
    the run ends ``cancelled`` without a checkpoint. ``should_interrupt`` too (its worker is stopping): true,
    the record is ``queued`` again and ``BCRunInterrupted`` is raised, for another try from the start. Past
    ``spec.max_wall_s`` training stops and the run ends ``succeeded`` with what it learnt. An error ends it
    ``failed`` (and is raised). TensorBoard scalars go to ``log_dir`` (a temporary folder if None) and are
    copied to ``bc-runs/<run_id>/tensorboard/``.
    """
    _ensure_record(store, spec, run_id, tenant)
    update_bc_run(store, run_id, status="running", started_at=_now(), code_version=code_version(), error=None)
    try:
        with tempfile.TemporaryDirectory(prefix="dexfactory-bc-") as tmp:
            logs = log_dir or Path(tmp) / "tensorboard"
            return _train(spec, run_id, store, tenant, progress, should_stop, should_interrupt, logs)
    except BCRunInterrupted:
        update_bc_run(store, run_id, status="queued", started_at=None, error=None)
        raise
    except Exception as exc:
        update_bc_run(store, run_id, status="failed", finished_at=_now(), error=f"{type(exc).__name__}: {exc}")
        raise


def _train(
    spec: BCRunSpec,
    run_id: str,
    store: ObjectStore,
    tenant: str,
    progress: ProgressFn | None,
    should_stop: Callable[[], bool] | None,
    should_interrupt: Callable[[], bool] | None,
    log_dir: Path,
) -> BCRunRecord:
    from torch.utils.tensorboard import SummaryWriter

    start = time.monotonic()
    torch.manual_seed(spec.seed)
    rng = np.random.default_rng(spec.seed)
    parent = _parent(store, spec, tenant)
    opened = [open_store_dataset(store, layout.tenant_dataset_id(tenant, mix.id)) for mix in spec.datasets]
    manifests = [ref for _, ref in opened]
    signature = _shared_signature(
        [(mix.id, ds.manifest.get("signature") or {}) for (ds, _), mix in zip(opened, spec.datasets, strict=True)]
    )
    update_bc_run(store, run_id, manifests=[m.model_dump(mode="json") for m in manifests], data_signature=signature)
    data, normalization = build_data(
        [(ds, mix.weight) for (ds, _), mix in zip(opened, spec.datasets, strict=True)],
        spec,
        None if parent is None else Normalization(parent["normalization"]),
    )
    dims = {"state": data.state_dim, "contacts": data.contacts_dim, "action": data.action_dim}
    net = build_net(spec, dims)
    if parent is not None:
        if parent["dims"] != dims:
            raise BCInitError(f"init_from: its inputs/actions have sizes {parent['dims']}, these datasets {dims}")
        net.load_state_dict(parent["state_dict"])
    opt = spec.optimisation
    optimiser = torch.optim.Adam(net.parameters(), lr=opt.learning_rate, weight_decay=opt.weight_decay)
    steps_per_epoch = max(1, math.ceil(data.train_frames / opt.batch_size))
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, T_max=steps_per_epoch * opt.epochs)
    writer = SummaryWriter(str(log_dir))
    curves: list[dict[str, Any]] = []
    samples, train_s, epochs_done = 0, 0.0, 0
    stopped = out_of_time = False
    progress_now = BCRunProgress(epochs=opt.epochs)
    update_bc_run(store, run_id, progress=progress_now)
    loop_start = time.monotonic()
    net.train()
    try:
        for epoch in range(opt.epochs):
            losses: list[float] = []
            for _ in range(steps_per_epoch):
                if should_stop is not None and should_stop():
                    stopped = True
                    break
                if should_interrupt is not None and should_interrupt():
                    raise BCRunInterrupted(f"BC run {run_id} stopped after {samples} samples: its worker is stopping")
                if spec.max_wall_s is not None and time.monotonic() - start > spec.max_wall_s:
                    out_of_time = True
                    break
                t0 = time.perf_counter()
                batch = data.sample(rng, opt.batch_size)
                loss = functional.mse_loss(net(batch.images, batch.state, batch.contacts), batch.actions)
                if not torch.isfinite(loss):
                    raise BCRunError(
                        f"the loss is {float(loss.detach())} at epoch {epoch + 1}, step {len(losses) + 1}: "
                        "the data holds a value no step can learn from (NaN or infinite state or action, or "
                        "a zero std in its stats.json), or the learning rate is too high"
                    )
                optimiser.zero_grad(set_to_none=True)
                loss.backward()  # type: ignore[no-untyped-call]
                optimiser.step()
                schedule.step()
                train_s += time.perf_counter() - t0
                samples += len(batch)
                losses.append(float(loss.detach()))
            if stopped:
                break
            if not losses:
                break
            epochs_done += 0 if out_of_time else 1
            point = {
                "epoch": epoch + 1,
                "steps": len(losses),
                "train_loss": float(np.mean(losses)),
                "val_loss": _validation_loss(net, data, opt.batch_size),
                "learning_rate": float(schedule.get_last_lr()[0]),
                "samples_seen": samples,
                "wall_s": round(time.monotonic() - start, 3),
            }
            curves.append(point)
            for name in ("train_loss", "val_loss", "learning_rate"):
                if point[name] is not None:
                    writer.add_scalar(f"bc/{name}", point[name], epoch + 1)
            progress_now = _progress(spec, epoch + 1, epochs_done, samples, point, start, loop_start)
            update_bc_run(store, run_id, progress=progress_now, curves=curves)
            if progress is not None:
                progress(epochs_done, opt.epochs, point)
            if out_of_time:
                break
    finally:
        writer.close()
    _upload_logs(store, run_id, log_dir, curves)
    if samples == 0 and not stopped:
        raise BCRunError(
            f"the wall-time budget (max_wall_s = {spec.max_wall_s} s) ended before the first training step "
            f"(loading the data took {time.monotonic() - start:.0f} s): raise max_wall_s"
        )
    rate = samples / train_s if train_s > 0 else None
    if stopped:
        return update_bc_run(
            store, run_id, status="cancelled", finished_at=_now(), curves=curves,
            progress=progress_now.model_copy(update={"eta_s": None}), train_samples_per_s=rate,
        )  # fmt: skip
    blob = _checkpoint_bytes(net, spec, normalization, data, run_id, tenant, manifests)
    key = checkpoint_key(run_id)
    store.put_bytes(key, blob)
    ref = BCCheckpointRef(key=key, sha256=hashlib.sha256(blob).hexdigest(), size=len(blob))
    return update_bc_run(
        store, run_id, status="succeeded", finished_at=_now(), checkpoint=ref.model_dump(), curves=curves,
        progress=progress_now.model_copy(update={"fraction": 1.0, "eta_s": 0.0}), train_samples_per_s=rate,
    )  # fmt: skip


def _progress(
    spec: BCRunSpec, epochs_run: int, epochs_done: int, samples: int, point: dict[str, Any], start: float, loop: float
) -> BCRunProgress:
    """Where the run stands after ``epochs_run`` epochs (``epochs_done`` of them whole) of a loop that began
    at ``loop`` (``start``: the run's start, which the wall-time budget counts from; monotonic seconds)."""
    planned, now = spec.optimisation.epochs, time.monotonic()
    per_epoch_s = (now - loop) / epochs_run
    fraction, eta_s = epochs_run / planned, per_epoch_s * (planned - epochs_run)
    if spec.max_wall_s is not None:
        fraction = max(fraction, (now - start) / spec.max_wall_s)
        eta_s = min(eta_s, max(0.0, spec.max_wall_s - (now - start)))
    return BCRunProgress(
        fraction=min(fraction, 1.0), epochs_done=epochs_done, epochs=planned, samples_seen=samples,
        samples_per_s=samples / (now - loop) if now > loop else None,
        train_loss=point["train_loss"], val_loss=point["val_loss"], eta_s=eta_s,
    )  # fmt: skip


class BCRunError(ValueError):
    """The run cannot train as asked: the message says what to change."""


class BCRunInterrupted(RuntimeError):  # noqa: N818 - a stop asked for, not an error
    """Training stopped early because ``should_interrupt`` said so; the record is ``queued`` again."""


def _shared_signature(signatures: list[tuple[str, dict[str, Any]]]) -> dict[str, Any]:
    """The first dataset's signature, once every dataset of the mix has its hand and frame rate: a policy
    serves one hand at one control rate (its actions are displacements per control step)."""
    first_id, first = signatures[0]
    for dataset_id, signature in signatures[1:]:
        for key in ("hand", "fps"):
            if signature.get(key) != first.get(key):
                raise BCRunError(
                    f"datasets {first_id!r} and {dataset_id!r} differ in {key} ({first.get(key)!r} vs "
                    f"{signature.get(key)!r}; None: an imported dataset whose contacts and action sizes match no "
                    "hand): a policy serves one hand at one control rate"
                )
    return first


def _upload_logs(store: ObjectStore, run_id: str, log_dir: Path, curves: list[dict[str, Any]]) -> None:
    """The loss-curve PNG and the TensorBoard event files, under ``bc-runs/<run_id>/``."""
    if curves:
        with tempfile.TemporaryDirectory(prefix="dexfactory-bc-plot-") as tmp:
            png = loss_curve_png(curves, Path(tmp) / "loss_curve.png", run_id)
            store.put_file(f"bc-runs/{run_id}/loss_curve.png", png, content_type="image/png")
    for path in sorted(log_dir.rglob("*")):
        if path.is_file():
            store.put_file(f"bc-runs/{run_id}/tensorboard/{path.relative_to(log_dir).as_posix()}", path)
