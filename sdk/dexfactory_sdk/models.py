"""Request and response models of the dexfactory API, generated from ``openapi/openapi.json`` by
``sdk/tools/generate_models.py``: do not edit by hand (``tests/sdk/test_models.py`` fails when this file and
the contract differ). Field names, required fields, defaults and bounds are the contract's."""
# ruff: noqa: E501

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal, cast

from pydantic import BaseModel, ConfigDict, Field


class ApiModel(BaseModel):
    """Base of every model: unknown fields are kept (a newer server may send more), wire names are used
    for input and output (``yield``), and request bodies are sent with only the fields that were set."""

    model_config = ConfigDict(extra="allow", populate_by_name=True, serialize_by_alias=True)


class Augmentation(ApiModel):
    """Image augmentation in training: the random crop always; colour jitter as a fraction of the range."""

    brightness: float = Field(default=0.2, ge=0.0, le=1.0)
    contrast: float = Field(default=0.2, ge=0.0, le=1.0)


class BCCheckpointRef(ApiModel):
    key: str
    sha256: str = Field(pattern="^[0-9a-f]{64}$")
    size: int = Field(ge=0, description="bytes")


class BCRunProgress(ApiModel):
    """Where training stands, as a job's progress says it: how far, how fast, how well, how long to go."""

    epochs: int = Field(default=0, ge=0, description="planned")
    epochs_done: int = Field(default=0, ge=0)
    eta_s: Annotated[float, Field(ge=0.0)] | None = Field(
        default=None, description="seconds to the end at the current rate"
    )
    fraction: float = Field(
        default=0.0, ge=0.0, le=1.0, description="of the planned epochs (or of max_wall_s, if further)"
    )
    samples_per_s: Annotated[float, Field(ge=0.0)] | None = Field(
        default=None, description="training samples per second of wall time so far"
    )
    samples_seen: int = Field(default=0, ge=0)
    train_loss: float | None = Field(default=None, description="the latest epoch's mean training loss")
    val_loss: float | None = Field(default=None, description="the latest epoch's validation loss")


class DatasetMix(ApiModel):
    """One dataset of the mix and its share of every batch (weights are normalised over the mix, so 1 and 1
    sample two datasets 50/50 whatever their sizes)."""

    id: str = Field(pattern="^[a-z0-9][a-z0-9_\\-]{0,62}$", description="a dataset of the tenant's")
    weight: float = Field(default=1.0, le=1000.0, gt=0.0)


class Inputs(ApiModel):
    """What the policy observes. Contacts and the image are the seed's inputs; proprioception (wrist pose,
    finger joints, one torque per finger) is on by default, as closed-loop grasping needs it."""

    camera: str = Field(default="left", min_length=1, max_length=32)
    contacts: bool = True
    crop: int = Field(default=88, ge=16, le=512, description="random crop in training, centre crop at test, pixels")
    image: bool = True
    image_size: int = Field(default=96, ge=32, le=512, description="frames are resized to this square size, pixels")
    proprioception: bool = True


class Optimisation(ApiModel):
    batch_size: int = Field(default=64, ge=1, le=4096)
    epochs: int = Field(default=20, ge=1, le=10000)
    learning_rate: float = Field(default=0.001, le=1.0, gt=0.0)
    validation_fraction: float = Field(default=0.1, ge=0.0, lt=1.0, description="episodes held out for the val loss")
    weight_decay: float = Field(default=1e-06, ge=0.0, le=1.0)


class VisionBCModel(ApiModel):
    """A ResNet-style image encoder trained from scratch with a spatial-softmax head (robomimic's visual
    core), concatenated with the low-dimensional inputs, then an MLP. Nothing downloads weights."""

    chunk: int = Field(default=1, ge=1, le=64, description="actions predicted per step (action chunking); 1: none")
    encoder_channels: list[Annotated[int, Field(ge=1, le=1024)]] = Field(
        default=cast(Any, [32, 64, 128]), validate_default=True, min_length=1, max_length=6
    )
    ensemble_decay: Annotated[float, Field(ge=0.0, le=10.0)] | None = Field(
        default=None,
        description="with chunk > 1, ACT's temporal ensemble: each step's action is the mean of what every chunk still covering it predicted, the i-th oldest weighted exp(-decay·i); none: the newest chunk's first",
    )
    hidden: list[Annotated[int, Field(ge=1, le=4096)]] = Field(
        default=cast(Any, [256, 256]), validate_default=True, min_length=1, max_length=6
    )
    keypoints: int = Field(default=32, ge=4, le=256, description="spatial-softmax keypoints")


class BCRunSpec(ApiModel):
    """Train a vision BC policy on a weighted mix of datasets, optionally continuing an earlier run.

    :param init_from: a finished BC run of the tenant's whose weights this one starts from (pretrain on
        simulated data, fine-tune on real demonstrations); its inputs and model must match.
    :param max_wall_s: stop after this many seconds (then a last checkpoint), if sooner than ``epochs``."""

    datasets: list[DatasetMix] = Field(min_length=1, max_length=16)
    augmentation: Augmentation = Field(default=cast(Any, {"brightness": 0.2, "contrast": 0.2}), validate_default=True)
    init_from: Annotated[str, Field(pattern="^bc-[0-9a-f]{12}-[0-9a-f]{8}$")] | None = None
    inputs: Inputs = Field(
        default=cast(
            Any,
            {"camera": "left", "contacts": True, "crop": 88, "image": True, "image_size": 96, "proprioception": True},
        ),
        validate_default=True,
    )
    max_wall_s: Annotated[float, Field(le=604800.0, gt=0.0)] | None = None
    model: VisionBCModel = Field(
        default=cast(Any, {"chunk": 1, "encoder_channels": [32, 64, 128], "hidden": [256, 256], "keypoints": 32}),
        validate_default=True,
    )
    optimisation: Optimisation = Field(
        default=cast(
            Any,
            {"batch_size": 64, "epochs": 20, "learning_rate": 0.001, "validation_fraction": 0.1, "weight_decay": 1e-06},
        ),
        validate_default=True,
    )
    seed: int = Field(default=0, ge=0, le=2147483647)


class ManifestRef(ApiModel):
    """A dataset a run trained on, as it was then: its id and the SHA-256 of its manifest."""

    dataset_id: str
    episodes: int = Field(ge=0)
    frames: int = Field(ge=0)
    manifest_sha256: str = Field(pattern="^[0-9a-f]{64}$")


RunStatus = Literal["queued", "running", "succeeded", "failed", "cancelled"]


class BCRun(ApiModel):
    """A behaviour-cloning run: its spec, where training stands, and once it has succeeded, the checkpoint
    (its record, less the tenant)."""

    created_at: datetime
    run_id: str
    spec: BCRunSpec
    status: RunStatus
    checkpoint: BCCheckpointRef | None = None
    code_version: str | None = None
    curves: list[dict[str, Any]] = Field(default_factory=list, description="per epoch: train and val loss")
    data_signature: dict[str, Any] | None = Field(
        default=None,
        description="what the mix's datasets share (hand, fps, cameras, frame size): what the policy serves",
    )
    error: str | None = None
    evaluations: list[str] = Field(
        default_factory=list, description="ids of the closed-loop evaluations of this run's policy, oldest first"
    )
    finished_at: datetime | None = None
    manifests: list[ManifestRef] = Field(
        default_factory=list, description="the datasets it trained on, with their manifests' SHA-256"
    )
    progress: BCRunProgress = Field(
        default=cast(Any, {"epochs": 0, "epochs_done": 0, "fraction": 0.0, "samples_seen": 0}), validate_default=True
    )
    started_at: datetime | None = None
    train_samples_per_s: float | None = None
    updated_at: datetime | None = None


class BCRunList(ApiModel):
    items: list[BCRun]
    next_cursor: str | None = Field(default=None, description="pass as ?cursor= for the next page; null on the last")


class Choice(ApiModel):
    """One of ``values``, with optional ``weights`` (normalised)."""

    values: list[float] = Field(min_length=1, max_length=1000)
    kind: Literal["choice"] = "choice"
    weights: Annotated[list[Annotated[float, Field(ge=0.0)]], Field(min_length=1, max_length=1000)] | None = Field(
        default=None, description="one per value, >= 0, summing to more than 0"
    )


class CollisionSummary(ApiModel):
    hull_vertices: int
    input_faces: int = Field(description="faces of the mesh decomposed (after decimation)")
    parts: int
    seconds: float
    settings: dict[str, float | int]


class Constant(ApiModel):
    """Always ``value``."""

    value: float
    kind: Literal["constant"] = "constant"


class DatasetFile(ApiModel):
    path: str = Field(description="path inside the dataset (LeRobot v3.0 layout)")
    size: int = Field(ge=0)
    url: str = Field(description="presigned GET URL, no credentials needed until expires_at")
    sha256: str | None = Field(default=None, description="null for manifest.json itself")


class DatasetFiles(ApiModel):
    dataset_id: str
    expires_at: datetime
    files: list[DatasetFile]


class DatasetImport(ApiModel):
    """Demonstrations in the LeRobot v3.0 layout to register as one of the tenant's datasets (copied)."""

    dataset_id: str = Field(
        pattern="^[a-z0-9][a-z0-9_\\-]{0,62}$", description="the new dataset's id (409 if the tenant has it)"
    )
    source: str = Field(
        pattern="^(s3://[a-z0-9][a-z0-9.\\-]{1,61}[a-z0-9](/\\S*)?|local:\\S+)$",
        description="s3://bucket/prefix (read with the server's S3 credentials) or local:<path> under the server's import root",
    )


class DatasetSummary(ApiModel):
    created_at: datetime
    dataset_id: str
    episodes: int = Field(ge=0)
    frames: int = Field(ge=0)
    jobs: list[str] = Field(description="ids of the jobs that wrote the dataset, oldest first")
    updated_at: datetime
    yield_: float = Field(ge=0.0, le=1.0, alias="yield")


class DatasetList(ApiModel):
    items: list[DatasetSummary]
    next_cursor: str | None = None


class FileInfo(ApiModel):
    sha256: str
    size: int = Field(ge=0)


class DatasetManifest(ApiModel):
    """A dataset's ``manifest.json`` (LeRobot v3.0 layout beside it): counts, provenance, files."""

    cameras: list[str]
    code_version: str
    counts: dict[str, int]
    created_at: datetime
    dataset_id: str
    files: dict[str, FileInfo]
    info: dict[str, int]
    jobs: list[dict[str, Any]]
    kind: Literal["accepted", "rejected"]
    policies: list[str]
    tasks: list[str]
    updated_at: datetime


class DatasetTarget(ApiModel):
    """Where the episodes go: a new dataset, or appended to an existing one (``append=True``)."""

    id: str = Field(
        pattern="^[a-z0-9][a-z0-9_\\-]{0,62}$", description="dataset id: lower-case letters, digits, '_' and '-'"
    )
    append: bool = False


class ObjectWeight(ApiModel):
    """One of the tenant's library objects (``POST /objects``), and how often it is drawn."""

    id: str = Field(pattern="^obj-[0-9a-f]{12}-[0-9a-f]{8}$", description="an object id, as POST /objects returned it")
    weight: float = Field(
        default=1.0, le=1000000.0, gt=0.0, description="relative frequency (normalised over the objects)"
    )


class DistributionFitRequest(ApiModel):
    """``POST /objects/fit-distribution``: the objects p(φ) is fitted to, and how far it spreads around them."""

    objects: list[ObjectWeight] = Field(min_length=1, max_length=64)
    axis_spread: float = Field(default=0.1, ge=0.0, le=0.5, description="relative σ of each semi-axis")
    eps_spread: float = Field(default=0.1, ge=0.0, le=0.5, description="σ of each exponent")


class ErrorMessage(ApiModel):
    """Every error other than a validation error: what went wrong, in words."""

    detail: str


class EstimateSpread(ApiModel):
    """One field's per-episode estimates, degrees."""

    count: int = Field(ge=0)
    max: float
    mean: float
    min: float
    std: float


class EvaluatedLibraryObject(ApiModel):
    """One of the tenant's library objects, at a scale, standing as its file stands it or lying in its most
    stable rest pose."""

    id: str = Field(pattern="^obj-[0-9a-f]{12}-[0-9a-f]{8}$", description="an object id, as POST /objects returned it")
    content_sha256: Annotated[str, Field(pattern="^[0-9a-f]{64}$")] | None = Field(
        default=None, description="set by the server: the object's file as the job grasps it"
    )
    model_id: Annotated[str, Field(pattern="^[0-9a-f]{16}$")] | None = Field(
        default=None, description="set by the server: its model"
    )
    pose: Literal["rest", "standing"] = "rest"
    scale: float = Field(default=1.0, ge=0.5, le=2.0)
    weight: float = Field(
        default=1.0, le=1000000.0, gt=0.0, description="relative frequency (normalised over the objects)"
    )


class Shape(ApiModel):
    """φ: superquadric semi-axes (metres) and exponents, in ``ShapeParams.BOUNDS``."""

    a1: float = Field(le=1.0, gt=0.005)
    a2: float = Field(le=1.0, gt=0.005)
    a3: float = Field(le=1.0, gt=0.005)
    eps1: float = Field(le=2.0, gt=0.0)
    eps2: float = Field(le=2.0, gt=0.0)


class EvaluatedObject(ApiModel):
    """One object of the evaluation: its shape (a superquadric, or one of the tenant's ``library_object``),
    colour, density (kg/m³) and sliding friction coefficient, and whether it is in the training distribution
    (ID) or out of it (OOD). A library object has its own friction, and its own density where its upload gave
    one: those win over ``density_kg_m3`` and ``friction`` here."""

    group: Literal["ID", "OOD"]
    name: str = Field(min_length=1, max_length=64, pattern="^[A-Za-z0-9_.-]+$")
    rgb: tuple[
        Annotated[float, Field(ge=0.0, le=1.0)],
        Annotated[float, Field(ge=0.0, le=1.0)],
        Annotated[float, Field(ge=0.0, le=1.0)],
    ]
    density_kg_m3: float = Field(
        default=650.0, le=5000.0, gt=0.0, description="default: the middle of generation's range"
    )
    friction: float = Field(default=1.0, le=3.0, gt=0.0, description="default: generation's")
    library_object: EvaluatedLibraryObject | None = None
    shape: Shape | None = None


class EvaluationProgress(ApiModel):
    trials_done: int = Field(default=0, ge=0)
    trials_total: int = Field(default=0, ge=0)


class GroupResult(ApiModel):
    successes: int = Field(ge=0)
    table: str
    trials: int = Field(ge=0)


class ObjectResult(ApiModel):
    """One object's outcome: successes over trials, why the failures failed, and the frame strip's key."""

    group: Literal["ID", "OOD"]
    name: str
    successes: int = Field(ge=0)
    table: str
    trials: int = Field(ge=0)
    reasons: dict[str, int] = Field(default_factory=dict, description="failure reason → count")
    strip: str | None = Field(default=None, description="store key of a PNG: first and last frame of the first trials")


class Normal(ApiModel):
    """Normal(mean, std), optionally clipped to [clip_low, clip_high]."""

    mean: float
    std: float = Field(ge=0.0)
    clip_high: float | None = None
    clip_low: float | None = None
    kind: Literal["normal"] = "normal"


class Uniform(ApiModel):
    """Uniform on [low, high]."""

    high: float
    low: float
    kind: Literal["uniform"] = "uniform"


class RandomizationConfig(ApiModel):
    """Domain randomization. Each field is a distribution; a constant turns it off.

    Object position is relative to the table centre (metres), yaw in degrees; ``standing_prob`` is the
    chance an object stands on its a3 axis instead of lying on its side. Colour and texture draws pick
    from a palette / a set of procedural textures; light and camera jitters are offsets from nominal."""

    camera_position_jitter_m: Constant | Uniform | Normal | Choice = Field(
        default=cast(Any, {"high": 0.02, "kind": "uniform", "low": -0.02}), validate_default=True
    )
    camera_rotation_jitter_deg: Constant | Uniform | Normal | Choice = Field(
        default=cast(Any, {"high": 2.0, "kind": "uniform", "low": -2.0}), validate_default=True
    )
    light_intensity_scale: Constant | Uniform | Normal | Choice = Field(
        default=cast(Any, {"high": 1.2, "kind": "uniform", "low": 0.6}), validate_default=True
    )
    light_position_jitter_m: Constant | Uniform | Normal | Choice = Field(
        default=cast(Any, {"high": 0.3, "kind": "uniform", "low": -0.3}), validate_default=True
    )
    object_colour: bool = True
    object_texture: bool = True
    object_x_m: Constant | Uniform | Normal | Choice = Field(
        default=cast(Any, {"high": 0.03, "kind": "uniform", "low": -0.03}), validate_default=True
    )
    object_y_m: Constant | Uniform | Normal | Choice = Field(
        default=cast(Any, {"high": 0.03, "kind": "uniform", "low": -0.03}), validate_default=True
    )
    object_yaw_deg: Constant | Uniform | Normal | Choice = Field(
        default=cast(Any, {"high": 180.0, "kind": "uniform", "low": -180.0}), validate_default=True
    )
    standing_prob: float = Field(default=0.0, ge=0.0, le=1.0)
    table_colour: bool = True


class VisualDomain(ApiModel):
    """One visual domain. A field left ``None`` takes the value the randomization drew for the trial; a
    value fixes it for every trial.

    :param randomization: the per-trial draws (object position and yaw always come from here).
    :param camera_offset_m: every camera moved by this much from the nominal rig, world frame, metres.
    :param camera_rotation_deg: every camera turned by these x, y, z angles (degrees) from nominal.
    :param light_intensity_scale: diffuse light intensity relative to nominal.
    :param light_offset_m: the key light moved by this much from nominal, metres.
    :param table_rgb: the table's colour, each channel in [0, 1].
    :param table_texture: "wood" (the generation table) or "plain".
    :param object_texture: "plain", "checker" or "noise" (the object's colour is always the evaluated object's).
    :param shadows: render shadows and reflections (about 30× the rendering cost on a CPU).
    :param image_noise_std: standard deviation of Gaussian pixel noise added to every frame, in 0–255 units."""

    camera_offset_m: tuple[float, float, float] | None = None
    camera_rotation_deg: tuple[float, float, float] | None = None
    image_noise_std: float = Field(default=0.0, ge=0.0, le=64.0)
    light_intensity_scale: Annotated[float, Field(le=5.0, gt=0.0)] | None = None
    light_offset_m: tuple[float, float, float] | None = None
    object_texture: Literal["plain", "checker", "noise"] | None = None
    randomization: RandomizationConfig = Field(
        default=cast(
            Any,
            {
                "camera_position_jitter_m": {"high": 0.02, "kind": "uniform", "low": -0.02},
                "camera_rotation_jitter_deg": {"high": 2.0, "kind": "uniform", "low": -2.0},
                "light_intensity_scale": {"high": 1.2, "kind": "uniform", "low": 0.6},
                "light_position_jitter_m": {"high": 0.3, "kind": "uniform", "low": -0.3},
                "object_colour": True,
                "object_texture": True,
                "object_x_m": {"high": 0.03, "kind": "uniform", "low": -0.03},
                "object_y_m": {"high": 0.03, "kind": "uniform", "low": -0.03},
                "object_yaw_deg": {"high": 180.0, "kind": "uniform", "low": -180.0},
                "standing_prob": 0.0,
                "table_colour": True,
            },
        ),
        validate_default=True,
    )
    shadows: bool = False
    table_rgb: tuple[float, float, float] | None = None
    table_texture: Literal["wood", "plain"] | None = None


class EvaluationResults(ApiModel):
    """What an evaluation found, per object and per group (ID, OOD), with the resolved visual domain."""

    domain: VisualDomain
    groups: dict[Literal["ID", "OOD"], GroupResult]
    objects: list[ObjectResult]


class PolicyRef(ApiModel):
    """The policy evaluated: a BC run's, a residual policy (on the privileged state, as generation runs it),
    or the reference skill alone."""

    kind: Literal["bc", "residual", "reference"]
    id: Annotated[str, Field(min_length=1, max_length=64)] | None = Field(
        default=None, description="required unless kind is reference"
    )


class SkillDistribution(ApiModel):
    """p(z): approach elevation above the table (degrees), azimuth (degrees), stand-off distance (metres).

    Defaults are the seed's top-down grasps: elevation 80° ± 10°."""

    azimuth_deg: Constant | Uniform | Normal | Choice = Field(
        default=cast(Any, {"high": 180.0, "kind": "uniform", "low": -180.0}), validate_default=True
    )
    elevation_deg: Constant | Uniform | Normal | Choice = Field(
        default=cast(Any, {"high": 90.0, "kind": "uniform", "low": 70.0}), validate_default=True
    )
    standoff_m: Constant | Uniform | Normal | Choice = Field(
        default=cast(Any, {"kind": "constant", "value": 0.12}), validate_default=True
    )


class EvaluationSpec(ApiModel):
    """Run a policy in closed loop on the listed objects, ``trials_per_object`` times each, in a visual domain.

    Trial k of every object starts from the same draw (object pose, approach z, image noise), derived from
    ``seed`` and k alone, so objects and policies are compared on the same cases and a fixed seed gives
    the same results.

    :param horizon_s: how long each trial runs; longer than the reference trajectory (4.3 s), so a slower lift
        still gets the success filter's hold window (the hand holds ξ's last pose after its end). A trial
        succeeds if generation's filter passes on the episode up to some step between ξ's end and the horizon.
    :param skill_distribution: p(z) the pre-grasp pose (where the hand starts: the arm's planned approach) is
        drawn from."""

    objects: list[EvaluatedObject] = Field(min_length=1, max_length=32)
    policy: PolicyRef
    domain: Literal["generation", "heldout"] | VisualDomain = "generation"
    hand: Literal["shadow_hand", "shadow_lite"] = "shadow_hand"
    horizon_s: float = Field(default=6.0, ge=4.3, le=20.0)
    seed: int = Field(default=0, ge=0, le=2147483647)
    skill_distribution: SkillDistribution = Field(
        default=cast(
            Any,
            {
                "azimuth_deg": {"high": 180.0, "kind": "uniform", "low": -180.0},
                "elevation_deg": {"high": 90.0, "kind": "uniform", "low": 70.0},
                "standoff_m": {"kind": "constant", "value": 0.12},
            },
        ),
        validate_default=True,
    )
    trials_per_object: int = Field(default=20, ge=1, le=200)


class Evaluation(ApiModel):
    """A closed-loop evaluation: its request, progress (trials done of all) and, once it has succeeded, the
    results in the seed's Table form (its record, less the tenant)."""

    created_at: datetime
    evaluation_id: str
    progress: EvaluationProgress
    spec: EvaluationSpec
    status: RunStatus
    error: str | None = None
    finished_at: datetime | None = None
    results: EvaluationResults | None = None
    started_at: datetime | None = None
    updated_at: datetime | None = None


class EvaluationList(ApiModel):
    items: list[Evaluation]
    next_cursor: str | None = Field(default=None, description="pass as ?cursor= for the next page; null on the last")


class FittedSuperquadric(ApiModel):
    centre_m: list[float]
    points: int
    rms_error_m: float = Field(description="RMS distance of the object's surface to the fitted one")
    rotation: list[list[float]] = Field(description="3×3, columns the superquadric's axes in the object frame")
    shape: dict[str, float] = Field(description="a1, a2, a3 (m), eps1, eps2")


class FittedObject(ApiModel):
    name: str
    object_id: str
    superquadric: FittedSuperquadric


class LibraryObjectRef(ApiModel):
    """A library object in a run, resolved by the server to the content the run grasps."""

    id: str = Field(pattern="^obj-[0-9a-f]{12}-[0-9a-f]{8}$", description="an object id, as POST /objects returned it")
    content_sha256: Annotated[str, Field(pattern="^[0-9a-f]{64}$")] | None = Field(
        default=None, description="set by the server: the object's file as the job grasps it"
    )
    model_id: Annotated[str, Field(pattern="^[0-9a-f]{16}$")] | None = Field(
        default=None, description="set by the server: its model"
    )
    weight: float = Field(
        default=1.0, le=1000000.0, gt=0.0, description="relative frequency (normalised over the objects)"
    )


class LibraryObjects(ApiModel):
    """p(φ) over the tenant's own objects: each drawn by weight, scaled by a draw of ``scale``, placed standing
    as its file stands it or lying in its most stable rest pose."""

    kind: Literal["library"]
    objects: list[LibraryObjectRef] = Field(min_length=1, max_length=64)
    pose: Literal["rest", "standing"] = "rest"
    scale: Constant | Uniform | Normal | Choice = Field(
        default=cast(Any, {"kind": "constant", "value": 1.0}), validate_default=True
    )


class ObjectDistribution(ApiModel):
    """p(φ): one distribution per superquadric parameter. Semi-axes in metres. Defaults are the seed's."""

    a1: Constant | Uniform | Normal | Choice = Field(
        default=cast(Any, {"high": 0.05, "kind": "uniform", "low": 0.02}), validate_default=True
    )
    a2: Constant | Uniform | Normal | Choice = Field(
        default=cast(Any, {"high": 0.05, "kind": "uniform", "low": 0.02}), validate_default=True
    )
    a3: Constant | Uniform | Normal | Choice = Field(
        default=cast(Any, {"high": 0.1, "kind": "uniform", "low": 0.05}), validate_default=True
    )
    eps1: Constant | Uniform | Normal | Choice = Field(
        default=cast(Any, {"high": 2.0, "kind": "uniform", "low": 0.1}), validate_default=True
    )
    eps2: Constant | Uniform | Normal | Choice = Field(
        default=cast(Any, {"high": 2.0, "kind": "uniform", "low": 0.1}), validate_default=True
    )


class RenderConfig(ApiModel):
    """Camera images recorded per control step. Shadows are off by default: on the CPU they cost far more
    than the rest of a frame. ``multisamples`` is the anti-aliasing's samples per pixel (MuJoCo's
    ``offsamples``): a software rasterizer's cost grows with it (``bench/sim.py`` measures), and 0 draws
    hard edges."""

    cameras: list[Literal["left", "right", "overview", "closeup"]] = Field(
        default=cast(Any, ["left"]), validate_default=True, min_length=1, max_length=4
    )
    enabled: bool = True
    height: int = Field(default=128, ge=16, le=1024)
    multisamples: Literal[0, 2, 4, 8] = 4
    shadows: bool = False
    width: int = Field(default=128, ge=16, le=1024)


class WristMotionConfig(ApiModel):
    """How the arm moves the wrist toward each commanded pose within a control step
    (``dexfactory.sim.wrist_motion``): the target is updated ``update_hz`` times a second, its speed and
    acceleration limited. The defaults are well inside what a UR10e's tool can do (1 m/s; the arm's joints
    reach about 3 rad/s) and above what the reference skill asks (≤ 0.2 m/s), so they bound the residual's
    and the shake's motion, not the skill's."""

    accel_m_s2: float = Field(default=4.0, le=50.0, gt=0.0)
    angular_accel_rad_s2: float = Field(default=20.0, le=200.0, gt=0.0)
    angular_speed_rad_s: float = Field(default=2.0, le=10.0, gt=0.0)
    speed_m_s: float = Field(default=0.5, le=2.0, gt=0.0)
    update_hz: float = Field(default=100.0, ge=10.0, le=1000.0)


class SceneConfig(ApiModel):
    """Physical scene. Physics runs at 1 / timestep_s (500 Hz by default).

    ``contact_dims`` is MuJoCo's ``condim`` of every contact on the object and on the table: 6 resists
    sliding, twisting and rolling, 4 sliding and twisting, 3 sliding only. ``object_hull_vertices`` bounds
    the vertices of a superquadric's collision hull (MuJoCo's ``maxhullvert``; None: its full hull); a
    library object collides through convex parts already bounded when it was imported. Both cost physics
    time and may change grasps: ``bench/sim.py`` measures each against the defaults.

    ``object_density_kg_m3`` is drawn per episode (a number is a constant): the default spans packaged goods,
    300–1,000 kg/m³ (a cereal box to a can of food). ``object_friction`` acts between the object and the
    hand, ``table_friction`` between the object (or the hand) and the table."""

    contact_dims: Literal[3, 4, 6] = 4
    hand: Literal["shadow_hand", "shadow_lite"] = "shadow_hand"
    object_density_kg_m3: Constant | Uniform | Normal | Choice = Field(
        default=cast(Any, {"high": 1000.0, "kind": "uniform", "low": 300.0}), validate_default=True
    )
    object_friction: float = Field(default=1.0, le=3.0, gt=0.0)
    object_hull_vertices: Annotated[int, Field(ge=4, le=10000)] | None = None
    table_friction: float = Field(default=0.8, le=3.0, gt=0.0)
    timestep_s: float = Field(default=0.002, ge=0.0001, le=0.01)
    wrist_motion: WristMotionConfig = Field(
        default=cast(
            Any,
            {
                "accel_m_s2": 4.0,
                "angular_accel_rad_s2": 20.0,
                "angular_speed_rad_s": 2.0,
                "speed_m_s": 0.5,
                "update_hz": 100.0,
            },
        ),
        validate_default=True,
    )


class SkillTiming(ApiModel):
    """Phases of the reference grasp skill, seconds, and the lift height in metres."""

    approach_s: float = Field(default=1.5, le=10.0, gt=0.0)
    close_s: float = Field(default=1.0, le=10.0, gt=0.0)
    control_hz: float = Field(default=10.0, ge=1.0, le=100.0)
    hold_s: float = Field(default=0.8, ge=0.0, le=10.0)
    lift_height_m: float = Field(default=0.12, le=0.5, gt=0.0)
    lift_s: float = Field(default=1.0, le=10.0, gt=0.0)


class ShakeConfig(ApiModel):
    """The shake after the hold: the wrist circles in the vertical plane through its x axis (world frame),
    ``amplitude_m`` at ``frequency_hz`` for ``duration_s`` — briskly, as a robot carrying the object would
    move. An object held by a marginal pinch falls out or slips. Soft contacts can carry an object on the
    fingers sunk into it, which no real hand does: the hand may be at most ``max_penetration_m`` inside the
    object at any step of the shake (stiff contacts, the default, stay under 3 mm). Not recorded."""

    amplitude_m: float = Field(default=0.02, ge=0.0, le=0.1)
    duration_s: float = Field(default=1.0, le=5.0, gt=0.0)
    enabled: bool = True
    frequency_hz: float = Field(default=2.0, le=10.0, gt=0.0)
    max_penetration_m: float = Field(default=0.005, le=0.05, gt=0.0)


class SuccessConfig(ApiModel):
    """The episode filter: lifted at least ``lift_height_m`` above its resting height and held for
    ``hold_s`` seconds, moving less than ``max_slip_m`` relative to the palm from the start of the lift to
    the end of the hold, and then through the shake (``shake``) still lifted and within ``max_slip_m``."""

    hold_s: float = Field(default=0.5, ge=0.0)
    lift_height_m: float = Field(default=0.05, gt=0.0)
    max_slip_m: float = Field(default=0.02, gt=0.0)
    shake: ShakeConfig = Field(
        default=cast(
            Any,
            {"amplitude_m": 0.02, "duration_s": 1.0, "enabled": True, "frequency_hz": 2.0, "max_penetration_m": 0.005},
        ),
        validate_default=True,
    )


class MixtureComponent(ApiModel):
    """One superquadric of a mixture (semi-axes in metres) and its relative frequency."""

    a1: float = Field(le=1.0, gt=0.005)
    a2: float = Field(le=1.0, gt=0.005)
    a3: float = Field(le=1.0, gt=0.005)
    eps1: float = Field(ge=0.1, le=2.0)
    eps2: float = Field(ge=0.1, le=2.0)
    weight: float = Field(default=1.0, le=1000000.0, gt=0.0)


class SuperquadricMixture(ApiModel):
    """p(φ) as superquadrics drawn around given ones (``POST /objects/fit-distribution`` fits it to library
    objects): a component by weight, its semi-axes scaled by exp(N(0, ``axis_spread``)), its exponents moved by
    N(0, ``eps_spread``), each clipped to its allowed range."""

    components: list[MixtureComponent] = Field(min_length=1, max_length=64)
    kind: Literal["mixture"]
    axis_spread: float = Field(default=0.1, ge=0.0, le=0.5, description="relative σ of each semi-axis")
    eps_spread: float = Field(default=0.1, ge=0.0, le=0.5, description="σ of each exponent")


class GenerationSpec(ApiModel):
    """``num_trajectories`` accepted grasp demonstrations from p(z) and p(φ), in shards of ``shard_size``.

    :param policy: "reference" for the zero residual, a residual policy id, or "auto": when the job is
        submitted, the shipped default residual if it serves the job's hand and timing and beats the
        reference skill, else "reference" (the job's record names the one chosen).
    :param max_attempts_per_trajectory: attempt budget of each trajectory slot: a slot retries with its own
        seeds until a grasp is accepted or the budget is spent (then the job reports the shortfall).
    :param keep_rejected: also store rejected episodes, flagged, for people who study failures."""

    dataset: DatasetTarget | None = Field(
        default=None, description="where the episodes go; none: a new dataset named after the job, when it is submitted"
    )
    keep_rejected: bool = False
    max_attempts_per_trajectory: int = Field(default=8, ge=1, le=100)
    num_trajectories: int = Field(default=24, ge=1, le=100000)
    object_distribution: ObjectDistribution | SuperquadricMixture | LibraryObjects = Field(
        default=cast(
            Any,
            {
                "a1": {"high": 0.05, "kind": "uniform", "low": 0.02},
                "a2": {"high": 0.05, "kind": "uniform", "low": 0.02},
                "a3": {"high": 0.1, "kind": "uniform", "low": 0.05},
                "eps1": {"high": 2.0, "kind": "uniform", "low": 0.1},
                "eps2": {"high": 2.0, "kind": "uniform", "low": 0.1},
            },
        ),
        validate_default=True,
    )
    policy: str = Field(default="auto", min_length=1, max_length=128)
    randomization: RandomizationConfig = Field(
        default=cast(
            Any,
            {
                "camera_position_jitter_m": {"high": 0.02, "kind": "uniform", "low": -0.02},
                "camera_rotation_jitter_deg": {"high": 2.0, "kind": "uniform", "low": -2.0},
                "light_intensity_scale": {"high": 1.2, "kind": "uniform", "low": 0.6},
                "light_position_jitter_m": {"high": 0.3, "kind": "uniform", "low": -0.3},
                "object_colour": True,
                "object_texture": True,
                "object_x_m": {"high": 0.03, "kind": "uniform", "low": -0.03},
                "object_y_m": {"high": 0.03, "kind": "uniform", "low": -0.03},
                "object_yaw_deg": {"high": 180.0, "kind": "uniform", "low": -180.0},
                "standing_prob": 0.0,
                "table_colour": True,
            },
        ),
        validate_default=True,
    )
    render: RenderConfig = Field(
        default=cast(
            Any,
            {"cameras": ["left"], "enabled": True, "height": 128, "multisamples": 4, "shadows": False, "width": 128},
        ),
        validate_default=True,
    )
    scene: SceneConfig = Field(
        default=cast(
            Any,
            {
                "contact_dims": 4,
                "hand": "shadow_hand",
                "object_density_kg_m3": {"high": 1000.0, "kind": "uniform", "low": 300.0},
                "object_friction": 1.0,
                "table_friction": 0.8,
                "timestep_s": 0.002,
                "wrist_motion": {
                    "accel_m_s2": 4.0,
                    "angular_accel_rad_s2": 20.0,
                    "angular_speed_rad_s": 2.0,
                    "speed_m_s": 0.5,
                    "update_hz": 100.0,
                },
            },
        ),
        validate_default=True,
    )
    seed: int = Field(default=0, ge=0, le=9007199254740991)
    shard_size: int = Field(default=8, ge=1, le=1000)
    skill_distribution: SkillDistribution = Field(
        default=cast(
            Any,
            {
                "azimuth_deg": {"high": 180.0, "kind": "uniform", "low": -180.0},
                "elevation_deg": {"high": 90.0, "kind": "uniform", "low": 70.0},
                "standoff_m": {"kind": "constant", "value": 0.12},
            },
        ),
        validate_default=True,
    )
    success: SuccessConfig = Field(
        default=cast(
            Any,
            {
                "hold_s": 0.5,
                "lift_height_m": 0.05,
                "max_slip_m": 0.02,
                "shake": {
                    "amplitude_m": 0.02,
                    "duration_s": 1.0,
                    "enabled": True,
                    "frequency_hz": 2.0,
                    "max_penetration_m": 0.005,
                },
            },
        ),
        validate_default=True,
    )
    task: str = Field(default="Grasp the object on the table and lift it.", min_length=1, max_length=500)
    timing: SkillTiming = Field(
        default=cast(
            Any,
            {
                "approach_s": 1.5,
                "close_s": 1.0,
                "control_hz": 10.0,
                "hold_s": 0.8,
                "lift_height_m": 0.12,
                "lift_s": 1.0,
            },
        ),
        validate_default=True,
    )


class ValidationError(ApiModel):
    loc: list[str | int]
    msg: str
    type: str
    ctx: dict[str, Any] = Field(default_factory=dict)
    input: Any = None


class HTTPValidationError(ApiModel):
    detail: list[ValidationError] = Field(default_factory=list)


class HardEpisodeReplay(ApiModel):
    """Replay of episodes the policy failed (after prioritised level replay, Jiang et al. 2021): the reference
    skill already grasps most shapes, so fresh samples teach little; re-drawing a recently failed (φ, z) with
    probability ``prob`` spends the steps where the residual is needed. A replayed case leaves the buffer once
    it succeeds. Evaluation always uses fresh draws from p(φ) and p(z)."""

    buffer_size: int = Field(default=256, ge=1, le=100000)
    prob: float = Field(default=0.5, ge=0.0, le=1.0)


class Health(ApiModel):
    status: Literal["ok"] = "ok"


class JobProgress(ApiModel):
    """How far a job is: shards, rollouts and accepted episodes, and the rate they arrive at."""

    shards_total: int = Field(ge=0)
    target: int = Field(ge=0, description="accepted episodes the job asks for")
    accepted: int = Field(default=0, ge=0, description="accepted episodes so far")
    attempted: int = Field(default=0, ge=0, description="rollouts so far, accepted or not")
    eta_s: Annotated[float, Field(ge=0.0)] | None = Field(
        default=None, description="seconds to the target at the current rate"
    )
    rate_per_s: Annotated[float, Field(ge=0.0)] | None = Field(
        default=None, description="accepted episodes per second since the start"
    )
    shard_tries: int = Field(default=0, ge=0, description="shard executions, retries included")
    shards_done: int = Field(default=0, ge=0)
    shards_failed: int = Field(default=0, ge=0, description="shards that failed on their last try")
    shards_running: int = Field(default=0, ge=0)
    started_at: datetime | None = None
    yield_: float = Field(default=0.0, ge=0.0, le=1.0, alias="yield", description="accepted / attempted")


class JobResult(ApiModel):
    """What a finished job left behind: the dataset (tenant-relative id) and its counts."""

    accepted: int = Field(ge=0)
    attempted: int = Field(ge=0)
    dataset_episodes: int = Field(ge=0, description="episodes in the dataset after this job")
    dataset_id: str
    rejected_dataset_id: str | None = None


class Job(ApiModel):
    created_at: datetime
    dataset_id: str = Field(description="the target dataset (the spec's dataset.id)")
    job_id: str
    progress: JobProgress
    spec: GenerationSpec
    state: RunStatus
    updated_at: datetime
    errors: list[str] = Field(default_factory=list, description="shard failures and the reason a job failed")
    idempotency_key: str | None = None
    result: JobResult | None = None


class JobList(ApiModel):
    items: list[Job]
    next_cursor: str | None = Field(default=None, description="pass as ?cursor= for the next page; null on the last")


class ObjectDistributionFit(ApiModel):
    """p(φ) fitted to library objects: a job's (or a training's) ``object_distribution``, and each object's fit."""

    object_distribution: SuperquadricMixture
    objects: list[FittedObject]


Units = Literal["m", "cm", "mm"]


class ObjectProperties(ApiModel):
    """The physical properties a tenant gives its object (density or mass, not both; neither: 650 kg/m³)."""

    density_kg_m3: Annotated[float, Field(le=25000.0, gt=10.0)] | None = Field(
        default=None, description="kg/m³; or give mass_kg"
    )
    friction: float = Field(default=1.0, le=3.0, gt=0.05, description="sliding friction against the hand")
    mass_kg: Annotated[float, Field(le=20.0, gt=0.001)] | None = Field(
        default=None, description="kg; sets the density from the volume"
    )
    rgba: tuple[float, float, float, float] | None = Field(
        default=None, description="colour, each 0–1; none: the file's own colours, or the factory's default"
    )
    units: Units = Field(default="m", description="the unit of the file's coordinates")


class ObjectResults(ApiModel):
    """What the import made: measured sizes, mass, repairs, the collision model and the fitted superquadric."""

    collision: CollisionSummary | None = Field(description="the convex parts (none: a cloud's superquadric)")
    density_kg_m3: float
    extents_m: list[float]
    import_s: float
    mass_kg: float
    repairs: list[str] = Field(description="what the import changed to make it a closed solid")
    rest_poses: int = Field(description="stable poses lying objects are drawn from")
    superquadric: FittedSuperquadric
    volume_m3: float
    watertight: bool = Field(description="whether the file's mesh was closed as uploaded (a cloud: false)")


class ObjectView(ApiModel):
    """A library object as its tenant sees it."""

    content_sha256: str
    created_at: datetime
    filename: str
    format: str
    kind: Literal["mesh", "point_cloud"]
    name: str
    object_id: str
    properties: ObjectProperties
    size_bytes: int
    status: RunStatus
    error: str | None = None
    finished_at: datetime | None = None
    results: ObjectResults | None = None
    started_at: datetime | None = None
    updated_at: datetime | None = None


class ObjectList(ApiModel):
    items: list[ObjectView]
    next_cursor: str | None = Field(default=None, description="pass as ?cursor= for the next page; null on the last")


class ObjectSource(ApiModel):
    """``POST /objects/import``: a file in a store, and what ``POST /objects``'s form says of it."""

    source: str = Field(
        max_length=1024,
        pattern="^(s3://|local:).+",
        description="s3://bucket/…/mug.stl (read with the server's credentials) or local:<path> under its import root",
    )
    name: Annotated[str, Field(max_length=120)] | None = Field(
        default=None, description="a label; default: the file's name"
    )
    properties: ObjectProperties = Field(default=cast(Any, {"friction": 1.0, "units": "m"}), validate_default=True)


class PPOParams(ApiModel):
    """PPO hyperparameters (Schulman et al. 2017; stable-baselines3 names). Defaults are the team's first
    measured recipe: [256, 256] MLP, 2048 steps per update (``n_steps`` is per environment: 1024 × 2 envs),
    batch 256, lr 3e-4 (constant unless ``lr_schedule`` says otherwise), and a small initial action noise
    (std e^-1.6 ≈ 0.2 of the bounds)."""

    batch_size: int = Field(default=256, ge=8, le=65536)
    clip_range: float = Field(default=0.2, le=1.0, gt=0.0)
    ent_coef: float = Field(default=0.0, ge=0.0, le=1.0)
    gae_lambda: float = Field(default=0.95, le=1.0, gt=0.0)
    gamma: float = Field(default=0.99, le=1.0, gt=0.0)
    learning_rate: float = Field(default=0.0003, le=1.0, gt=0.0)
    log_std_init: float = Field(default=-1.6, ge=-5.0, le=1.0)
    lr_schedule: Literal["constant", "linear"] = Field(
        default="constant", description="linear: decay to 0 at total_timesteps, so the last checkpoints change little"
    )
    n_epochs: int = Field(default=10, ge=1, le=100)
    n_steps: int = Field(default=1024, ge=16, le=65536)
    net_arch: list[Annotated[int, Field(ge=1, le=4096)]] = Field(
        default=cast(Any, [256, 256]), validate_default=True, min_length=1, max_length=6
    )


class ResidualBounds(ApiModel):
    """Largest residual per component: wrist position (m), wrist rotation (rad, rotation vector in the
    wrist frame), finger actuator targets (rad)."""

    finger_rad: float = Field(default=0.3, ge=0.0, le=1.5)
    wrist_position_m: float = Field(default=0.02, ge=0.0, le=0.1)
    wrist_rotation_rad: float = Field(default=0.2, ge=0.0, le=1.0)


class RewardWeights(ApiModel):
    """Weights of the reward r = r_dist + r_force + r_pick + r_smooth (``dexfactory.rl.reward``).

    :param dist: weight of the mean fingertip-to-contact-point distance (per metre).
    :param force: reward for each fingertip whose contact force is in the stable band, averaged.
    :param force_band_n: the stable band of fingertip force magnitudes, newtons (low, high).
    :param pick: per-step bonus while the object is above ``pick_height_m``.
    :param pick_height_m: object height above its resting height that earns ``pick``, metres.
    :param success: bonus on the last step when the success filter accepts the episode.
    :param action_rate: penalty per step on the mean squared change of the normalised residual since the
        previous step (zero before the first), so the residual — and the demonstrations — move smoothly."""

    action_rate: float = Field(default=0.25, ge=0.0, le=100.0)
    dist: float = Field(default=2.0, ge=0.0, le=100.0)
    force: float = Field(default=0.2, ge=0.0, le=100.0)
    force_band_n: tuple[float, float] = Field(default=cast(Any, [0.2, 20.0]), validate_default=True)
    pick: float = Field(default=1.0, ge=0.0, le=100.0)
    pick_height_m: float = Field(default=0.03, ge=0.0, le=1.0)
    success: float = Field(default=5.0, ge=0.0, le=1000.0)


class TrainingSpec(ApiModel):
    """Train a residual policy π_θ with PPO on privileged state over the reference grasp skill."""

    bounds: ResidualBounds = Field(
        default=cast(Any, {"finger_rad": 0.3, "wrist_position_m": 0.02, "wrist_rotation_rad": 0.2}),
        validate_default=True,
    )
    eval_every_timesteps: int = Field(default=20000, ge=64)
    eval_seed: int = Field(default=12345, ge=0)
    eval_shapes: int = Field(default=50, ge=1, le=10000)
    max_wall_s: Annotated[float, Field(gt=0.0)] | None = Field(
        default=None, description="stop training after this many seconds (then a last evaluation), if sooner"
    )
    n_envs: int = Field(default=2, ge=1, le=64)
    object_distribution: ObjectDistribution | SuperquadricMixture | LibraryObjects = Field(
        default=cast(
            Any,
            {
                "a1": {"high": 0.05, "kind": "uniform", "low": 0.02},
                "a2": {"high": 0.05, "kind": "uniform", "low": 0.02},
                "a3": {"high": 0.1, "kind": "uniform", "low": 0.05},
                "eps1": {"high": 2.0, "kind": "uniform", "low": 0.1},
                "eps2": {"high": 2.0, "kind": "uniform", "low": 0.1},
            },
        ),
        validate_default=True,
    )
    ppo: PPOParams = Field(
        default=cast(
            Any,
            {
                "batch_size": 256,
                "clip_range": 0.2,
                "ent_coef": 0.0,
                "gae_lambda": 0.95,
                "gamma": 0.99,
                "learning_rate": 0.0003,
                "log_std_init": -1.6,
                "lr_schedule": "constant",
                "n_epochs": 10,
                "n_steps": 1024,
                "net_arch": [256, 256],
            },
        ),
        validate_default=True,
    )
    randomization: RandomizationConfig = Field(
        default=cast(
            Any,
            {
                "camera_position_jitter_m": {"high": 0.02, "kind": "uniform", "low": -0.02},
                "camera_rotation_jitter_deg": {"high": 2.0, "kind": "uniform", "low": -2.0},
                "light_intensity_scale": {"high": 1.2, "kind": "uniform", "low": 0.6},
                "light_position_jitter_m": {"high": 0.3, "kind": "uniform", "low": -0.3},
                "object_colour": True,
                "object_texture": True,
                "object_x_m": {"high": 0.03, "kind": "uniform", "low": -0.03},
                "object_y_m": {"high": 0.03, "kind": "uniform", "low": -0.03},
                "object_yaw_deg": {"high": 180.0, "kind": "uniform", "low": -180.0},
                "standing_prob": 0.0,
                "table_colour": True,
            },
        ),
        validate_default=True,
        description="the generation jobs' own by default: train where the data is made",
    )
    replay: HardEpisodeReplay = Field(default=cast(Any, {"buffer_size": 256, "prob": 0.5}), validate_default=True)
    reward: RewardWeights = Field(
        default=cast(
            Any,
            {
                "action_rate": 0.25,
                "dist": 2.0,
                "force": 0.2,
                "force_band_n": [0.2, 20.0],
                "pick": 1.0,
                "pick_height_m": 0.03,
                "success": 5.0,
            },
        ),
        validate_default=True,
    )
    scene: SceneConfig = Field(
        default=cast(
            Any,
            {
                "contact_dims": 4,
                "hand": "shadow_hand",
                "object_density_kg_m3": {"high": 1000.0, "kind": "uniform", "low": 300.0},
                "object_friction": 1.0,
                "table_friction": 0.8,
                "timestep_s": 0.002,
                "wrist_motion": {
                    "accel_m_s2": 4.0,
                    "angular_accel_rad_s2": 20.0,
                    "angular_speed_rad_s": 2.0,
                    "speed_m_s": 0.5,
                    "update_hz": 100.0,
                },
            },
        ),
        validate_default=True,
    )
    seed: int = Field(default=0, ge=0, le=2147483647)
    shape_in_observation: bool = Field(
        default=False, description="the policy also observes the object's shape φ (privileged: the simulator knows it)"
    )
    skill_distribution: SkillDistribution = Field(
        default=cast(
            Any,
            {
                "azimuth_deg": {"high": 180.0, "kind": "uniform", "low": -180.0},
                "elevation_deg": {"high": 90.0, "kind": "uniform", "low": 70.0},
                "standoff_m": {"kind": "constant", "value": 0.12},
            },
        ),
        validate_default=True,
    )
    success: SuccessConfig = Field(
        default=cast(
            Any,
            {
                "hold_s": 0.5,
                "lift_height_m": 0.05,
                "max_slip_m": 0.02,
                "shake": {
                    "amplitude_m": 0.02,
                    "duration_s": 1.0,
                    "enabled": True,
                    "frequency_hz": 2.0,
                    "max_penetration_m": 0.005,
                },
            },
        ),
        validate_default=True,
    )
    timing: SkillTiming = Field(
        default=cast(
            Any,
            {
                "approach_s": 1.5,
                "close_s": 1.0,
                "control_hz": 10.0,
                "hold_s": 0.8,
                "lift_height_m": 0.12,
                "lift_s": 1.0,
            },
        ),
        validate_default=True,
    )
    total_timesteps: int = Field(default=200000, ge=64, le=50000000)
    validation_seed: int = Field(default=54321, ge=0, description="the validation shapes' seed; not eval_seed")
    validation_shapes: int = Field(
        default=200,
        ge=0,
        le=10000,
        description="fresh shapes the chosen checkpoint and the reference skill are measured on after training, which selection never saw (0: none); generation's `auto` trusts this figure over the selection's",
    )


class Policy(ApiModel):
    """A residual-policy training job and, once it has succeeded, the checkpoint jobs can generate with."""

    created_at: datetime
    policy_id: str
    spec: TrainingSpec
    status: RunStatus
    checkpoint: dict[str, Any] | None = None
    error: str | None = None
    evaluations: list[dict[str, Any]] = Field(default_factory=list)
    learning_curve: list[dict[str, Any]] = Field(default_factory=list)
    timesteps_done: int = 0
    validation: dict[str, Any] | None = Field(
        default=None,
        description="the chosen checkpoint beside the reference skill on fresh shapes selection never saw (seed, n, residual_success, reference_success, fixed, lost); jobs' `auto` uses a shipped policy only if it won here",
    )


class PolicyList(ApiModel):
    items: list[Policy]
    next_cursor: str | None = None


class Readiness(ApiModel):
    checks: dict[str, str] = Field(description="'ok' or what is wrong, per dependency (redis, store)")
    status: Literal["ready", "unavailable"]


class ShapePreviewRequest(ApiModel):
    """Shapes to draw: ``count`` draws of p(φ) with ``seed``."""

    count: int = Field(default=6, ge=1, le=12)
    object_distribution: ObjectDistribution = Field(
        default=cast(
            Any,
            {
                "a1": {"high": 0.05, "kind": "uniform", "low": 0.02},
                "a2": {"high": 0.05, "kind": "uniform", "low": 0.02},
                "a3": {"high": 0.1, "kind": "uniform", "low": 0.05},
                "eps1": {"high": 2.0, "kind": "uniform", "low": 0.1},
                "eps2": {"high": 2.0, "kind": "uniform", "low": 0.1},
            },
        ),
        validate_default=True,
    )
    seed: int = Field(default=0, ge=0, le=4294967295)
    tile_px: int = Field(default=160, ge=64, le=320, description="side of each shape's square tile, pixels")


class SkillDistributionFit(ApiModel):
    """p(z) fitted to a dataset's wrist trajectories, and the per-episode estimates behind it."""

    azimuth_deg: EstimateSpread | None = Field(description="null when every approach is (nearly) vertical")
    dataset_id: str
    elevation_deg: EstimateSpread
    episodes: int = Field(ge=0, description="episodes whose approach was estimated")
    skill_distribution: SkillDistribution = Field(description="ready to put in a job spec's skill_distribution")
    skipped: int = Field(ge=0, description="episodes whose wrist moved under 1 cm before contact")


__all__ = [
    "ApiModel",
    "Augmentation",
    "BCCheckpointRef",
    "BCRun",
    "BCRunList",
    "BCRunProgress",
    "BCRunSpec",
    "Choice",
    "CollisionSummary",
    "Constant",
    "DatasetFile",
    "DatasetFiles",
    "DatasetImport",
    "DatasetList",
    "DatasetManifest",
    "DatasetMix",
    "DatasetSummary",
    "DatasetTarget",
    "DistributionFitRequest",
    "ErrorMessage",
    "EstimateSpread",
    "EvaluatedLibraryObject",
    "EvaluatedObject",
    "Evaluation",
    "EvaluationList",
    "EvaluationProgress",
    "EvaluationResults",
    "EvaluationSpec",
    "FileInfo",
    "FittedObject",
    "FittedSuperquadric",
    "GenerationSpec",
    "GroupResult",
    "HTTPValidationError",
    "HardEpisodeReplay",
    "Health",
    "Inputs",
    "Job",
    "JobList",
    "JobProgress",
    "JobResult",
    "LibraryObjectRef",
    "LibraryObjects",
    "ManifestRef",
    "MixtureComponent",
    "Normal",
    "ObjectDistribution",
    "ObjectDistributionFit",
    "ObjectList",
    "ObjectProperties",
    "ObjectResult",
    "ObjectResults",
    "ObjectSource",
    "ObjectView",
    "ObjectWeight",
    "Optimisation",
    "PPOParams",
    "Policy",
    "PolicyList",
    "PolicyRef",
    "RandomizationConfig",
    "Readiness",
    "RenderConfig",
    "ResidualBounds",
    "RewardWeights",
    "RunStatus",
    "SceneConfig",
    "ShakeConfig",
    "Shape",
    "ShapePreviewRequest",
    "SkillDistribution",
    "SkillDistributionFit",
    "SkillTiming",
    "SuccessConfig",
    "SuperquadricMixture",
    "TrainingSpec",
    "Uniform",
    "Units",
    "ValidationError",
    "VisionBCModel",
    "VisualDomain",
    "WristMotionConfig",
]
