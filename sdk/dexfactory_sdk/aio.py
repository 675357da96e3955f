"""The asynchronous client (``httpx.AsyncClient``): the same methods as ``Client`` (``dexfactory_sdk.client``
declares them once for both), as coroutines, answering the ``Async`` handles of ``dexfactory_sdk.resources``."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any, TypeVar, Unpack

import httpx

from dexfactory_sdk import models
from dexfactory_sdk._base import Call, Sleep, Steps, Timeout
from dexfactory_sdk.client import Core, ObjectProperties
from dexfactory_sdk.download import Downloader, DownloadReport
from dexfactory_sdk.resources import AsyncObject

T = TypeVar("T")


class AsyncClient(Core[httpx.AsyncClient]):
    __doc__ = "The asynchronous client.\n\n" + (Core.__doc__ or "")
    aio = True
    _sleep = staticmethod(asyncio.sleep)

    async def __aenter__(self) -> AsyncClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def close(self) -> None:
        if self._owns_http:
            await self._http.aclose()
        if self._download_http is not None and self._owns_download_http:
            self._download_http.close()  # a sync pool: downloads run in threads

    async def _run(self, steps: Steps[T]) -> T:
        try:
            step = next(steps)
            while True:
                step = steps.send(await self._perform(step))
        except StopIteration as done:
            return done.value  # type: ignore[no-any-return]

    async def _perform(self, step: Call | Sleep) -> Any:
        if isinstance(step, Sleep):
            return await self._sleep(step.seconds)
        try:
            return await self._http.request(**step.request(self._auth))
        except httpx.TransportError as exc:
            return exc

    async def import_dataset(self, source: str, dataset_id: str, *, timeout: Timeout = None) -> models.DatasetManifest:
        """Import a LeRobot v3.0 dataset from ``source`` (see ``POST /datasets/import``)."""
        return await self._run(self._import(source, dataset_id, timeout))

    async def upload_object(
        self, path: str | Path, *, timeout: Timeout = None, **properties: Unpack[ObjectProperties]
    ) -> AsyncObject:
        """Upload a mesh or point cloud file to the object library (``POST /objects``)."""
        return await self._run(self._upload(path, dict(properties), timeout))

    async def import_object(
        self, source: str, *, timeout: Timeout = None, **properties: Unpack[ObjectProperties]
    ) -> AsyncObject:
        """Add an object from a file in a store (see ``Client.import_object``)."""
        return await self._run(self._import_object(source, dict(properties), timeout))

    async def object_pictures(self, object_id: str, *, timeout: Timeout = None) -> bytes:
        """The PNG of an imported object: its mesh, collision parts and fitted superquadric side by side."""
        return await self._run(self._pictures(object_id, timeout))

    async def delete_object(self, object_id: str, *, timeout: Timeout = None) -> None:
        """Delete an object from the library (its content stays for the datasets that name it)."""
        await self._run(self._delete_object(object_id, timeout))

    async def fit_object_distribution(
        self,
        objects: list[str] | dict[str, float],
        *,
        axis_spread: float = 0.1,
        eps_spread: float = 0.1,
        timeout: Timeout = None,
    ) -> models.ObjectDistributionFit:
        """p(φ) around the fitted superquadrics of library objects (see ``Client.fit_object_distribution``)."""
        return await self._run(self._fit_objects(objects, axis_spread, eps_spread, timeout))

    async def download_dataset(
        self, dataset_id: str, target: str | Path, *, workers: int = 8, progress: bool = False
    ) -> Path:
        """Download every file into ``target`` (see ``Client.download_dataset``) and return it."""
        return (await self.download_dataset_report(dataset_id, target, workers=workers, progress=progress)).root

    async def download_dataset_report(
        self, dataset_id: str, target: str | Path, *, workers: int = 8, progress: bool = False
    ) -> DownloadReport:
        """``download_dataset``, answering what it did (files downloaded, resumed, kept; URL refreshes)."""
        # The files go through a thread pool sharing one sync connection pool; a fresh listing (expired URLs)
        # is asked of this client on its own event loop.
        loop = asyncio.get_running_loop()
        listings = [await self.dataset_files(dataset_id)]

        def list_files() -> models.DatasetFiles:
            if listings:
                return listings.pop()
            return asyncio.run_coroutine_threadsafe(self.dataset_files(dataset_id), loop).result()

        def run() -> DownloadReport:
            files = self._files_http(workers)
            return Downloader(
                files, list_files, Path(target), workers=workers, retry=self.retry, progress=progress
            ).run()

        return await asyncio.to_thread(run)


__all__ = ["AsyncClient"]
