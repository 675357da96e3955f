"""The services' tasks: which function of which worker service runs each task the library's queue names
(``dexfactory.jobs.queue``). RQ imports a task by this path on the worker that takes it; the API reads only
these strings, so it never imports a worker, the simulator or torch."""

from __future__ import annotations

from dexfactory.jobs.queue import BC_TASK, EVALUATION_TASK, FINALIZE_TASK, OBJECT_TASK, SHARD_TASK, TRAIN_TASK

TASKS: dict[str, str] = {
    SHARD_TASK: "services.sim_worker.tasks.run_shard_task",
    FINALIZE_TASK: "services.sim_worker.tasks.finalize_task",
    TRAIN_TASK: "services.rl_trainer.worker.train_policy",
    BC_TASK: "services.bc_trainer.worker.train_bc_run",
    EVALUATION_TASK: "services.bc_trainer.evaluation_task.run_evaluation",
    OBJECT_TASK: "services.sim_worker.tasks.import_object_task",
}
