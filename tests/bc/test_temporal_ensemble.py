"""ACT's temporal ensemble over action chunks: each step's action is the weighted mean of the rows every
chunk still covering that step predicted for it, oldest first weighted most; off, the newest chunk's first."""

import numpy as np
import pytest
import torch
from dexfactory.bc.data import Normalization
from dexfactory.bc.policy import BCPolicy, build_net
from dexfactory.bc.spec import BCRunSpec
from dexfactory.datasets.features import ACTION, STATE
from dexfactory.sim.grasp_task import GraspObservation
from pydantic import ValidationError

DIMS = {"state": 5, "contacts": 4, "action": 3}
CHUNK, DECAY = 3, 0.5


def _policy(decay: float | None) -> BCPolicy:
    spec = BCRunSpec.model_validate(
        {"datasets": [{"id": "sim"}], "inputs": {"image": False},
         "model": {"hidden": [16], "chunk": CHUNK, "ensemble_decay": decay}}
    )  # fmt: skip
    torch.manual_seed(0)  # the same weights for both policies
    stats = {
        STATE: {"mean": [0.0] * DIMS["state"], "std": [1.0] * DIMS["state"]},
        ACTION: {"mean": [0.5] * DIMS["action"], "std": [2.0] * DIMS["action"]},
    }
    return BCPolicy(net=build_net(spec, DIMS), spec=spec, normalization=Normalization(stats))


def _observation(t: int) -> GraspObservation:
    rng = np.random.default_rng(t)
    return GraspObservation(
        privileged=np.zeros(0, np.float32),
        proprioception=rng.normal(size=DIMS["state"]).astype(np.float32),
        contacts=(rng.random(DIMS["contacts"]) > 0.5).astype(np.float32),
        wrist_rotation=np.eye(3),
        wrist_position_m=np.zeros(3),
    )


def _chunk(policy: BCPolicy, observation: GraspObservation) -> np.ndarray:
    """The chunk the net predicts for an observation, de-normalised (chunk, Da)."""
    state = torch.from_numpy(observation.proprioception[None])
    with torch.no_grad():
        z = policy.net(None, state, torch.from_numpy(observation.contacts[None]))[0].numpy()
    return policy.normalization.denormalise(ACTION, z)


def test_the_ensemble_weighs_every_chunk_covering_the_step_oldest_most() -> None:
    plain, ensemble = _policy(None), _policy(DECAY)
    chunks = [_chunk(plain, _observation(t)) for t in range(5)]
    for t in range(5):
        newest = plain.act(_observation(t))
        np.testing.assert_allclose(newest, chunks[t][0], rtol=1e-6)
        covering = list(range(max(0, t - CHUNK + 1), t + 1))  # the chunks predicted at these steps, oldest first
        rows = np.stack([chunks[s][t - s] for s in covering])
        weights = np.exp(-DECAY * np.arange(len(rows)))
        blended = ensemble.act(_observation(t))
        np.testing.assert_allclose(blended, weights @ rows / weights.sum(), rtol=1e-5)
        assert (t == 0) == np.allclose(blended, newest)  # from the second step on, older chunks count
    # A new episode starts without the last one's chunks: its first action is its own chunk's first row.
    ensemble.reset()
    np.testing.assert_allclose(ensemble.act(_observation(0)), chunks[0][0], rtol=1e-6)


def test_the_ensemble_decay_is_bounded() -> None:
    with pytest.raises(ValidationError, match="ensemble_decay"):
        BCRunSpec.model_validate({"datasets": [{"id": "sim"}], "model": {"chunk": 4, "ensemble_decay": -1.0}})
