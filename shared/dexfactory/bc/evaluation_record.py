"""Closed-loop evaluation, typed: the request (``EvaluationSpec``), its results in the seed's Table form, and
the record ``evaluations/<id>/evaluation.json`` in the object store.

Light on purpose (pydantic and the light dexfactory modules only): the API validates and stores these
without importing the simulator; ``dexfactory.bc.evaluation`` runs them.
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Discriminator, Field, Tag, field_validator, model_validator

from dexfactory.bc.domains import DomainName, VisualDomain
from dexfactory.config import SceneConfig
from dexfactory.distributions import SCALE_RANGE, LibraryObjectRef, SkillDistribution
from dexfactory.geometry.mesh_object import GraspedObject
from dexfactory.geometry.superquadric import EPS_MAX, SEMI_AXIS_MAX_M, SEMI_AXIS_MIN_M, ShapeParams
from dexfactory.objects.library import ObjectLibrary
from dexfactory.runs import RunKind, RunTimes, ids, run_id_pattern
from dexfactory.skill.hand_info import HandVariant
from dexfactory.skill.timing import SkillTiming
from dexfactory.strict_spec import StrictSpec

MAX_OBJECTS = 32
#: An evaluated object's physics unless it says otherwise: generation's (one density, where generation draws
#: one per episode: the middle of its range).
GENERATION_SCENE = SceneConfig()
GENERATION_DENSITY_KG_M3 = sum(GENERATION_SCENE.object_density_kg_m3.support) / 2
EVALUATION_ID = run_id_pattern(ids.EVALUATION)
#: The reference trajectory's duration (approach, close, lift, hold) at the skill's timing, seconds.
REFERENCE_DURATION_S = sum(getattr(SkillTiming(), f) for f in ("approach_s", "close_s", "lift_s", "hold_s"))

PolicyKind = Literal["bc", "residual", "reference"]
Group = Literal["ID", "OOD"]


class PolicyRef(StrictSpec):
    """The policy evaluated: a BC run's, a residual policy (on the privileged state, as generation runs it),
    or the reference skill alone."""

    kind: PolicyKind
    id: str | None = Field(None, min_length=1, max_length=64, description="required unless kind is reference")

    @model_validator(mode="after")
    def _id_when_needed(self) -> PolicyRef:
        if self.kind != "reference" and self.id is None:
            raise ValueError(f"policy.id is required for a {self.kind!r} policy")
        if self.kind == "reference" and self.id is not None:
            raise ValueError("policy.id must be left out for the reference skill")
        return self


class Shape(StrictSpec):
    """φ: superquadric semi-axes (metres) and exponents, in ``ShapeParams.BOUNDS``."""

    # the bounds in the schema too (the validator below says them in words): a schema-valid shape is valid
    a1: float = Field(gt=SEMI_AXIS_MIN_M, le=SEMI_AXIS_MAX_M)
    a2: float = Field(gt=SEMI_AXIS_MIN_M, le=SEMI_AXIS_MAX_M)
    a3: float = Field(gt=SEMI_AXIS_MIN_M, le=SEMI_AXIS_MAX_M)
    eps1: float = Field(gt=0.0, le=EPS_MAX)
    eps2: float = Field(gt=0.0, le=EPS_MAX)

    @model_validator(mode="after")
    def _in_bounds(self) -> Shape:
        for name, (low, high) in ShapeParams.BOUNDS.items():
            value = getattr(self, name)
            if not low < value <= high:
                raise ValueError(f"shape.{name} = {value:g} outside ({low:g}, {high:g}]")
        return self

    def params(self) -> ShapeParams:
        return ShapeParams(self.a1, self.a2, self.a3, self.eps1, self.eps2)


#: A colour channel.
UnitFloat = Annotated[float, Field(ge=0.0, le=1.0)]


class EvaluatedLibraryObject(LibraryObjectRef):
    """One of the tenant's library objects, at a scale, standing as its file stands it or lying in its most
    stable rest pose."""

    scale: float = Field(1.0, ge=SCALE_RANGE[0], le=SCALE_RANGE[1])
    pose: Literal["rest", "standing"] = "rest"


class EvaluatedObject(StrictSpec):
    """One object of the evaluation: its shape (a superquadric, or one of the tenant's ``library_object``),
    colour, density (kg/m³) and sliding friction coefficient, and whether it is in the training distribution
    (ID) or out of it (OOD). A library object has its own friction, and its own density where its upload gave
    one: those win over ``density_kg_m3`` and ``friction`` here."""

    name: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")
    group: Group
    shape: Shape | None = None
    library_object: EvaluatedLibraryObject | None = None
    rgb: tuple[UnitFloat, UnitFloat, UnitFloat] = Field(strict=False)
    density_kg_m3: float = Field(
        GENERATION_DENSITY_KG_M3, gt=0.0, le=5000.0, description="default: the middle of generation's range"
    )
    friction: float = Field(GENERATION_SCENE.object_friction, gt=0.0, le=3.0, description="default: generation's")

    @field_validator("rgb")
    @classmethod
    def _unit_rgb(cls, rgb: tuple[float, float, float]) -> tuple[float, float, float]:
        if any(not 0.0 <= c <= 1.0 for c in rgb):
            raise ValueError(f"rgb: each channel in [0, 1], got {list(rgb)}")
        return rgb

    @model_validator(mode="after")
    def _one_shape(self) -> EvaluatedObject:
        if (self.shape is None) == (self.library_object is None):
            raise ValueError(f"object {self.name!r}: give its shape (a superquadric) or its library_object, not both")
        return self

    def grasped(self, library: ObjectLibrary | None) -> GraspedObject:
        """What the simulator grasps: the superquadric, or the library object (``library`` finds it)."""
        if self.shape is not None:
            return self.shape.params()
        assert self.library_object is not None
        if library is None:
            raise ValueError(f"object {self.name!r} is a library object: the evaluation needs the store")
        ref = self.library_object
        return library.grasped(ref, ref.scale, standing=ref.pose == "standing")


def _domain_tag(value: object) -> str:
    """A name or a domain of one's own: an error then speaks of the one that was meant, not of both."""
    return "preset" if isinstance(value, str) else "custom"


class EvaluationSpec(StrictSpec):
    """Run a policy in closed loop on the listed objects, ``trials_per_object`` times each, in a visual domain.

    Trial k of every object starts from the same draw (object pose, approach z, image noise), derived from
    ``seed`` and k alone, so objects and policies are compared on the same cases and a fixed seed gives
    the same results.

    :param horizon_s: how long each trial runs; longer than the reference trajectory (4.3 s), so a slower lift
        still gets the success filter's hold window (the hand holds ξ's last pose after its end). A trial
        succeeds if generation's filter passes on the episode up to some step between ξ's end and the horizon.
    :param skill_distribution: p(z) the pre-grasp pose (where the hand starts: the arm's planned approach) is
        drawn from.
    """

    policy: PolicyRef
    objects: list[EvaluatedObject] = Field(min_length=1, max_length=MAX_OBJECTS)
    domain: Annotated[
        Annotated[DomainName, Tag("preset")] | Annotated[VisualDomain, Tag("custom")],
        Discriminator(_domain_tag),
    ] = "generation"
    trials_per_object: int = Field(20, ge=1, le=200)
    seed: int = Field(0, ge=0, le=2**31 - 1)
    horizon_s: float = Field(6.0, ge=REFERENCE_DURATION_S, le=20.0)
    hand: HandVariant = "shadow_hand"
    skill_distribution: SkillDistribution = SkillDistribution()

    @model_validator(mode="after")
    def _distinct_names(self) -> EvaluationSpec:
        names = [o.name for o in self.objects]
        if len(set(names)) != len(names):
            raise ValueError(f"objects: each name at most once (got {names})")
        return self

    @property
    def total_trials(self) -> int:
        return len(self.objects) * self.trials_per_object


def success_table(successes: int, trials: int) -> str:
    """The seed's Table form: ``5/5 (100%)``."""
    rate = f"{100 * successes / trials:.0f}%" if trials else "–"
    return f"{successes}/{trials} ({rate})"


class ObjectResult(BaseModel):
    """One object's outcome: successes over trials, why the failures failed, and the frame strip's key."""

    name: str
    group: Group
    successes: int = Field(ge=0)
    trials: int = Field(ge=0)
    table: str
    reasons: dict[str, int] = Field(default_factory=dict, description="failure reason → count")
    strip: str | None = Field(None, description="store key of a PNG: first and last frame of the first trials")


class GroupResult(BaseModel):
    successes: int = Field(ge=0)
    trials: int = Field(ge=0)
    table: str


class EvaluationResults(BaseModel):
    """What an evaluation found, per object and per group (ID, OOD), with the resolved visual domain."""

    objects: list[ObjectResult]
    groups: dict[Group, GroupResult]
    domain: VisualDomain

    def text(self) -> str:
        """A plain-text table: one line per object, then the groups."""
        width = max([len(o.name) for o in self.objects] + [5])
        lines = [f"{'object':<{width}}  group  success"]
        lines += [f"{o.name:<{width}}  {o.group:<5}  {o.table}" for o in self.objects]
        lines += [f"{'all ' + g:<{width}}  {g:<5}  {r.table}" for g, r in self.groups.items()]
        return "\n".join(lines)


class EvaluationProgress(BaseModel):
    trials_done: int = Field(0, ge=0)
    trials_total: int = Field(0, ge=0)


class EvaluationView(RunTimes):
    """An evaluation as its tenant sees it: its request, where it stands and, once it has succeeded, its
    results."""

    model_config = ConfigDict(extra="forbid")

    evaluation_id: str
    spec: EvaluationSpec
    created_at: datetime
    progress: EvaluationProgress = EvaluationProgress()
    results: EvaluationResults | None = None
    error: str | None = None


class EvaluationRecord(EvaluationView):
    """The stored record: the view and its owner."""

    tenant: str


EVALUATIONS = RunKind(
    prefix=ids.EVALUATION,
    folder="evaluations",
    file="evaluation.json",
    record=EvaluationRecord,
    id_field="evaluation_id",
    noun="evaluation",
)
evaluation_key = EVALUATIONS.key
read_evaluation = EVALUATIONS.read
write_evaluation = EVALUATIONS.write
update_evaluation = EVALUATIONS.update


def strip_key(evaluation_id: str, object_name: str) -> str:
    return EVALUATIONS.prefix_key(evaluation_id) + f"strips/{object_name}.png"


def bc_mismatch(data_signature: dict[str, Any] | None, hand: str) -> str | None:
    """Why a BC policy trained on data of ``data_signature`` cannot run an evaluation of this hand at the
    skill's control rate (None when it can)."""
    if not data_signature:
        return None
    if data_signature.get("hand") != hand:
        return f"it was trained on {data_signature.get('hand')} data, the evaluation uses the {hand}"
    fps = data_signature.get("fps")
    if fps is not None and abs(float(fps) - SkillTiming().control_hz) > 1e-9:
        return f"it was trained at {fps} Hz, evaluations run the skill at {SkillTiming().control_hz:g} Hz"
    return None
