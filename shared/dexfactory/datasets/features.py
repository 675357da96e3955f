"""The episode schema: every column of a dataset's frames, declared once, in LeRobot's ``features`` form.

The shard writer builds its data files from it, finalize writes it as ``meta/info.json``'s ``features`` and
takes ``meta/stats.json`` over the columns it marks, and the reader, the torch dataset and the importer take
shapes from it. What a column is (dtype, meaning, units) is fixed (``COLUMNS``, ``IMAGE``); its shape and
per-entry names depend on the hand variant and on the cameras and image size (``hand_schema.episode_schema``).
Nothing here needs the simulator or a video codec, so the API's importer checks a source with it.

Beside the frames, each episode has one row of metadata: ``EPISODE_METADATA`` says what its columns are.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

from dexfactory.datasets import layout

Dtype = Literal["float32", "int64", "video"]

STATE = "observation.state"
CONTACTS = "observation.contacts"
PRIVILEGED = "observation.privileged"
ACTION = "action"
TIMESTAMP = "timestamp"
FRAME_INDEX = "frame_index"
EPISODE_INDEX = "episode_index"
INDEX = "index"
TASK_INDEX = "task_index"


@dataclass(frozen=True)
class Column:
    """What a column is, whatever the hand or camera.

    :param dtype: LeRobot's dtype; "float32" and "int64" columns are in the Parquet data files, "video"
        columns are MP4 files, one per camera.
    :param what: what its entries hold, in order.
    :param units: the units of its entries, in the same order.
    :param stats_from_data: ``meta/stats.json`` has its statistics, taken over the data files (image
        statistics come from per-episode moments instead).
    """

    dtype: Dtype
    what: str
    units: str
    stats_from_data: bool = False


COLUMNS: dict[str, Column] = {
    STATE: Column(
        "float32",
        "proprioception: wrist position, wrist quaternion (w, x, y, z), finger joint angles, one actuator torque "
        "per finger",
        "m, unitless, rad, N·m",
        stats_from_data=True,
    ),
    CONTACTS: Column("float32", "binarized fingertip contacts, thumb last", "0 or 1", stats_from_data=True),
    PRIVILEGED: Column(
        "float32",
        "the privileged simulator state s_t, in the blocks of dexfactory.sim.observation.privileged_blocks",
        "m, rad, unitless (per block)",
        stats_from_data=True,
    ),
    ACTION: Column(
        "float32",
        "observable action: wrist position delta, wrist rotation delta (rotation vector), then absolute finger "
        "joint targets in actuator order",
        "m, rad, rad",
        stats_from_data=True,
    ),
    TIMESTAMP: Column("float32", "time of the frame in its episode: frame_index / fps", "s", stats_from_data=True),
    FRAME_INDEX: Column("int64", "control step within the episode, from 0", "steps"),
    EPISODE_INDEX: Column("int64", "the episode, numbered across the dataset from 0", "index"),
    INDEX: Column("int64", "the frame, numbered across the dataset from 0", "index"),
    TASK_INDEX: Column("int64", "row of meta/tasks.parquet: the task's language instruction", "index"),
}
#: Every camera's column, ``observation.images.<camera>``.
IMAGE = Column("video", "RGB camera image, decoded from the camera's MP4 files", "pixel value 0–255")
IMAGE_AXES = ("height", "width", "channels")


@dataclass(frozen=True)
class VideoInfo:
    """How a camera's frames are encoded: LeRobot's ``info`` of a video feature. Sizes in pixels, fps in Hz.
    ``codec``, ``pix_fmt`` and ``encoder`` are None where a dataset does not say (LeRobot's own writer omits
    ``video.encoder``)."""

    height: int
    width: int
    fps: int
    codec: str | None = "h264"
    pix_fmt: str | None = None
    encoder: str | None = None
    channels: int = 3

    def lerobot(self) -> dict[str, Any]:
        entry = {
            "video.height": self.height, "video.width": self.width, "video.codec": self.codec,
            "video.pix_fmt": self.pix_fmt, "video.is_depth_map": False, "video.fps": self.fps,
            "video.channels": self.channels, "has_audio": False, "video.encoder": self.encoder,
        }  # fmt: skip
        return {k: v for k, v in entry.items() if v is not None}

    @classmethod
    def from_lerobot(cls, info: Mapping[str, Any]) -> VideoInfo:
        def text(key: str) -> str | None:
            return None if info.get(key) is None else str(info[key])

        return cls(
            height=int(info["video.height"]),
            width=int(info["video.width"]),
            fps=int(info["video.fps"]),
            codec=text("video.codec"),
            pix_fmt=text("video.pix_fmt"),
            encoder=text("video.encoder"),
            channels=int(info.get("video.channels", 3)),
        )


@dataclass(frozen=True)
class Feature:
    """One column of every frame: its key, what it is, and its shape for this dataset.

    :param key: the column's name in the data files and in ``info.json``.
    :param column: its dtype, meaning and units.
    :param shape: entries per frame: (D,) for a vector, (1,) for a scalar, (H, W, 3) for an image.
    :param names: the name of each entry, in order, or None where entries have no names.
    :param video: how an image column is encoded (video columns only).
    """

    key: str
    column: Column
    shape: tuple[int, ...]
    names: tuple[str, ...] | None = None
    video: VideoInfo | None = None

    @property
    def dtype(self) -> Dtype:
        return self.column.dtype

    @property
    def in_data_files(self) -> bool:
        return self.dtype != "video"

    def lerobot(self) -> dict[str, Any]:
        """The feature's entry in ``info.json``."""
        entry: dict[str, Any] = {
            "dtype": self.dtype,
            "shape": list(self.shape),
            "names": None if self.names is None else list(self.names),
        }
        if self.video is not None:
            entry["info"] = self.video.lerobot()
        return entry

    @classmethod
    def from_lerobot(cls, key: str, entry: Mapping[str, Any]) -> Feature:
        """The feature an ``info.json`` entry declares; refuses a column this schema does not know."""
        column = IMAGE if key.startswith(layout.image_key("")) else COLUMNS.get(key)
        if column is None:
            raise ValueError(f"unknown feature {key!r}; known: {sorted(COLUMNS)} and observation.images.<camera>")
        if missing := [k for k in ("dtype", "shape") if k not in entry]:
            raise ValueError(f"feature {key!r} has no {' or '.join(missing)}")
        if entry["dtype"] != column.dtype:
            raise ValueError(f"feature {key!r} has dtype {entry['dtype']!r}, this reader reads {column.dtype!r}")
        names = entry.get("names")
        info = entry.get("info")
        return cls(
            key=key,
            column=column,
            shape=tuple(int(n) for n in entry["shape"]),
            names=None if names is None else tuple(str(n) for n in names),
            video=None if info is None else VideoInfo.from_lerobot(info),
        )


@dataclass(frozen=True)
class EpisodeSchema:
    """The features of a dataset's frames, in order: camera images, then the data files' columns."""

    features: tuple[Feature, ...]

    def __getitem__(self, key: str) -> Feature:
        for feature in self.features:
            if feature.key == key:
                return feature
        raise KeyError(f"no feature {key!r}; this dataset has {[f.key for f in self.features]}")

    @property
    def data_features(self) -> tuple[Feature, ...]:
        """The Parquet data files' columns, in file order."""
        return tuple(f for f in self.features if f.in_data_files)

    @property
    def stats_keys(self) -> tuple[str, ...]:
        """The columns ``meta/stats.json`` takes from the data files."""
        return tuple(f.key for f in self.features if f.column.stats_from_data)

    def info_features(self) -> dict[str, Any]:
        """``info.json``'s ``features``."""
        return {f.key: f.lerobot() for f in self.features}

    @classmethod
    def from_info(cls, features: Mapping[str, Mapping[str, Any]]) -> EpisodeSchema:
        """The schema a dataset's ``info.json`` ``features`` declare. A feature this schema has no column for
        (an imported dataset's ``next.done``, say) is left out: its data stays in the files, unread."""
        known = {k: e for k, e in features.items() if k in COLUMNS or k.startswith(layout.image_key(""))}
        return cls(tuple(Feature.from_lerobot(key, entry) for key, entry in known.items()))


#: The columns of ``meta/dexfactory/episodes-*.parquet``: one row per episode, beside LeRobot's
#: ``meta/episodes``, saying what the episode was. Nested records are flattened with dots: ``shape.a1`` is
#: field ``a1`` of the episode's ``ShapeParams``, ``verdict.slip_m`` field ``slip_m`` of its ``SuccessVerdict``.
EPISODE_METADATA: dict[str, str] = {
    "episode_index": "the episode (joins meta/episodes and the data files' episode_index)",
    "job_id": "the generation job that made it",
    "shard_index": "the job's shard that made it",
    "slot": "its trajectory slot in the job (0 … num_trajectories − 1); the slot's seeds drew it",
    "attempt": "which of the slot's attempts it was, from 0",
    "accepted": "the success filter accepted it (false only in a '-rejected' dataset)",
    "seed": "the episode's own seed (randomization draw and simulation)",
    "policy": "the residual policy: 'reference' (zero residual) or a checkpoint id",
    "object_start_pose": "the object's settled pose before the grasp: position (m), quaternion (w, x, y, z)",
    "shape.a1": "superquadric semi-axis along the object's x, m",
    "shape.a2": "superquadric semi-axis along the object's y, m",
    "shape.a3": "superquadric semi-axis along the object's z, m",
    "shape.eps1": "superquadric exponent of the z profile ε1 (→0 boxy, 1 round, 2 pointed)",
    "shape.eps2": "superquadric exponent of the xy cross-section ε2",
    "skill.elevation_deg": "approach direction's angle above the table plane, degrees (90 = straight down)",
    "skill.azimuth_deg": "approach direction's heading around the vertical, degrees",
    "skill.standoff_m": "distance of the pre-grasp pose from the grasp pose along the approach, m",
    "randomization.object_x_m": "object position offset from the table centre along x, m",
    "randomization.object_y_m": "object position offset from the table centre along y, m",
    "randomization.object_yaw_deg": "object yaw about the vertical, degrees",
    "randomization.standing": "the object stands on its a3 axis (else it lies on its side)",
    "randomization.object_rgba": "object colour, RGBA in [0, 1]",
    "randomization.object_material": "the object's material, an index into dexfactory.sim.scene.OBJECT_MATERIALS",
    "randomization.table_rgba": "table colour, RGBA in [0, 1]",
    "randomization.light_intensity_scale": "diffuse light intensity relative to nominal",
    "randomization.light_offset_m": "position offset of the main light from nominal (x, y, z), m",
    "randomization.camera_offset_m": "position offset of every camera from nominal (x, y, z), m",
    "randomization.camera_rotation_deg": "rotation of every camera about its x, y, z axes from nominal, degrees",
    "randomization.object_density_kg_m3": "the object's density, kg/m³ (its mass and inertia follow)",
    "verdict.success": "lifted, held and kept through the shake",
    "verdict.lift_height_m": "lowest object height above its resting height over the hold window, m",
    "verdict.slip_m": "largest object displacement in the palm frame from the lift's start to the hold's end, m",
    "verdict.shake_slip_m": "largest object displacement in the palm frame during the shake after the hold, m",
    "verdict.shake_penetration_m": "deepest the hand was inside the object during the shake, m",
    "verdict.held_s": "how long at the end of the episode the object stayed lifted, s",
    "verdict.reason": "'ok', or what failed",
}
