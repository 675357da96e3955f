"""A trained BC run as a policy: its checkpoint read from the store (verified against the run's record) and
``BCPolicy.act`` from what a robot observes to the observable action.

The checkpoint (``bc-runs/<run_id>/policy.pt``) holds tensors and plain data only — the state dict, the
run's spec as JSON, the normalisation stats, the input sizes and the code version — so it is read with
``torch.load(weights_only=True)``, after its SHA-256 matches the record's.
"""

from __future__ import annotations

import hashlib
import io
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from dexfactory.bc.data import Normalization
from dexfactory.bc.images import center_crop, resize_frames, to_model_images
from dexfactory.bc.modeling_vision_bc import VisionBCNet
from dexfactory.bc.record import BCRunRecord, read_bc_run
from dexfactory.bc.spec import BCRunSpec
from dexfactory.datasets.features import ACTION, STATE
from dexfactory.sim.grasp_task import GraspObservation
from dexfactory.storage.base import ObjectStore

#: Version of the checkpoint's layout.
CHECKPOINT_FORMAT = 1


class BCPolicyError(ValueError):
    """The run is not a policy this caller can load: another tenant's, not finished, or its checkpoint does
    not match its record."""


def checkpoint_key(run_id: str) -> str:
    return f"bc-runs/{run_id}/policy.pt"


def read_checkpoint(store: ObjectStore, run_id: str, tenant: str) -> tuple[BCRunRecord, dict[str, Any]]:
    """The run's record and its checkpoint's contents, once the run is the tenant's, succeeded, and the
    checkpoint's bytes have the SHA-256 the record gives."""
    record = read_bc_run(store, run_id)
    if record is None or record.tenant != tenant:
        raise BCPolicyError(f"no BC run {run_id!r} of tenant {tenant!r}")
    if record.status != "succeeded" or record.checkpoint is None:
        raise BCPolicyError(f"BC run {run_id!r} is {record.status!r}: only a succeeded run has a policy")
    if record.checkpoint.key != checkpoint_key(run_id):  # only the file the trainer writes for this run
        raise BCPolicyError(
            f"BC run {run_id!r}: its record names a checkpoint outside the run ({record.checkpoint.key!r})"
        )
    data = store.get_bytes(record.checkpoint.key)
    digest = hashlib.sha256(data).hexdigest()
    if digest != record.checkpoint.sha256:
        raise BCPolicyError(
            f"BC run {run_id!r}: the checkpoint's SHA-256 ({digest[:12]}…) is not the record's "
            f"({record.checkpoint.sha256[:12]}…); it was replaced or damaged, and is not loaded"
        )
    payload: dict[str, Any] = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    if payload.get("format") != CHECKPOINT_FORMAT:
        raise BCPolicyError(f"BC run {run_id!r}: checkpoint format {payload.get('format')!r}, this code reads 1")
    return record, payload


def build_net(spec: BCRunSpec, dims: dict[str, int]) -> VisionBCNet:
    return VisionBCNet(spec.model, spec.inputs, dims["state"], dims["contacts"], dims["action"])


@dataclass
class BCPolicy:
    """A trained vision BC policy: observation → observable action (6-D wrist displacement, then absolute
    finger targets, in the dataset's units).

    With action chunking it predicts the next ``chunk`` actions at every step and executes the first, or,
    with ``model.ensemble_decay`` set, ACT's temporal ensemble of every chunk that covers this step (each
    chunk's row for it is an observable action at this step's measured pose, as training's targets are). It
    reads only ``frames[camera]``, ``contacts`` and ``proprioception`` of an observation — never
    ``privileged``.
    """

    net: VisionBCNet = field(repr=False)
    spec: BCRunSpec
    normalization: Normalization = field(repr=False)
    run_id: str = ""
    data_signature: dict[str, Any] | None = None  # the record's: the hand, fps and frame size it was trained on

    #: The wrist quaternion of the previous step's input (its sign as aligned); None before an episode's first.
    _quaternion: NDArray[np.float32] | None = field(default=None, init=False, repr=False)
    #: The chunks predicted so far this episode, newest last (de-normalised, (chunk, Da) each).
    _chunks: deque[NDArray[np.float32]] = field(default_factory=deque, init=False, repr=False)

    def __post_init__(self) -> None:
        self.net.eval()

    def reset(self) -> None:
        """Start a new episode: the next wrist quaternion is aligned with the reference again, as each
        training episode's first is, and no earlier chunk joins the ensemble."""
        self._quaternion = None
        self._chunks.clear()

    def policy_state(self, proprioception: NDArray[np.float32]) -> NDArray[np.float32]:
        """The proprioception as the policy reads it, before z-scoring: the wrist quaternion's sign the one
        nearest the previous step's (an episode's first: nearest the reference), as training aligned it
        (``dexfactory.bc.data.align_quaternions``). Call once per step, in order."""
        state = np.array(proprioception, dtype=np.float32)
        convention = self.normalization.quaternion
        if convention is None:
            return state
        start, reference = convention
        q = state[start : start + 4]
        side = reference if self._quaternion is None else self._quaternion
        if float(q @ side) < 0:
            state[start : start + 4] = -q
        self._quaternion = state[start : start + 4].copy()
        return state

    @torch.no_grad()
    def act(self, observation: GraspObservation) -> NDArray[np.float32]:
        """The action to take now, de-normalised: the first of the predicted chunk, or the ensemble's."""
        inputs = self.spec.inputs
        images = None
        if inputs.image:
            frame = observation.frames.get(inputs.camera)
            if frame is None:
                raise ValueError(
                    f"this policy sees camera {inputs.camera!r}; the observation has {sorted(observation.frames)}"
                )
            resized = resize_frames(np.asarray(frame, dtype=np.uint8)[None], inputs.image_size)
            images = to_model_images(center_crop(resized, inputs.crop))
        state = self.normalization.normalise(STATE, self.policy_state(observation.proprioception))
        contacts = np.asarray(observation.contacts, np.float32)
        z = self.net(images, torch.from_numpy(state[None]), torch.from_numpy(contacts[None]))
        decay = self.spec.model.ensemble_decay
        if decay is None or self.spec.model.chunk == 1:
            return self.normalization.denormalise(ACTION, z[0, 0].numpy())
        chunks = self._chunks
        chunks.append(self.normalization.denormalise(ACTION, z[0].numpy()))
        if len(chunks) > self.spec.model.chunk:
            chunks.popleft()
        # The chunk predicted `age` steps ago covers this step with its row `age`; oldest first, as ACT weighs.
        rows = np.stack([chunk[len(chunks) - 1 - k] for k, chunk in enumerate(chunks)])
        weights = np.exp(-decay * np.arange(len(rows)))
        action: NDArray[np.float32] = (weights @ rows / weights.sum()).astype(np.float32)
        return action


def policy_from_checkpoint(payload: dict[str, Any], run_id: str = "") -> BCPolicy:
    spec = BCRunSpec.model_validate(payload["spec"])
    net = build_net(spec, payload["dims"])
    net.load_state_dict(payload["state_dict"])
    return BCPolicy(net=net, spec=spec, normalization=Normalization(payload["normalization"]), run_id=run_id)


def load_bc_policy(store: ObjectStore, run_id: str, tenant: str) -> BCPolicy:
    """The succeeded BC run ``run_id`` of ``tenant`` as a policy (checkpoint verified before it is read)."""
    record, payload = read_checkpoint(store, run_id, tenant)
    policy = policy_from_checkpoint(payload, run_id)
    policy.data_signature = record.data_signature
    return policy
