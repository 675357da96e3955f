"""Closed-loop evaluation: run a policy on listed objects in a visual domain and count successes, in the
seed's Table form (``5/5 (100%)`` per object and per ID / OOD group).

Each trial resets the one grasp task (``dexfactory.sim.grasp_task``) with the object's shape, colour and
density; the hand starts at the pre-grasp pose x0(z) (the reference trajectory's start, standing in for the
arm's planned approach); the policy drives it for ``horizon_s`` (the hand holds ξ's last pose once ξ has
ended); generation's success filter judges the episode up to each step from ξ's end to the horizon, and the
trial succeeds at the first step it passes: a slower lift still gets its hold window, and a grasp that
generation would have kept at ξ's end is not failed by the extra holding.

- ``reference``: ξ_t. ``residual``: ξ_t + π(s_t) on the privileged state, as generation runs it.
- ``bc``: â_t = policy.act(ŝ_t) turned into a pose by ``GraspTask.observable_command`` (the inverse of the
  observable projection). The policy gets a ``RobotObservation``: the frames of its camera at its image size
  (with the domain's noise), contacts and proprioception; reading ``privileged`` raises.

Trial k of every object is seeded by (seed, k) only, so objects and policies meet the same cases.
"""

from __future__ import annotations

import hashlib
import io
import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any, Protocol

import mujoco
import numpy as np
from numpy.typing import NDArray
from PIL import Image, ImageDraw

from dexfactory.bc.domains import VisualDomain, resolve_domain
from dexfactory.bc.evaluation_record import (
    EvaluatedObject,
    EvaluationResults,
    EvaluationSpec,
    GroupResult,
    ObjectResult,
    bc_mismatch,
    strip_key,
    success_table,
)
from dexfactory.config import RenderConfig, SceneConfig, SimConfig
from dexfactory.distributions import Constant
from dexfactory.objects.library import ObjectLibrary
from dexfactory.rl.checkpoints import PolicyNotFoundError, load_policy
from dexfactory.rl.policy_record import read_policy_record
from dexfactory.sim.grasp_task import GraspObservation, GraspTask
from dexfactory.sim.observation import policy_input
from dexfactory.sim.randomization import apply_appearance
from dexfactory.sim.render import FrameRenderer
from dexfactory.sim.scene import OBJECT_MATERIALS, SceneCache
from dexfactory.sim.simulation import GraspSimulation
from dexfactory.sim.success_filter import SuccessVerdict
from dexfactory.skill.grasp_skill import GraspSkill
from dexfactory.skill.hand_info import HandVariant
from dexfactory.skill.params import ResidualBounds, SkillParams
from dexfactory.skill.reference_trajectory import HandPose
from dexfactory.skill.timing import SkillTiming
from dexfactory.storage.base import ObjectStore

if TYPE_CHECKING:
    from dexfactory.bc.spec import BCRunSpec

Image8 = NDArray[np.uint8]
#: Trials per object whose first and last frames make the object's strip.
STRIP_TRIALS = 2
#: Image size of the strip when the policy renders nothing of its own (reference, residual), pixels.
STRIP_SIZE = 96
STRIP_CAMERA = "left"
#: Calls back with (trials done, trials in all) after each trial.
ProgressCallback = Callable[[int, int], None]


class PrivilegedStateError(AttributeError):
    """A vision policy tried to read the privileged simulator state."""


class BCPolicyLike(Protocol):
    """What evaluation needs of a BC policy (``dexfactory.bc.policy.BCPolicy``)."""

    spec: BCRunSpec

    def reset(self) -> None: ...

    def act(self, observation: GraspObservation) -> NDArray[np.float32]: ...


class RobotObservation(GraspObservation):
    """What a robot sees of a ``GraspObservation``: frames, contacts, proprioception, the wrist pose; the
    privileged state is not there (reading it raises ``PrivilegedStateError``)."""

    def __init__(self, observation: GraspObservation) -> None:  # the dataclass init would set privileged
        for name in ("proprioception", "contacts", "wrist_rotation", "wrist_position_m", "frames"):
            object.__setattr__(self, name, getattr(observation, name))

    @property
    def privileged(self) -> NDArray[np.float32]:
        raise PrivilegedStateError("a vision policy sees only frames, contacts and proprioception")

    def __repr__(self) -> str:
        return f"RobotObservation(frames={sorted(self.frames)}, contacts={self.contacts.tolist()})"


@dataclass(frozen=True)
class TrialCase:
    """Trial k's draw: the approach z, the episode seed (object pose and appearance), the noise seed."""

    skill: SkillParams
    episode_seed: int
    noise_seed: int


def trial_cases(spec: EvaluationSpec) -> list[TrialCase]:
    """Trial k's case from (seed, k) alone: the same for every object and every policy."""
    cases = []
    for k in range(spec.trials_per_object):
        rng = np.random.default_rng(np.random.SeedSequence([spec.seed, k]))
        skill = spec.skill_distribution.sample(rng, 1)[0]
        episode_seed, noise_seed = (int(v) for v in rng.integers(0, 2**31 - 1, 2))
        cases.append(TrialCase(skill, episode_seed, noise_seed))
    return cases


def local_evaluation_id(spec: EvaluationSpec) -> str:
    """An id for an evaluation run outside the API (the CLI), fixed by its spec."""
    digest = hashlib.sha256(spec.model_dump_json().encode()).hexdigest()
    return f"local-{digest[:16]}"


# ---------------------------------------------------------------------------------------------- the domain
def apply_domain(sim: GraspSimulation, domain: VisualDomain, obj: EvaluatedObject) -> None:
    """Write the domain's fixed values and the object's colour over the trial's randomization draw."""
    scene, drawn = sim.scene, sim.draw
    assert scene is not None and drawn is not None
    material = (
        drawn.object_material
        if domain.object_texture is None
        else OBJECT_MATERIALS.index(f"object_{domain.object_texture}")
    )
    draw = replace(
        drawn,
        object_rgba=(*obj.rgb, 1.0),
        object_material=material,
        table_rgba=drawn.table_rgba if domain.table_rgb is None else (*domain.table_rgb, 1.0),
        light_intensity_scale=_fixed(domain.light_intensity_scale, drawn.light_intensity_scale),
        light_offset_m=_fixed(domain.light_offset_m, drawn.light_offset_m),
        camera_offset_m=_fixed(domain.camera_offset_m, drawn.camera_offset_m),
        camera_rotation_deg=_fixed(domain.camera_rotation_deg, drawn.camera_rotation_deg),
    )
    apply_appearance(scene, draw)  # appearance only: the settled object and ξ stay as reset left them
    m = scene.model
    wood = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_TEXTURE, "wood")
    m.mat_texid[scene.index.table_material, mujoco.mjtTextureRole.mjTEXROLE_RGB] = (
        -1 if domain.table_texture == "plain" else wood
    )


def _fixed(value: Any, drawn: Any) -> Any:
    return drawn if value is None else value


def _noisy(frame: Image8, std: float, rng: np.random.Generator) -> Image8:
    if std <= 0.0:
        return frame
    noisy = frame.astype(np.float32) + rng.normal(0.0, std, frame.shape).astype(np.float32)
    return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)


# ---------------------------------------------------------------------------------------------- policies
class Driver:
    """Maps an observation to the pose to command, for one policy kind; ``reset`` before each trial and
    ``finish`` with its verdict after it."""

    camera = STRIP_CAMERA
    image_size = STRIP_SIZE
    renders_each_step = False
    bounds = ResidualBounds()

    def reset(self, task: GraspTask, obj: EvaluatedObject, case: TrialCase) -> None:
        self.task, self.obj = task, obj

    def __call__(self, observation: GraspObservation) -> HandPose:
        return self.task.command()

    def finish(self, verdict: SuccessVerdict) -> None:
        """The trial ended with this verdict (a recording driver keeps the episode)."""


class ResidualDriver(Driver):
    def __init__(self, skill: GraspSkill) -> None:
        self.skill, self.bounds = skill, skill.bounds

    def __call__(self, observation: GraspObservation) -> HandPose:
        assert self.task.sim.shape is not None
        privileged = policy_input(observation.privileged, self.task.sim.shape, self.skill.observes_shape)
        return self.task.command(self.skill.residual(privileged))


class BCDriver(Driver):
    renders_each_step = True

    def __init__(self, policy: BCPolicyLike) -> None:
        self.policy = policy
        self.camera = policy.spec.inputs.camera
        # Rendered at the size its training frames were recorded at, so the policy resizes them as it did.
        recorded = (getattr(policy, "data_signature", None) or {}).get("image_size")
        self.image_size = int(recorded[0]) if recorded else policy.spec.inputs.image_size

    def reset(self, task: GraspTask, obj: EvaluatedObject, case: TrialCase) -> None:
        super().reset(task, obj, case)
        self.policy.reset()

    def __call__(self, observation: GraspObservation) -> HandPose:
        action = self.policy.act(RobotObservation(observation))
        return self.task.observable_command(np.asarray(action), observation)


def residual_skill(store: ObjectStore | None, policy_id: str, hand: HandVariant) -> GraspSkill:
    """The grasp skill of a residual policy (its checkpoint and bounds), once it serves ``hand`` and the
    skill timing; ``PolicyNotFoundError`` otherwise."""
    record = read_policy_record(store, policy_id)
    if record is not None and (problem := record.mismatch(hand, SkillTiming())):
        raise PolicyNotFoundError(f"policy {policy_id!r} cannot be evaluated here: {problem}")
    policy = load_policy(store, policy_id)  # PolicyNotFoundError where there is no record
    training = getattr(policy, "training", None)
    return GraspSkill(policy, bounds=training.bounds if training is not None else None)


def load_driver(spec: EvaluationSpec, store: ObjectStore | None, tenant: str) -> Driver:
    """The driver of the spec's policy: the reference skill, a residual checkpoint, or a BC run's policy."""
    ref = spec.policy
    if ref.kind == "reference":
        return Driver()
    assert ref.id is not None
    if ref.kind == "residual":
        return ResidualDriver(residual_skill(store, ref.id, spec.hand))
    from dexfactory.bc.policy import load_bc_policy  # torch: only for BC

    assert store is not None, "a BC policy lives in the store"
    bc = load_bc_policy(store, ref.id, tenant)
    problem = bc_mismatch(bc.data_signature, spec.hand)
    if problem:
        raise PolicyNotFoundError(f"BC run {ref.id!r} cannot be evaluated here: {problem}")
    return BCDriver(bc)


# ---------------------------------------------------------------------------------------------- evaluate
def evaluate(
    spec: EvaluationSpec,
    store: ObjectStore | None,
    tenant: str,
    *,
    evaluation_id: str | None = None,
    progress: ProgressCallback | None = None,
    driver: Driver | None = None,
) -> EvaluationResults:
    """Run every object's trials with the spec's policy and count the success filter's verdicts.

    :param store: where the policy is read from and the frame strips are written (None: no strips, and
        only the reference or the shipped residual can run).
    :param evaluation_id: names the strips' keys (``local_evaluation_id(spec)`` when None).
    :param driver: a loaded policy (tests hand one in); by default ``load_driver(spec, store, tenant)``.
    """
    domain = resolve_domain(spec.domain)
    driver = driver or load_driver(spec, store, tenant)
    evaluation_id = evaluation_id or local_evaluation_id(spec)
    cases = trial_cases(spec)
    timing = SkillTiming()
    horizon_steps = math.ceil(spec.horizon_s * timing.control_hz - 1e-9)
    size = driver.image_size
    renderer = FrameRenderer(size, size, shadows=domain.shadows)
    cache = SceneCache()
    library = ObjectLibrary(store) if store is not None else None
    total, done = spec.total_trials, 0
    results: list[ObjectResult] = []
    try:
        for obj in spec.objects:
            config = SimConfig(
                scene=SceneConfig(
                    hand=spec.hand, object_density_kg_m3=Constant(value=obj.density_kg_m3), object_friction=obj.friction
                ),
                render=RenderConfig(
                    enabled=driver.renders_each_step, width=size, height=size, cameras=(driver.camera,),
                    shadows=domain.shadows,
                ),
                randomization=domain.randomization,
                timing=timing,
            )  # fmt: skip
            sim = GraspSimulation(config, cache)
            task = GraspTask(sim, driver.bounds, renderer)
            verdicts: list[SuccessVerdict] = []
            strip: list[tuple[Image8, Image8, SuccessVerdict]] = []
            for k, case in enumerate(cases):
                verdict, first, last = _trial(task, driver, obj, domain, case, horizon_steps, renderer, library)
                verdicts.append(verdict)
                if k < STRIP_TRIALS:
                    strip.append((first, last, verdict))
                done += 1
                if progress is not None:
                    progress(done, total)
            key = None
            if store is not None:
                key = strip_key(evaluation_id, obj.name)
                store.put_bytes(key, _strip_png(obj.name, strip), "image/png")
            successes = sum(v.success for v in verdicts)
            reasons = Counter(v.reason.split(" (")[0] for v in verdicts if not v.success)
            results.append(
                ObjectResult(
                    name=obj.name, group=obj.group, successes=successes, trials=len(verdicts),
                    table=success_table(successes, len(verdicts)), reasons=dict(sorted(reasons.items())), strip=key,
                )
            )  # fmt: skip
    finally:
        renderer.close()
    groups = {}
    for group in ("ID", "OOD"):
        mine = [r for r in results if r.group == group]
        s, n = sum(r.successes for r in mine), sum(r.trials for r in mine)
        groups[group] = GroupResult(successes=s, trials=n, table=success_table(s, n))
    return EvaluationResults(objects=results, groups=groups, domain=domain)


def _trial(
    task: GraspTask,
    driver: Driver,
    obj: EvaluatedObject,
    domain: VisualDomain,
    case: TrialCase,
    horizon_steps: int,
    renderer: FrameRenderer,
    library: ObjectLibrary | None,
) -> tuple[SuccessVerdict, Image8, Image8]:
    """One trial: reset at x0(z), apply the domain, drive for the horizon; the verdict and two frames."""
    sim = task.sim
    task.reset(obj.grasped(library), case.skill, case.episode_seed)
    apply_domain(sim, domain, obj)
    noise = np.random.default_rng(case.noise_seed)
    driver.reset(task, obj, case)

    def snapshot() -> Image8:
        assert sim.scene is not None and sim.data is not None
        frame = renderer.render(sim.scene.model, sim.data, sim.scene.index.cameras[driver.camera])
        return _noisy(frame, domain.image_noise_std, noise)

    first = snapshot()
    while task.t < horizon_steps:
        observation = task.observe()
        if observation.frames:
            frames = {cam: _noisy(f, domain.image_noise_std, noise) for cam, f in observation.frames.items()}
            observation = replace(observation, frames=frames)
        task.step(driver(observation))
    verdict = _verdict(task)
    driver.finish(verdict)
    return verdict, first, snapshot()


def _verdict(task: GraspTask) -> SuccessVerdict:
    """The success filter on the episode up to each step from ξ's end to the horizon: the first that passes
    (a slower lift gets its hold window; a grasp generation would keep is not undone by holding on), else the
    verdict at the horizon."""
    steps = len(task.lift_m)
    for end in range(min(len(task.trajectory), steps), steps + 1):
        verdict = task.verdict(end)
        if verdict.success:
            return verdict
    return task.verdict()


def _strip_png(name: str, rows: list[tuple[Image8, Image8, SuccessVerdict]]) -> bytes:
    """One row per trial: its first and last frame, captioned with the verdict."""
    h, w, _ = rows[0][0].shape
    caption = 14
    sheet = Image.new("RGB", (2 * w, len(rows) * (h + caption)), (0, 0, 0))
    draw = ImageDraw.Draw(sheet)
    for r, (first, last, verdict) in enumerate(rows):
        top = r * (h + caption)
        sheet.paste(Image.fromarray(first), (0, top + caption))
        sheet.paste(Image.fromarray(last), (w, top + caption))
        text = f"{name} #{r}: {'ok' if verdict.success else verdict.reason.split(' (')[0]}"
        draw.text((2, top + 1), text[: 2 * w // 6], fill=(255, 255, 255))
    buffer = io.BytesIO()
    sheet.save(buffer, format="PNG")
    return buffer.getvalue()
