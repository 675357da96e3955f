"""What a sim worker process keeps between tasks: its settings, store and Redis connection, compiled
simulations, renderers and loaded policies (the worker runs tasks in-process, so these caches live)."""

from __future__ import annotations

from functools import lru_cache
from typing import TYPE_CHECKING

from dexfactory.jobs.lifecycle import Jobs
from dexfactory.jobs.queue import JobQueue
from dexfactory.lru import LRUCache
from dexfactory.rl.checkpoints import fetch_checkpoint, load_policy
from dexfactory.rl.policy_record import REFERENCE, default_policy_for
from dexfactory.settings import Settings, get_settings
from dexfactory.storage.base import ObjectStore
from redis import Redis

from services.tasks import TASKS

if TYPE_CHECKING:
    from dexfactory.config import RenderConfig, SimConfig
    from dexfactory.sim.render import FrameRenderer
    from dexfactory.sim.simulation import GraspSimulation
    from dexfactory.skill.grasp_skill import ResidualPolicy

#: Entries per cache: a worker usually serves one configuration at a time; two covers alternating jobs.
CACHE_SIZE = 2


def _close_renderer(renderer: FrameRenderer) -> None:
    renderer.close()


class WorkerContext:
    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.store: ObjectStore = settings.open_store()
        self.redis = Redis.from_url(settings.redis_url)
        self.jobs = Jobs(self.redis, self.store, JobQueue(self.redis, settings, TASKS), settings)
        self._sims = LRUCache[str, "GraspSimulation"](CACHE_SIZE)
        self._renderers = LRUCache[tuple[int, int, bool, int], "FrameRenderer"](CACHE_SIZE, on_evict=_close_renderer)
        self._policies = LRUCache[str, "ResidualPolicy"](CACHE_SIZE)

    def simulation(self, config: SimConfig) -> GraspSimulation:
        """A simulation for this config, reused across shards (compiled scenes are cached inside it)."""
        from dexfactory.sim.simulation import GraspSimulation

        key = config.model_dump_json()
        return self._sims.get(key) or self._sims.put(key, GraspSimulation(config))

    def renderer(self, render: RenderConfig) -> FrameRenderer | None:
        if not render.enabled:
            return None
        from dexfactory.sim.render import renderer_for

        key = (render.width, render.height, render.shadows, render.multisamples)
        cached = self._renderers.get(key)
        if cached is None:
            made = renderer_for(render)
            assert made is not None  # rendering is enabled
            cached = self._renderers.put(key, made)
        return cached

    def policy(self, policy_id: str) -> ResidualPolicy | None:
        """The job's residual policy; checkpoints are downloaded once per content hash (``fetch_checkpoint``)
        and loaded once per worker."""
        if policy_id == REFERENCE:
            return None
        path, record = fetch_checkpoint(self.store, policy_id)
        digest = record.checkpoint.sha256 if record.checkpoint is not None else str(path)
        cached = self._policies.get(digest)
        if cached is not None:
            return cached
        loaded = load_policy(self.store, policy_id)
        assert loaded is not None
        return self._policies.put(digest, loaded)

    def warm_up(self) -> None:
        """Before the first task: load what a default job needs (torch, the default policy, its compiled
        scene and a renderer), so the first shard costs what every later one does."""
        import torch
        from dexfactory.datasets.spec import GenerationSpec

        # Workers scale out as processes, one per core: intra-op threads would only oversubscribe the cores
        # (a batch-of-one MLP gains nothing from them, and idle OpenMP threads spin).
        torch.set_num_threads(1)
        spec = GenerationSpec()
        self.policy(default_policy_for(spec.scene.hand, spec.timing))
        self.simulation(spec.sim_config)
        self.renderer(spec.render)


@lru_cache(maxsize=1)
def worker_context() -> WorkerContext:
    return WorkerContext(get_settings())
