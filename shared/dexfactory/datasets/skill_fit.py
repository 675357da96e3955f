"""Fit p(z) from demonstrations: the approach direction of each episode, read off its wrist trajectory.

Our skill parameters z set the pre-grasp pose x0 = xg + standoff · u(z), and the wrist then travels from x0
toward the grasp pose xg, so the approach direction u (object → hand, ``SkillParams.approach_from``) is the
unit vector of the wrist's displacement from the episode's first frame to the end of its approach phase,
reversed. The approach ends at the first frame with a fingertip contact (``observation.contacts``), or, where
a dataset records no contacts or an episode none, at the wrist's lowest point. Elevation above the table
plane (world z up) and azimuth around the vertical follow from u. Only ``observation.state``'s wrist position
is read — never our own episode metadata — so demonstrations recorded elsewhere (teleoperation) fit too.

Each field is then fitted with a normal distribution, or a uniform one where the estimates are clearly flat
(its likelihood beats the normal's by ``FLAT_MARGIN_NATS``), clipped to ``SkillParams.BOUNDS``. The
stand-off distance is not identifiable from where contact starts, so it keeps ``SkillDistribution``'s default.

Reads JSON and Parquet only (no simulator, no video codec): the API can fit a stored dataset in-process.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from numpy.typing import NDArray

from dexfactory.datasets import layout
from dexfactory.distributions import Distribution, Normal, SkillDistribution, Uniform
from dexfactory.skill.params import SkillParams
from dexfactory.storage.base import ObjectNotFoundError, ObjectStore

STATE = "observation.state"
CONTACTS = "observation.contacts"
EPISODE_INDEX = "episode_index"
#: ``observation.state``'s wrist position entries (world frame, m), as ``dexfactory.sim.observation`` names them.
WRIST_NAMES = ("wrist_x", "wrist_y", "wrist_z")
#: An episode whose wrist moves less than this before contact says nothing about its approach (m).
MIN_APPROACH_M = 0.01
#: Above this elevation the approach is (nearly) vertical and its azimuth is noise: it is left out of the
#: azimuth fit.
AZIMUTH_MAX_ELEVATION_DEG = 87.0
#: A uniform fit must explain the estimates better than a normal one by this much log-likelihood.
FLAT_MARGIN_NATS = 2.0
#: Azimuth estimates more spread than this (mean resultant length) are fitted as uniform over the circle.
MIN_AZIMUTH_CONCENTRATION = 0.3
#: Smallest standard deviation a fitted normal gets (degrees): identical estimates still give a valid spec.
MIN_STD_DEG = 0.5


class SkillFitError(ValueError):
    """The dataset has no usable wrist trajectories; the message says what is missing."""


@dataclass(frozen=True)
class ApproachEstimate:
    """One episode's approach direction, as its wrist trajectory shows it (degrees; approach length in m)."""

    episode_index: int
    elevation_deg: float
    azimuth_deg: float
    approach_m: float
    approach_frames: int


@dataclass(frozen=True)
class Spread:
    """Summary of one field's per-episode estimates (degrees)."""

    count: int
    mean: float
    std: float
    min: float
    max: float

    def to_json(self) -> dict[str, float | int]:
        return {"count": self.count, "mean": self.mean, "std": self.std, "min": self.min, "max": self.max}


@dataclass(frozen=True)
class SkillFit:
    """A fitted p(z) (``skill_distribution``, ready for a job spec) and the estimates it came from."""

    skill_distribution: SkillDistribution
    episodes: int
    skipped: int
    elevation_deg: Spread
    azimuth_deg: Spread | None
    estimates: tuple[ApproachEstimate, ...]

    def to_json(self, *, per_episode: bool = False) -> dict[str, Any]:
        out: dict[str, Any] = {
            "skill_distribution": self.skill_distribution.model_dump(mode="json"),
            "episodes": self.episodes,
            "skipped": self.skipped,
            "elevation_deg": self.elevation_deg.to_json(),
            "azimuth_deg": None if self.azimuth_deg is None else self.azimuth_deg.to_json(),
        }
        if per_episode:
            out["estimates"] = [e.__dict__ for e in self.estimates]
        return out


def approach_direction(
    wrist: NDArray[np.floating], contacts: NDArray[np.floating] | None
) -> tuple[int, NDArray[np.float64]]:
    """(last frame of the approach, wrist displacement from there back to the first frame) of one episode."""
    end = -1
    if contacts is not None and len(contacts):
        touching = np.flatnonzero(contacts.max(axis=1) >= 0.5)
        end = int(touching[0]) if len(touching) else -1
    if end <= 0:
        end = int(np.argmin(wrist[:, 2]))
    return end, np.asarray(wrist[0] - wrist[end], dtype=np.float64)


def episode_estimates(
    wrist: NDArray[np.floating], contacts: NDArray[np.floating] | None, episode_index: NDArray[np.integer]
) -> tuple[list[ApproachEstimate], int]:
    """Per-episode approach estimates from frame arrays, and how many episodes were too short to use."""
    order = np.argsort(episode_index, kind="stable")
    episodes, starts = np.unique(episode_index[order], return_index=True)
    bounds = [*starts[1:], len(order)]
    out: list[ApproachEstimate] = []
    skipped = 0
    for e, lo, hi in zip(episodes, starts, bounds, strict=True):
        rows = order[lo:hi]
        end, d = approach_direction(wrist[rows], None if contacts is None else contacts[rows])
        length = float(np.linalg.norm(d))
        if length < MIN_APPROACH_M:
            skipped += 1
            continue
        u = d / length
        out.append(
            ApproachEstimate(
                episode_index=int(e),
                elevation_deg=math.degrees(math.asin(float(np.clip(u[2], -1.0, 1.0)))),
                azimuth_deg=math.degrees(math.atan2(float(u[1]), float(u[0]))),
                approach_m=length,
                approach_frames=end + 1,
            )
        )
    return out, skipped


def _spread(x: NDArray[np.float64]) -> Spread:
    std = float(np.std(x, ddof=1)) if len(x) > 1 else 0.0
    return Spread(len(x), float(np.mean(x)), std, float(np.min(x)), float(np.max(x)))


def fit_field(x: NDArray[np.float64], low: float, high: float) -> Distribution:
    """Normal (or uniform, where clearly flat) fit of estimates, its support inside [low, high]."""
    mean = float(np.mean(x))
    std = max(float(np.std(x, ddof=1)) if len(x) > 1 else 0.0, MIN_STD_DEG)
    n = len(x)
    if n >= 4:
        width = float(np.ptp(x)) * (n + 1) / (n - 1)  # the unbiased range of a uniform sample
        normal_ll = -0.5 * n * math.log(2 * math.pi * math.e * std**2)
        if width > 0 and -n * math.log(width) > normal_ll + FLAT_MARGIN_NATS:
            pad = float(np.ptp(x)) / (n - 1)
            return Uniform(low=_r(max(low, float(np.min(x)) - pad)), high=_r(min(high, float(np.max(x)) + pad)))
    mean = min(max(mean, low), high)
    return Normal(mean=_r(mean), std=_r(std), clip_low=_r(low), clip_high=_r(high))


def _r(value: float) -> float:
    """Rounded to 0.01°: a spec a person reads, with no precision the estimates do not have."""
    return round(value, 2)


def fit_estimates(estimates: list[ApproachEstimate], skipped: int = 0) -> SkillFit:
    """p(z) from per-episode approach estimates (elevation and azimuth; stand-off stays the default)."""
    if not estimates:
        raise SkillFitError("no episode has a usable approach: the wrist moves less than 1 cm before contact")
    el_low, el_high = SkillParams.BOUNDS["elevation_deg"]
    elevation = np.array([e.elevation_deg for e in estimates])
    el_dist = fit_field(np.clip(elevation, el_low, el_high), el_low, el_high)
    az = np.radians([e.azimuth_deg for e in estimates if e.elevation_deg < AZIMUTH_MAX_ELEVATION_DEG])
    az_dist: Distribution = Uniform(low=-180.0, high=180.0)
    az_spread = None
    if len(az) >= 2:
        resultant = complex(np.mean(np.cos(az)), np.mean(np.sin(az)))
        centre = math.degrees(math.atan2(resultant.imag, resultant.real))
        # Unwrapped around the circular mean, so 179° and -179° are 2° apart.
        unwrapped = centre + (np.degrees(az) - centre + 180.0) % 360.0 - 180.0
        az_spread = _spread(unwrapped)
        if abs(resultant) >= MIN_AZIMUTH_CONCENTRATION:
            az_low, az_high = SkillParams.BOUNDS["azimuth_deg"]
            az_dist = fit_field(unwrapped, max(az_low, centre - 180.0), min(az_high, centre + 180.0))
    return SkillFit(
        skill_distribution=SkillDistribution(elevation_deg=el_dist, azimuth_deg=az_dist),
        episodes=len(estimates),
        skipped=skipped,
        elevation_deg=_spread(elevation),
        azimuth_deg=az_spread,
        estimates=tuple(estimates),
    )


def _vectors(table: pa.Table, key: str) -> NDArray[np.float64]:
    """A column as an (N, D) array: a vector column's entries, or a scalar column as D = 1."""
    column = table.column(key).combine_chunks()
    if pa.types.is_list(column.type) or pa.types.is_fixed_size_list(column.type) or pa.types.is_large_list(column.type):
        return np.asarray(column.flatten(), dtype=np.float64).reshape(len(column), -1)
    return np.asarray(column, dtype=np.float64).reshape(len(column), 1)


def fit_skill_distribution(store: ObjectStore, prefix: str = "") -> SkillFit:
    """Fit p(z) to the dataset at ``prefix`` of ``store`` (LeRobot v3.0 layout: ``meta/info.json`` and the
    Parquet data files, those its ``manifest.json`` lists when it has one)."""
    try:
        info = json.loads(store.get_bytes(prefix + layout.INFO_PATH))
    except ObjectNotFoundError:
        raise SkillFitError(f"no {layout.INFO_PATH}: not a LeRobot v3.0 dataset") from None
    features = info.get("features", {})
    if STATE not in features:
        raise SkillFitError(f"{layout.INFO_PATH} declares no {STATE!r}: there are no wrist positions to fit")
    names = features[STATE].get("names")
    if isinstance(names, dict):  # LeRobot also writes {"axes": [...]} / {"motors": [...]}
        names = next(iter(names.values()), None)
    if names is None:
        wrist_at = [0, 1, 2]  # our layout: the wrist position first
    elif all(n in names for n in WRIST_NAMES):
        wrist_at = [list(names).index(n) for n in WRIST_NAMES]
    else:
        raise SkillFitError(f"{STATE!r} names no wrist position: expected entries named {list(WRIST_NAMES)}")
    try:
        manifest = json.loads(store.get_bytes(prefix + layout.MANIFEST_PATH))
        keys = [prefix + k for k in sorted(manifest["files"])]
    except ObjectNotFoundError:
        keys = list(store.list(prefix + "data/"))
    data_keys = [k for k in keys if k.startswith(prefix + "data/") and k.endswith(".parquet")]
    if not data_keys:
        raise SkillFitError("no data/*.parquet files: the dataset has no frames")
    columns = [STATE, EPISODE_INDEX] + ([CONTACTS] if CONTACTS in features else [])
    tables = [pq.read_table(pa.BufferReader(store.get_bytes(k)), columns=columns) for k in data_keys]
    table = pa.concat_tables(tables)
    wrist = _vectors(table, STATE)[:, wrist_at]
    contacts = _vectors(table, CONTACTS) if CONTACTS in features else None
    episode_index = _vectors(table, EPISODE_INDEX)[:, 0].astype(np.int64)
    estimates, skipped = episode_estimates(wrist, contacts, episode_index)
    return fit_estimates(estimates, skipped)
