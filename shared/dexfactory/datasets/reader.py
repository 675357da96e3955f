"""Read datasets: ``open(uri)`` for a local dataset folder or ``s3://bucket/prefix/datasets/<id>``.

S3 datasets are fetched once into a local cache (``DEXFACTORY_CACHE``, default ``~/.cache/dexfactory``),
every file checked against the manifest's SHA-256, so later opens read local files.
"""

from __future__ import annotations

import hashlib
import json
import os
from functools import cached_property
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from dexfactory.datasets import layout, video
from dexfactory.datasets.arrow import feature_values
from dexfactory.datasets.features import EpisodeSchema
from dexfactory.datasets.manifest import manifest_files
from dexfactory.storage.base import ObjectStore, check_key, sha256_file


class DatasetError(ValueError):
    """Not a dexfactory dataset, or a damaged one; the message says what is wrong."""


def cache_root() -> Path:
    return Path(os.environ.get("DEXFACTORY_CACHE", Path.home() / ".cache" / "dexfactory"))


def confined(root: Path, key: str) -> Path:
    """``root / key`` for a key a manifest (or a URI) names, refused unless it stays inside ``root``: an
    object key (``/``-separated names, no ``.`` or ``..``, nothing absolute), and no symlink out once
    resolved. As the SDK's download confines server paths to its target folder."""
    try:
        check_key(key)
    except ValueError:
        raise DatasetError(f"refusing the path {key!r}: not a relative path inside the dataset") from None
    path = root / key
    if not path.resolve().is_relative_to(root.resolve()):
        raise DatasetError(f"refusing the path {key!r}: it leads outside {root}")
    return path


def fetch_verified(store: ObjectStore, key_prefix: str, manifest: bytes, local: Path) -> Path:
    """The dataset under ``key_prefix`` of ``store`` copied into the folder ``local`` (once: a folder holding
    the manifest is complete, as it is written last), every file checked against ``manifest``'s SHA-256."""
    if (local / layout.MANIFEST_PATH).exists():
        return local
    where = f"{key_prefix}{layout.MANIFEST_PATH}"
    try:
        parsed = json.loads(manifest)
    except ValueError:
        raise DatasetError(f"{where} is not JSON: the dataset's manifest is damaged") from None
    files = _manifest_files(parsed, where)
    for key, meta in files.items():
        target = confined(local, key)
        if target.exists() and sha256_file(target) == meta["sha256"]:
            continue
        store.get_file(key_prefix + key, target)
        if sha256_file(target) != meta["sha256"]:
            raise DatasetError(
                f"{key_prefix}{key} does not match its manifest hash: an append is in progress or was interrupted, "
                "or the object is corrupt; open it again once the job has finished"
            )
    (local / layout.MANIFEST_PATH).write_bytes(manifest)
    return local


def _manifest_files(manifest: Any, where: object) -> dict[str, dict[str, Any]]:
    """A manifest's ``files`` (key → {"sha256", "size"}), refused unless it is one."""
    files = manifest_files(manifest)
    if files is None:
        raise DatasetError(f"{where}: not a dexfactory manifest (no SHA-256 per file): re-download the dataset")
    return files


def _fetch_s3(uri: str) -> Path:
    from dexfactory.storage.s3 import S3Store
    from dexfactory.storage.uri import s3_settings_from_env

    parsed = urlparse(uri)
    path = parsed.path.strip("/")
    store_prefix, _, dataset_rel = path.rpartition("datasets/")
    if not dataset_rel:
        raise DatasetError(f"{uri!r}: expected s3://bucket/[prefix/]datasets/<dataset_id>")
    store = S3Store(s3_settings_from_env(parsed.netloc, store_prefix.strip("/")), create_bucket=False)
    key_prefix = f"datasets/{dataset_rel.strip('/')}/"
    manifest = store.get_bytes(key_prefix + layout.MANIFEST_PATH)
    digest = hashlib.sha256(manifest).hexdigest()[:16]
    where = "/".join(p for p in (parsed.netloc, store_prefix.strip("/"), dataset_rel.strip("/"), digest) if p)
    try:
        return fetch_verified(store, key_prefix, manifest, confined(cache_root(), where))
    except DatasetError as exc:
        raise DatasetError(f"{uri}: {exc}") from None


class GraspDataset:
    """A finalized dataset on local disk: metadata, episodes, frames, and PyTorch access."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        manifest = self.root / layout.MANIFEST_PATH
        if not manifest.is_file():
            raise DatasetError(
                f"{self.root} has no {layout.MANIFEST_PATH}: not a finalized dexfactory dataset "
                "(a job that is still running has no manifest yet)"
            )
        try:
            self.manifest: dict[str, Any] = json.loads(manifest.read_text())
        except ValueError:
            raise DatasetError(f"{manifest} is not JSON: the download was cut short; fetch the dataset again") from None
        files = _manifest_files(self.manifest, manifest)
        # The manifest is the truth: metadata rewritten by an unfinished append must not be read as the dataset.
        info_path = self.root / layout.INFO_PATH
        if layout.INFO_PATH not in files or not info_path.is_file():
            raise DatasetError(f"{self.root}: no {layout.INFO_PATH}: not a complete dataset; fetch it again")
        if sha256_file(info_path) != files[layout.INFO_PATH]["sha256"]:
            raise DatasetError(
                f"{self.root}: {layout.INFO_PATH} does not match the manifest: an append to this dataset is in "
                "progress or was interrupted; let it finish (or re-run that job) and open it again"
            )
        self.info: dict[str, Any] = json.loads(info_path.read_text())
        self.fps = int(self.info["fps"])
        self.cameras: list[str] = list(self.manifest["cameras"])
        try:
            self.schema = EpisodeSchema.from_info(self.info["features"])
        except (KeyError, ValueError) as exc:
            raise DatasetError(
                f"{self.root}: {layout.INFO_PATH} declares features this reader does not know: {exc}"
            ) from exc

    def __repr__(self) -> str:
        return (
            f"GraspDataset({self.manifest['dataset_id']!r}, {self.info['total_episodes']} episodes, "
            f"{self.info['total_frames']} frames, {self.fps} Hz, cameras={self.cameras})"
        )

    @property
    def num_episodes(self) -> int:
        return int(self.info["total_episodes"])

    @cached_property
    def episodes(self) -> pd.DataFrame:
        """One row per episode: LeRobot's episode index and file locations joined with our metadata
        (skill parameters, shape, randomization, seed, success measurements, policy)."""
        lerobot = pd.concat([pd.read_parquet(p) for p in self._listed("meta/episodes/")])
        ours = pd.concat([pd.read_parquet(p) for p in self._listed("meta/dexfactory/")])
        return lerobot.merge(ours, on="episode_index", how="left").sort_values("episode_index").reset_index(drop=True)

    def _listed(self, prefix: str) -> list[Path]:
        """Files of the manifest under a prefix, in order (never a file an unfinished job left behind)."""
        return [self.root / key for key in sorted(self.manifest["files"]) if key.startswith(prefix)]

    def data_files(self) -> list[Path]:
        return [p for p in self._listed("data/") if p.suffix == ".parquet"]

    def table(self, columns: list[str] | None = None) -> pa.Table:
        """All frames as one pyarrow Table (vectors are fixed-size lists)."""
        tables = []
        for path in self.data_files():
            try:
                tables.append(pq.read_table(path, columns=columns))
            except (OSError, pa.ArrowException) as exc:
                raise DatasetError(f"{path}: not a readable data file ({exc}): fetch the dataset again") from None
        return pa.concat_tables(tables)

    def frames(self) -> pd.DataFrame:
        """All frames as a pandas DataFrame (vector columns hold numpy arrays)."""
        return self.table().to_pandas()

    def arrays(self, feature: str) -> np.ndarray:
        """One data-file feature for every frame as an (N, *shape) array, shape and dtype as ``schema`` declares."""
        return feature_values(self.table([feature]), self.schema[feature])

    @cached_property
    def _episode_rows(self) -> dict[int, int]:
        """Row in ``episodes`` of each episode index (an imported dataset's need not be 0..n-1)."""
        return {int(e): i for i, e in enumerate(self.episodes["episode_index"])}

    def video_path(self, camera: str, episode_index: int) -> tuple[Path, int, int]:
        """(mp4 file, first frame, end frame) of the video of the episode ``episode_index``."""
        if episode_index not in self._episode_rows:
            first = sorted(self._episode_rows)[:5]
            raise DatasetError(f"{self.root}: no episode {episode_index} (its episode indices begin {first})")
        row = self.episodes.iloc[self._episode_rows[episode_index]]
        key = layout.image_key(camera)
        path = self.root / layout.VIDEO_PATH.format(
            video_key=key,
            chunk_index=int(row[f"videos/{key}/chunk_index"]),
            file_index=int(row[f"videos/{key}/file_index"]),
        )
        start = round(float(row[f"videos/{key}/from_timestamp"]) * self.fps)
        return path, start, start + int(row["length"])

    def episode_frames(self, episode_index: int, camera: str | None = None) -> np.ndarray:
        """Decoded (T, H, W, 3) uint8 frames of the episode ``episode_index``."""
        camera = camera or self.cameras[0]
        path, start, stop = self.video_path(camera, episode_index)
        try:
            frames = video.decode(path, start, stop)
        except video.VideoError as exc:
            raise DatasetError(f"{exc}: fetch the dataset again (or re-run the job that made it)") from None
        if len(frames) != stop - start:
            raise DatasetError(
                f"{path}: episode {episode_index} has {len(frames)} frames of the {stop - start} its metadata "
                f"declares from frame {start}: the video is shorter than the episodes say"
            )
        declared = self.schema[layout.image_key(camera)].shape
        if frames.shape[1:] != declared:
            raise DatasetError(f"{path}: frames of {frames.shape[1:]}, {layout.INFO_PATH} declares {declared}")
        return frames

    def torch(self, cameras: list[str] | None = None, cache_episodes: int = 16) -> Any:
        """A PyTorch Dataset of frames (decoded), state, contacts and action; see ``BCFrameDataset``."""
        from dexfactory.datasets.torch_dataset import BCFrameDataset  # torch: a heavy import only this needs

        return BCFrameDataset(self, cameras or self.cameras, cache_episodes=cache_episodes)


def open(uri: str | Path) -> GraspDataset:
    """Open a dataset by local folder path (``data/datasets/demo``) or ``s3://bucket/prefix/datasets/<id>``."""
    text = str(uri)
    if text.startswith("s3://"):
        return GraspDataset(_fetch_s3(text))
    path = Path(text[7:] if text.startswith("file://") else text)
    if not path.exists():
        raise DatasetError(f"{path} does not exist")
    return GraspDataset(path)
