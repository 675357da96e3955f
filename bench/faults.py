"""Fault benchmark: the factory's jobs and trainings through crashes and outages, with nothing lost.

    python bench/faults.py [--kill-trials 10] [--trajectories 8] [--shard-size 2] [--size 64] [--seed 7]
                           [--only sim_kill,sigterm,s3,redis,api,rl,bc,down]

Starts the stack as ``make up`` does (``services.local_stack.FaultStack``: its own redis-server and moto S3
endpoint, the S3 endpoint behind a proxy that can be switched off, the API, two sim workers, an rl and a bc
worker, each a process group), runs one fault-free job (the reference), then the same job (same spec and
seed, another dataset id) under each fault:

- ``sim_kill``: a sim worker SIGKILLed mid-shard at a random moment (``--kill-trials`` times), then started
  again as a supervisor would; the recovery time is from the kill until the killed shard is back on the
  queue (its heartbeat lapsed and a sweep handed it back, at the queue's front), the rerun time until it runs
  again (once a worker is free);
- ``sigterm``: a sim worker SIGTERMed mid-shard: it must hand the shard back after its current rollout and
  exit (seconds, not the shard's length), the shard rerun elsewhere;
- ``s3``: the S3 endpoint unreachable for 10 s mid-shard (connections refused and reset);
- ``redis``: Redis killed and started again empty (restarted and flushed) mid-job;
- ``api``: the API SIGKILLed and started again mid-job: its progress and result as before;
- ``rl`` / ``bc``: the rl (PPO, with its environment subprocesses) and the bc worker SIGKILLed mid-training:
  the run must be marked failed within 60 s, not left running;
- ``down``: ``make down``'s stop while a training runs: no process of the stack (PPO's included) survives.

Each job must succeed with exactly the requested episodes, none twice (episode slots unique), and its
``data/`` parquet and ``videos/`` files byte-identical (SHA-256) to the reference. Prints a line per trial,
then one JSON line: the figures below, ``faults`` (every trial's details) and ``params``, and the other
sections' keys (``SECTIONS``): schemathesis against the API (``bench/fuzz.py``: cases, failures and the
requests refused by a written rule) and tenant isolation (``tests/services/test_isolation.py``, generated
from the route table: checks run and failed). ``--no-fuzz`` and ``--no-isolation`` leave them out.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import random
import signal
import statistics
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import pyarrow as pa
import pyarrow.parquet as pq
from dexfactory.datasets import open as open_dataset
from dexfactory.jobs.redis_keys import shards_key
from dexfactory_sdk import Client
from fuzz import fuzz_section  # bench/fuzz.py, beside this script
from redis import Redis
from rq import Worker
from rq.job import Job, JobStatus

from services.local_stack import REPO_ROOT, FaultStack, descendants

TERMINAL = {"succeeded", "failed", "cancelled"}
S3_OUTAGE_S = 10.0
RUN_FAIL_LIMIT_S = 60.0


def log(message: str) -> None:
    print(f"[faults {time.strftime('%H:%M:%S')}] {message}", file=sys.stderr, flush=True)


class Bench:
    def __init__(self, args: argparse.Namespace, stack: FaultStack, tmp: Path) -> None:
        self.args, self.stack, self.tmp = args, stack, tmp
        self.http = httpx.Client(base_url=stack.api_url, timeout=60, headers={"Authorization": f"Bearer {stack.key}"})
        self.redis = Redis.from_url(stack.settings.redis_url)
        self.reference: dict[str, str] = {}
        self.reference_meta: dict[str, str] = {}
        self.meta_differing: set[str] = set()
        self.reference_episodes: pa.Table | None = None
        self.episode_metadata_identical = 0  # our per-episode metadata, but for its job_id column
        self.trials: list[dict[str, Any]] = []
        self.jobs = 0
        self.rng = random.Random(args.seed)
        self.shard_s = 20.0  # estimated from the reference run

    # -- a job and its dataset --------------------------------------------------------------------------
    def body(self, dataset_id: str) -> dict[str, Any]:
        a = self.args
        return {
            "num_trajectories": a.trajectories,
            "shard_size": a.shard_size,
            "seed": a.seed,
            "render": {"width": a.size, "height": a.size},
            "dataset": {"id": dataset_id},
        }

    def submit(self, dataset_id: str) -> str:
        for _ in range(60):
            try:
                response = self.http.post("/jobs", json=self.body(dataset_id))
            except httpx.HTTPError:
                time.sleep(1)
                continue
            if response.status_code == 202:
                self.jobs += 1
                job_id: str = response.json()["job_id"]
                return job_id
            time.sleep(1)
        raise RuntimeError(f"POST /jobs for {dataset_id} kept failing: {response.status_code} {response.text}")

    def job(self, job_id: str) -> dict[str, Any]:
        for _ in range(120):
            try:
                response = self.http.get(f"/jobs/{job_id}")
                if response.status_code == 200:
                    job: dict[str, Any] = response.json()
                    return job
            except httpx.HTTPError:
                pass
            time.sleep(0.5)  # the API restarting, or the store unreachable
        raise RuntimeError(f"GET /jobs/{job_id} kept failing")

    def wait_done(self, job_id: str, timeout_s: float = 900) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            job = self.job(job_id)
            if job["state"] in TERMINAL:
                return job
            time.sleep(0.5)
        raise TimeoutError(f"job {job_id} not done after {timeout_s} s: {job['progress']}")

    def shard_states(self, job_id: str) -> dict[int, dict[str, Any]]:
        try:
            raw = self.redis.hgetall(shards_key(job_id))
        except Exception:
            return {}
        return {int(k): json.loads(v) for k, v in raw.items()}

    def busy_worker(self, job_id: str, timeout_s: float = 300) -> tuple[str, int]:
        """A sim worker of the stack running one of the job's shards: (service name, shard index)."""
        names = {self.stack.pid_of(n): n for n in self.stack.procs if n.startswith("sim-worker")}
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            busy = []
            for worker in Worker.all(connection=self.redis):
                current, pid = worker.get_current_job_id(), worker.pid or 0
                ours = current and current.startswith(f"{job_id}-shard-") and pid in names
                if ours and self.stack.procs[names[pid]].poll() is None:
                    busy.append((names[pid], int(str(current).rsplit("-", 1)[1])))
            if busy:
                return self.rng.choice(sorted(busy))
            if self.job(job_id)["state"] in TERMINAL:
                break
            time.sleep(0.1)
        raise TimeoutError(f"no worker ran a shard of {job_id}")

    def check(self, name: str, job_id: str, dataset_id: str, started: float, **details: Any) -> dict[str, Any]:
        """Wait for the job; compare its dataset with the reference; record the trial."""
        job = self.wait_done(job_id)
        asked = self.args.trajectories
        trial: dict[str, Any] = {"fault": name, "job_id": job_id, "state": job["state"], **details}
        if job["state"] == "succeeded":
            files, episodes, slots = self.dataset(dataset_id)
            trial["episodes"] = episodes
            trial["lost"] = max(0, asked - slots)
            trial["duplicated"] = episodes - slots
            if self.reference:
                trial["identical"] = files == self.reference
                if not trial["identical"]:
                    trial["differing_files"] = sorted(
                        k for k in files.keys() | self.reference.keys() if files.get(k) != self.reference.get(k)
                    )
        else:
            trial.update(episodes=0, lost=asked, duplicated=0, identical=False, errors=job["errors"])
        trial["job_s"] = round(time.monotonic() - started, 1)
        self.trials.append(trial)
        log(json.dumps(trial))
        return trial

    def dataset(self, dataset_id: str) -> tuple[dict[str, str], int, int]:
        """SHA-256 of the dataset's data/ and videos/ files, its episodes, and its distinct episode slots.
        (The other files are compared too, for the record: ``meta_differing``.)"""
        sdk = Client(self.stack.api_url, self.stack.key)
        folder = sdk.download_dataset(dataset_id, self.tmp / dataset_id)
        every = {
            p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*"))
            if p.is_file()
        }
        files = {k: v for k, v in every.items() if k.startswith(("data/", "videos/"))}
        ours = pq.read_table(folder / "meta" / "dexfactory" / "episodes-000.parquet")
        ours = ours.drop_columns([c for c in ("job_id",) if c in ours.column_names])
        if self.reference_episodes is None:
            self.reference_episodes = ours
        else:
            self.episode_metadata_identical += int(ours.equals(self.reference_episodes))
        meta = {k: v for k, v in every.items() if k not in files}
        if not self.reference_meta:
            self.reference_meta = meta
        else:
            self.meta_differing |= {k for k in meta.keys() | self.reference_meta.keys()
                                    if meta.get(k) != self.reference_meta.get(k)}  # fmt: skip
        episodes = open_dataset(folder).episodes
        return files, len(episodes), int(episodes["slot"].nunique())

    # -- the faults ---------------------------------------------------------------------------------------
    def run_reference(self) -> None:
        started = time.monotonic()
        job_id = self.submit("reference")
        job = self.wait_done(job_id)
        assert job["state"] == "succeeded", job["errors"]
        self.reference, episodes, slots = self.dataset("reference")
        took = time.monotonic() - started
        # A warm shard's length (the reference's first shards also warmed the workers up): a second job.
        warm_id = self.submit("warm")
        self.wait_done(warm_id)
        states = [s for s in self.shard_states(warm_id).values() if s["status"] == "done"]
        self.shard_s = statistics.median(s["updated_at"] - s["started_at"] for s in states)
        log(f"reference: {episodes} episodes ({slots} slots), {len(self.reference)} data/video files, {took:.0f} s; "
            f"a warm shard takes {self.shard_s:.1f} s")  # fmt: skip

    def sim_kill(self, trial: int, attempt: int = 0) -> None:
        dataset_id = f"kill-{trial}" + (f"-{attempt}" if attempt else "")
        started = time.monotonic()
        job_id = self.submit(dataset_id)
        self.busy_worker(job_id)
        time.sleep(self.rng.uniform(0.05, 0.95) * self.shard_s)  # a random moment of the shard
        try:
            name, shard = self.busy_worker(job_id, timeout_s=0.5)  # whoever runs a shard now
        except TimeoutError:
            self.wait_done(job_id)
            log(f"kill {trial}: no shard was running any more; the trial again with another job")
            return self.sim_kill(trial, attempt + 1)
        tries = self.shard_states(job_id).get(shard, {}).get("tries", 0)
        task_id = f"{job_id}-shard-{shard:05d}"
        first_start = Job.fetch(task_id, connection=self.redis).started_at
        self.stack.kill(name)
        killed = time.monotonic()
        self.stack.start(name)  # as a supervisor (compose's restart policy) would
        requeued = rerun = None
        while time.monotonic() - killed < 300:
            # Handed back to the queue (or failed). Retried at the front, it may be running again before the
            # next look: a new start counts too.
            task = Job.fetch(task_id, connection=self.redis)
            moved = task.get_status(refresh=False) != JobStatus.STARTED or task.started_at != first_start
            if requeued is None and moved:
                requeued = time.monotonic() - killed
            state = self.shard_states(job_id).get(shard, {})
            if state.get("tries", 0) > tries or state.get("status") == "done":
                rerun = time.monotonic() - killed
                break
            time.sleep(0.1)
        self.check("sim_worker_sigkill", job_id, dataset_id, started, shard=shard,
                   recovery_s=None if requeued is None else round(requeued, 2),
                   rerun_s=None if rerun is None else round(rerun, 2))  # fmt: skip

    def sigterm(self) -> None:
        dataset_id = "sigterm"
        started = time.monotonic()
        job_id = self.submit(dataset_id)
        name, shard = self.busy_worker(job_id)
        time.sleep(0.3 * self.shard_s)
        name, shard = self.busy_worker(job_id)
        tries = self.shard_states(job_id).get(shard, {}).get("tries", 0)
        exit_s = self.stack.kill(name, signal.SIGTERM, wait_s=120)
        code = self.stack.procs[name].returncode
        self.stack.start(name)
        t0 = time.monotonic()
        rerun = None
        while time.monotonic() - t0 < 300:
            if self.shard_states(job_id).get(shard, {}).get("tries", 0) > tries:
                rerun = time.monotonic() - t0
                break
            time.sleep(0.1)
        self.check("sim_worker_sigterm", job_id, dataset_id, started, shard=shard, exit_s=round(exit_s, 2),
                   exit_code=code, rerun_after_restart_s=None if rerun is None else round(rerun, 2))  # fmt: skip

    def s3_outage(self) -> None:
        dataset_id = "s3-outage"
        started = time.monotonic()
        job_id = self.submit(dataset_id)
        self.busy_worker(job_id)
        time.sleep(0.3 * self.shard_s)
        self.stack.proxy.down()
        time.sleep(S3_OUTAGE_S)
        self.stack.proxy.up()
        self.check("s3_outage_10s", job_id, dataset_id, started, outage_s=S3_OUTAGE_S)

    def redis_restart(self) -> None:
        dataset_id = "redis-restart"
        started = time.monotonic()
        job_id = self.submit(dataset_id)
        deadline = time.monotonic() + 600
        while time.monotonic() < deadline:  # mid-job: a shard done, others still to run
            states = self.shard_states(job_id)
            if any(s["status"] == "done" for s in states.values()):
                break
            time.sleep(0.2)
        self.stack.kill("redis")
        time.sleep(1.0)
        self.stack.start("redis")  # empty: --save "" and no AOF
        self.redis = Redis.from_url(self.stack.settings.redis_url)
        self.check("redis_restart_flush", job_id, dataset_id, started, flushed=self.redis.dbsize() < 5)

    def api_restart(self) -> None:
        dataset_id = "api-restart"
        started = time.monotonic()
        job_id = self.submit(dataset_id)
        deadline = time.monotonic() + 600
        before: dict[str, Any] = {}
        while time.monotonic() < deadline:
            before = self.job(job_id)["progress"]
            if before["shards_done"] >= 1:
                break
            time.sleep(0.2)
        self.stack.kill("api")
        time.sleep(1.0)
        self.stack.start("api")
        after = self.job(job_id)["progress"]
        intact = all(after[k] >= before[k] for k in ("shards_done", "accepted", "attempted", "target"))
        trial = self.check("api_restart", job_id, dataset_id, started, progress_intact=intact)
        final = self.job(job_id)
        self.stack.kill("api")
        self.stack.start("api")
        trial["result_intact"] = self.job(job_id) == final

    def run_kill(self, kind: str) -> None:
        """A training (rl) or BC run (bc) SIGKILLed mid-run: failed within RUN_FAIL_LIMIT_S?"""
        worker = f"{kind}-worker"
        if kind == "rl":
            body: dict[str, Any] = {"total_timesteps": 200_000, "n_envs": 2, "eval_every_timesteps": 100_000,
                                    "eval_shapes": 2, "ppo": {"n_steps": 64, "batch_size": 64}}  # fmt: skip
            created = self.http.post("/policies", json=body)
            route, id_field = "/policies", "policy_id"
        else:
            body = {
                "datasets": [{"id": "reference"}],
                "inputs": {"image_size": 32, "crop": 28},
                "model": {"encoder_channels": [8, 16], "keypoints": 8, "hidden": [32]},
                "optimisation": {"batch_size": 4, "epochs": 500, "validation_fraction": 0.0},
            }
            created = self.http.post("/bc-runs", json=body)
            route, id_field = "/bc-runs", "run_id"
        assert created.status_code == 202, created.text
        run_id = created.json()[id_field]
        if kind == "rl":
            self.wait_training(run_id)
        deadline = time.monotonic() + 300
        while self.http.get(f"{route}/{run_id}").json()["status"] != "running" and time.monotonic() < deadline:
            time.sleep(0.5)
        time.sleep(3.0)
        self.stack.track()
        children = descendants({self.stack.pid_of(worker)})
        self.stack.kill(worker)
        killed = time.monotonic()
        self.stack.start(worker)
        failed_after = None
        record: dict[str, Any] = {}
        while time.monotonic() - killed < 2 * RUN_FAIL_LIMIT_S:
            record = self.http.get(f"{route}/{run_id}").json()
            if record["status"] != "running":
                failed_after = time.monotonic() - killed
                break
            time.sleep(0.5)
        trial = {
            "fault": f"{kind}_worker_sigkill", "run_id": run_id, "status": record.get("status"),
            "error": record.get("error"), "marked_failed_s": None if failed_after is None else round(failed_after, 1),
            "subprocesses_at_kill": len(children), "subprocesses_left": len(self.alive(children)),
        }  # fmt: skip
        trial["ok"] = (
            trial["status"] == "failed" and failed_after is not None and failed_after <= RUN_FAIL_LIMIT_S
            and not trial["subprocesses_left"]
        )  # fmt: skip
        self.trials.append(trial)
        log(json.dumps(trial))

    def wait_training(self, policy_id: str, timeout_s: float = 300) -> None:
        """Until PPO runs its steps (its environments' subprocesses started, timesteps counted)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            children = descendants({self.stack.pid_of("rl-worker")})
            try:
                meta = Job.fetch(f"{policy_id}-train", connection=self.redis).get_meta(refresh=True)
            except Exception:
                meta = {}
            if children and meta.get("progress", {}).get("timesteps", 0) > 0:
                return
            time.sleep(0.5)
        raise TimeoutError(f"training {policy_id} did not start")

    @staticmethod
    def alive(pids: set[int]) -> set[int]:
        out = set()
        for pid in pids:
            try:
                state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
            except OSError:
                continue
            if state != "Z":
                out.add(pid)
        return out

    def down_during_training(self) -> dict[str, Any]:
        """Stop the stack (``make down``'s stop) while a PPO training runs: nothing may survive."""
        body = {"total_timesteps": 200_000, "n_envs": 2, "eval_every_timesteps": 100_000, "eval_shapes": 2,
                "ppo": {"n_steps": 64, "batch_size": 64}}  # fmt: skip
        created = self.http.post("/policies", json=body)
        policy_id = created.json()["policy_id"]
        self.wait_training(policy_id)
        ppo = descendants({self.stack.pid_of("rl-worker")})
        t0 = time.monotonic()
        stopped = self.stack.stop()
        took = time.monotonic() - t0
        trial = {
            "fault": "down_during_training", "down_s": round(took, 1), "ppo_subprocesses": len(ppo),
            "sigkilled": {s.name: len(s.killed) for s in stopped if s.killed},
            "survivors": sorted(self.stack.survivors()),
        }  # fmt: skip
        trial["ok"] = not trial["survivors"]
        self.trials.append(trial)
        log(json.dumps(trial))
        return trial


def fault_section(args: argparse.Namespace) -> dict[str, Any]:
    """The faults' figures (``SECTIONS``' first)."""
    only = set(args.only.split(",")) if args.only else None

    def wanted(name: str) -> bool:
        return only is None or name in only

    with tempfile.TemporaryDirectory(prefix="dexfactory-faults-") as tmp:
        stack = FaultStack(Path(tmp) / "state", workers=2, rl_worker=True, bc_worker=True)
        bench = Bench(args, stack, Path(tmp))
        try:
            bench.run_reference()
            if wanted("sim_kill"):
                for i in range(args.kill_trials):
                    bench.sim_kill(i)
            steps: list[tuple[str, Callable[[], Any]]] = [
                ("sigterm", bench.sigterm), ("s3", bench.s3_outage), ("redis", bench.redis_restart),
                ("api", bench.api_restart), ("rl", lambda: bench.run_kill("rl")), ("bc", lambda: bench.run_kill("bc")),
            ]  # fmt: skip
            for name, step in steps:
                if wanted(name):
                    step()
            if wanted("down"):
                bench.down_during_training()
        finally:
            stack.stop()
            bench.http.close()
    return summarize(bench, args)


def summarize(bench: Bench, args: argparse.Namespace) -> dict[str, Any]:
    jobs = [t for t in bench.trials if "job_id" in t]
    runs = [t for t in bench.trials if t["fault"].endswith("_worker_sigkill") and "run_id" in t]
    kills = [t for t in jobs if t["fault"] == "sim_worker_sigkill"]
    recovery = [t["recovery_s"] for t in kills if t.get("recovery_s") is not None]
    rerun = [t["rerun_s"] for t in kills if t.get("rerun_s") is not None]
    trials: dict[str, int] = {}
    for t in bench.trials:
        trials[t["fault"]] = trials.get(t["fault"], 0) + 1
    down = [t for t in bench.trials if t["fault"] == "down_during_training"]
    return {
        "trials": trials,
        "jobs_submitted": bench.jobs,
        "jobs_completed": 2 + sum(t["state"] == "succeeded" for t in jobs),  # the reference and warm-up runs too
        "jobs_faulted": len(jobs),
        "episodes_requested": args.trajectories * len(jobs),
        "episodes_lost": sum(t["lost"] for t in jobs),
        "episodes_duplicated": sum(t["duplicated"] for t in jobs),
        "datasets_identical": sum(bool(t.get("identical")) for t in jobs),
        "datasets_compared": len(jobs),
        "median_recovery_s_after_worker_kill": round(statistics.median(recovery), 2) if recovery else None,
        "max_recovery_s_after_worker_kill": max(recovery) if recovery else None,
        "median_rerun_s_after_worker_kill": round(statistics.median(rerun), 2) if rerun else None,
        "runs_killed": len(runs),
        "runs_marked_failed_within_60s": sum(bool(t["ok"]) for t in runs),
        "processes_left_after_down": sum(len(t["survivors"]) for t in down) if down else None,
        "groups_sigkilled_by_down": sum(len(t["sigkilled"]) for t in down) if down else None,
        "meta_files_differing": sorted(bench.meta_differing),  # what names the job: its id, finalized_at
        "episode_metadata_identical_but_job_id": bench.episode_metadata_identical,
        "faults": bench.trials,
    }


def isolation_section(args: argparse.Namespace) -> dict[str, Any]:
    """Tenant isolation: every route that names a resource, called by one tenant with another's id (pytest on
    ``tests/services/test_isolation.py``; one check per route, and one that no route is left out)."""
    if args.no_isolation:
        return {}
    with tempfile.TemporaryDirectory() as tmp:
        report = Path(tmp) / "isolation.xml"
        subprocess.run(
            [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", f"--junitxml={report}",
             "tests/services/test_isolation.py"],
            cwd=REPO_ROOT, capture_output=True, check=False,
        )  # fmt: skip
        suite = ET.parse(report).getroot().find("testsuite")
        assert suite is not None, "pytest wrote no test suite"
        failed = int(suite.get("failures", 0)) + int(suite.get("errors", 0))
        return {"isolation_checks": int(suite.get("tests", 0)) - int(suite.get("skipped", 0)),
                "isolation_failed": failed}  # fmt: skip


def schemathesis_section(args: argparse.Namespace) -> dict[str, Any]:
    return {} if args.no_fuzz else fuzz_section(args)


#: Functions of the arguments, each returning figures for the final JSON line (merged in order).
SECTIONS: list[Callable[[argparse.Namespace], dict[str, Any]]] = [
    fault_section,
    schemathesis_section,
    isolation_section,
]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--kill-trials", type=int, default=10, help="SIGKILLs of a sim worker mid-shard")
    parser.add_argument("--trajectories", type=int, default=8)
    parser.add_argument("--shard-size", type=int, default=2)
    parser.add_argument("--size", type=int, default=64, help="image width and height")
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--only", default="", help="comma-separated faults (default: all)")
    parser.add_argument("--no-fuzz", action="store_true", help="leave out the schemathesis section")
    parser.add_argument("--fuzz-max-examples", type=int, default=10, help="schemathesis cases per operation, phase")
    parser.add_argument("--no-isolation", action="store_true", help="leave out the tenant-isolation section")
    args = parser.parse_args(argv)
    started = time.monotonic()
    result: dict[str, Any] = {"bench": "faults"}
    for section in SECTIONS:
        result.update(section(args))
    result["wall_s"] = round(time.monotonic() - started, 1)
    result["params"] = {
        "kill_trials": args.kill_trials, "trajectories": args.trajectories, "shard_size": args.shard_size,
        "image_size": args.size, "seed": args.seed, "only": args.only or "all", "s3_outage_s": S3_OUTAGE_S,
    }  # fmt: skip
    print(json.dumps(result))


if __name__ == "__main__":
    main()
