"""Pipeline benchmark: accepted episodes per second through the services, and POST /jobs under paced load.

    python bench/pipeline.py [--quick] [--trajectories 64] [--shard-size 4] [--size 64] [--clients 8]
                             [--rate 50] [--duration 10] [--ladder 10,25,50,...] [--latency-only] [--compose]

Starts its own S3 endpoint (moto_server), the API and sim workers as processes on a Redis DB of its own, and
measures, for the same spec and seed (so the same episodes):
- the in-process rate: ``run_shard`` for every shard in a fresh process, before and after the 1-worker run
  (their mean cancels the machine's drift), against POST to ``succeeded`` through the API with 1 and with 2
  sim workers, finalize included: ``scaling_ratio`` (target ≥ 1.8 on 2 cores) and ``service_overhead_ratio``
  (target ≤ 1.1);
- with no sim worker (jobs only queue) and the pending-shard limits out of the way: POST /jobs and, beside it,
  GET /healthz, each paced at ``--rate`` per second in all by ``--clients`` open-loop clients (a latency
  counts from the request's scheduled send time, so a stalled server shows); then ``--ladder``'s rates in
  turn, up to the first with an error (any answer but 202) or a p99 of 250 ms or more: the last one before
  is ``max_sustained_jobs_per_s``; last, twice that rate (twice the ladder's first if none held) at an API
  whose pending-shard limit admits only the first quarter of the phase's jobs: the fraction answered 429
  with ``Retry-After``, and of anything else (a 429 without it included);
- with ``--compose`` (as root, minutes: it builds images), last: the same job through the compose stack of
  ``deploy/compose_smoke.sh``, with 1 and with 2 sim-worker containers (``compose_scaling_ratio``), against
  the in-process rate measured above (``compose_service_overhead_ratio``).
Prints a summary, then one JSON line with the figures and the parameters.
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import itertools
import json
import math
import multiprocessing
import os
import shlex
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import aiohttp
import httpx
import uvloop
from dexfactory.datasets.spec import GenerationSpec
from dexfactory.settings import Settings
from redis import Redis
from rq import Worker

from services.local_stack import (
    STATE_DIR,
    ProcessGroup,
    api_command,
    free_port,
    moto_command,
    settings_env,
    sim_env,
    wait_until_listening,
    worker_command,
)

BENCH_KEY = "bench-key"
BENCH_DB = "redis://127.0.0.1:6379/15"
#: A paced rate is sustained when its p99 (from the scheduled send times) stays under this, with no errors.
SUSTAINED_P99_MS = 250.0
#: Pending-shard limits and tenant quotas high enough that the paced phases never meet them.
NO_LIMIT = 10**9
#: (method, path, JSON body or None) of one request; each call makes a fresh one.
Request = Callable[[], tuple[str, str, bytes | None]]
#: Numbers the bench's dataset ids.
SERIAL = itertools.count()


def log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def job_body(args: argparse.Namespace, dataset_id: str, trajectories: int | None = None) -> dict[str, Any]:
    return {
        "num_trajectories": trajectories or args.trajectories,
        "shard_size": args.shard_size,
        "seed": args.seed,
        "render": {"width": args.size, "height": args.size},
        "dataset": {"id": dataset_id},
    }


# -- generation rates -----------------------------------------------------------------------------------------
def in_process_rate(spec: GenerationSpec, settings: Settings, job_id: str) -> float:
    """Accepted episodes per second of ``run_shard`` over every shard in this process, with the simulator and
    renderer built before the clock starts (as a worker builds them before it listens)."""
    import dexfactory.headless  # noqa: F401 - sets MUJOCO_GL before mujoco is imported
    from dexfactory.generation.shard import run_shard
    from dexfactory.sim.render import renderer_for
    from dexfactory.sim.simulation import GraspSimulation

    store = settings.open_store()
    sim = GraspSimulation(spec.sim_config)
    renderer = renderer_for(spec.render)
    start = time.perf_counter()
    accepted = sum(
        int(run_shard(spec, job_id, i, store, sim=sim, renderer=renderer)["accepted"]) for i in range(spec.num_shards)
    )
    return accepted / (time.perf_counter() - start)


def cold_in_process_rate(spec: GenerationSpec, settings: Settings, job_id: str) -> float:
    """``in_process_rate`` in a freshly spawned process, as cold as a new worker (a second run in the same
    process is faster)."""
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        return pool.submit(in_process_rate, spec, settings, job_id).result()


def answer(response: httpx.Response, expected: int) -> dict[str, Any]:
    """The JSON body of an API answer, or an error that says what the API answered instead."""
    if response.status_code != expected:
        raise RuntimeError(
            f"{response.request.method} {response.request.url.path} answered {response.status_code}, not "
            f"{expected}: {response.text[:2000]}"
        )
    body: dict[str, Any] = response.json()
    return body


def api_rate(client: httpx.Client, body: dict[str, Any]) -> float:
    """Accepted episodes per second from POST /jobs to the job's ``succeeded``."""
    start = time.perf_counter()
    job = answer(client.post("/jobs", json=body), 202)
    while job["state"] not in {"succeeded", "failed", "cancelled"}:
        time.sleep(0.1)
        job = answer(client.get(f"/jobs/{job['job_id']}"), 200)
    elapsed = time.perf_counter() - start
    if job["state"] != "succeeded":
        raise RuntimeError(f"bench job {job['job_id']} {job['state']}: {job['errors']}")
    return float(job["progress"]["accepted"]) / elapsed


def wait_for_workers(redis: Redis, count: int, timeout_s: float = 120.0) -> None:
    """Worker start-up (imports, EGL) is not part of a job's time: wait until they listen."""
    deadline = time.monotonic() + timeout_s
    while len(Worker.all(connection=redis)) < count:
        if time.monotonic() > deadline:
            raise TimeoutError(f"{count} worker(s) did not register in {timeout_s:g} s")
        time.sleep(0.2)


def generation_rates(
    args: argparse.Namespace, settings: Settings, env: dict[str, str], group: ProcessGroup, redis: Redis, url: str
) -> dict[str, Any]:
    """In-process, 1-worker and 2-worker accepted episodes per second for the same job."""
    spec = GenerationSpec.model_validate(job_body(args, "in-process"))
    log(f"{spec.num_trajectories} trajectories in {spec.num_shards} shards, {args.size}x{args.size} images")
    in_process = [cold_in_process_rate(spec, settings, "bench-in-process-before")]
    log(f"in-process: {in_process[0]:.2f} accepted/s")
    rates: dict[int, float] = {}
    with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {BENCH_KEY}"}, timeout=30) as client:
        for n in (1, 2):
            if n == 2:
                in_process.append(cold_in_process_rate(spec, settings, "bench-in-process-after"))
                log(f"in-process again: {in_process[1]:.2f} accepted/s")
            workers = [group.start(f"sim-{n}-{i}", worker_command("sim"), env) for i in range(n)]
            wait_for_workers(redis, n)
            rates[n] = api_rate(client, job_body(args, f"api-{n}-workers"))
            log(f"{n} worker(s): {rates[n]:.2f} accepted/s")
            stop(workers)
            while Worker.all(connection=redis):  # a stopped worker deregisters itself
                time.sleep(0.1)
    mean = statistics.mean(in_process)
    return {
        "in_process_accepted_per_s": round(mean, 3),
        "in_process_accepted_per_s_before_after": [round(r, 3) for r in in_process],
        "api_1_worker_accepted_per_s": round(rates[1], 3),
        "api_2_workers_accepted_per_s": round(rates[2], 3),
        "scaling_ratio": round(rates[2] / rates[1], 3),
        "service_overhead_ratio": round(mean / rates[1], 3),
    }


def compose_rates(args: argparse.Namespace, in_process: float) -> dict[str, Any]:
    """The job through the compose stack with 1 and 2 sim workers: ``deploy/compose_smoke.sh`` builds and
    starts it and runs ``--compose-measure`` (this file) on it, which writes the rates to a file."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "compose.json"
        inner = [
            sys.executable, str(Path(__file__).resolve()), "--compose-measure", str(out),
            "--trajectories", str(args.trajectories), "--shard-size", str(args.shard_size), "--size", str(args.size),
            "--seed", str(args.seed),
        ]  # fmt: skip
        env = {**os.environ, "SMOKE_BENCH_CMD": " ".join(map(shlex.quote, inner)), "SMOKE_PYTHON": sys.executable}
        smoke = Path(__file__).resolve().parents[1] / "deploy" / "compose_smoke.sh"
        subprocess.run(["bash", str(smoke)], env=env, check=True)
        rates = {int(n): r for n, r in json.loads(out.read_text()).items()}
    return {
        "compose_1_worker_accepted_per_s": round(rates[1], 3),
        "compose_2_workers_accepted_per_s": round(rates[2], 3),
        "compose_scaling_ratio": round(rates[2] / rates[1], 3),
        "compose_service_overhead_ratio": round(in_process / rates[1], 3),
    }


def compose_measure(args: argparse.Namespace, out: Path) -> None:
    """Inside ``compose_smoke.sh``'s stack: rescale the sim workers to 1, then 2 (waiting until each is
    healthy: registered with RQ), and time the job through the API each time."""
    compose, docker = os.environ["DXF_COMPOSE"], os.environ["DXF_DOCKER"]

    def healthy_sim_workers() -> int:
        ids = subprocess.run(
            [docker, "ps", "-q", "--filter", "label=com.docker.compose.service=sim-worker"],
            capture_output=True, text=True, check=True,
        ).stdout.split()  # fmt: skip
        states = [
            subprocess.run([docker, "inspect", "-f", "{{.State.Health.Status}}", i], capture_output=True, text=True)
            .stdout.strip() for i in ids
        ]  # fmt: skip
        return len(ids) if all(s == "healthy" for s in states) else -1

    rates: dict[int, float] = {}
    headers = {"Authorization": f"Bearer {os.environ['DXF_API_KEY']}"}
    with httpx.Client(base_url=os.environ["DXF_API_URL"], headers=headers, timeout=30) as client:
        for n in (1, 2):
            subprocess.run([compose, "up", "-d", "--no-build", "--scale", f"sim-worker={n}"], check=True,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
            deadline = time.monotonic() + 600
            while healthy_sim_workers() != n:
                if time.monotonic() > deadline:
                    raise TimeoutError(f"{n} sim worker(s) not healthy in 600 s")
                time.sleep(2)
            rates[n] = api_rate(client, job_body(args, f"compose-{n}-workers-{next(SERIAL)}"))
            log(f"compose, {n} sim worker(s): {rates[n]:.2f} accepted/s")
    out.write_text(json.dumps(rates))


def stop(procs: list[subprocess.Popen[bytes]]) -> None:
    for proc in procs:
        proc.terminate()
    for proc in procs:
        proc.wait(timeout=60)


# -- paced load -----------------------------------------------------------------------------------------------
@dataclass
class Paced:
    """What one paced load saw: each request's seconds from its scheduled send time to its answer, the answers
    by status (0: no answer), and how many 429s lacked ``Retry-After``."""

    latencies_s: list[float] = field(default_factory=list)
    statuses: Counter[int] = field(default_factory=Counter)
    no_retry_after: int = 0

    @property
    def sent(self) -> int:
        return len(self.latencies_s)

    def percentiles_ms(self) -> tuple[float, float]:
        cuts = statistics.quantiles(self.latencies_s, n=100, method="inclusive")
        return cuts[49] * 1e3, cuts[98] * 1e3


async def paced(url: str, request: Request, rate_per_s: float, duration_s: float, clients: int) -> Paced:
    """``clients`` connections sending ``rate_per_s`` requests per second in all for ``duration_s``, open
    loop: each client's requests have fixed send times (the clients staggered over one period), and a request
    sent late because the one before was slow is charged for the wait. One untimed request per client first
    opens its connection."""
    out = Paced()
    headers = {"Authorization": f"Bearer {BENCH_KEY}", "Content-Type": "application/json"}
    timeout = aiohttp.ClientTimeout(total=30)
    connector = aiohttp.TCPConnector(limit=clients)
    async with aiohttp.ClientSession(url, connector=connector, headers=headers, timeout=timeout) as session:

        async def send() -> tuple[int, bool]:
            method, path, body = request()
            try:
                async with session.request(method, path, data=body) as response:
                    await response.read()
                    return response.status, "Retry-After" in response.headers
            except (aiohttp.ClientError, TimeoutError):
                return 0, False

        async def client(index: int, start: float) -> None:
            period = clients / rate_per_s
            due = start + period * index / clients
            for _ in range(per_client(rate_per_s, duration_s, clients)):
                await asyncio.sleep(due - time.perf_counter())
                status, retry_after = await send()
                out.latencies_s.append(time.perf_counter() - due)
                out.statuses[status] += 1
                out.no_retry_after += status == 429 and not retry_after
                due += period

        await asyncio.gather(*(send() for _ in range(clients)))
        start = time.perf_counter() + 0.05
        await asyncio.gather(*(client(i, start) for i in range(clients)))
    return out


def per_client(rate_per_s: float, duration_s: float, clients: int) -> int:
    """Timed requests each client of a paced load sends."""
    return max(1, round(rate_per_s * duration_s / clients))


def posts(args: argparse.Namespace, tag: str) -> Request:
    """POST /jobs of a one-shard job, with a fresh dataset id each time (so never a 409)."""
    return lambda: ("POST", "/jobs", json.dumps(job_body(args, f"{tag}-{next(SERIAL)}", 1)).encode())


def healthz() -> tuple[str, str, None]:
    return "GET", "/healthz", None


def latency(args: argparse.Namespace, url: str) -> dict[str, Any]:
    """POST /jobs beside GET /healthz at ``--rate``, then the ladder; the API's limits are out of the way."""

    async def beside() -> tuple[Paced, Paced]:
        jobs = paced(url, posts(args, "lat"), args.rate, args.duration, args.clients)
        health = paced(url, healthz, args.rate, args.duration, args.clients)
        return await asyncio.gather(jobs, health)

    jobs, health = uvloop.run(beside())
    (jobs_p50, jobs_p99), (health_p50, health_p99) = jobs.percentiles_ms(), health.percentiles_ms()
    log(f"paced at {args.rate:g}/s: POST /jobs p50 {jobs_p50:.1f} ms, p99 {jobs_p99:.1f} ms "
        f"({jobs.sent} sent, {dict(jobs.statuses)}); GET /healthz beside p50 {health_p50:.1f} ms, "
        f"p99 {health_p99:.1f} ms")  # fmt: skip
    ladder: list[dict[str, Any]] = []
    sustained = 0.0
    for rate in args.ladder:
        run = uvloop.run(paced(url, posts(args, f"r{rate:g}"), rate, args.duration, args.clients))
        p50, p99 = run.percentiles_ms()
        errors = run.sent - run.statuses[202]
        ladder.append({"jobs_per_s": rate, "p50_ms": round(p50, 2), "p99_ms": round(p99, 2), "errors": errors})
        log(f"ladder {rate:g}/s: p50 {p50:.1f} ms, p99 {p99:.1f} ms, {errors} error(s) of {run.sent}")
        if errors or p99 >= SUSTAINED_P99_MS:
            break
        sustained = rate
    return {
        "post_jobs_p50_ms": round(jobs_p50, 2),
        "post_jobs_p99_ms": round(jobs_p99, 2),
        "post_jobs_errors": jobs.sent - jobs.statuses[202],
        "healthz_p50_ms": round(health_p50, 2),
        "healthz_p99_ms": round(health_p99, 2),
        "max_sustained_jobs_per_s": sustained,
        "ladder": ladder,
    }


def overload(args: argparse.Namespace, url: str, rate: float) -> dict[str, Any]:
    """``rate`` jobs per second at an API whose pending-shard limit is ``overload_limit``."""
    run = uvloop.run(paced(url, posts(args, "over"), rate, args.duration, args.clients))
    shed = run.statuses[429] - run.no_retry_after
    p50, p99 = run.percentiles_ms()
    result = {
        "overload_offered_jobs_per_s": rate,
        "overload_requests": run.sent,
        "overload_429_fraction": round(shed / run.sent, 4),
        "overload_error_fraction": round((run.sent - run.statuses[202] - shed) / run.sent, 4),
        "overload_p50_ms": round(p50, 2),
        "overload_p99_ms": round(p99, 2),
    }
    log(f"overload at {rate:g}/s: {dict(run.statuses)} of {run.sent} ({run.no_retry_after} 429s without "
        f"Retry-After), p50 {p50:.1f} ms, p99 {p99:.1f} ms")  # fmt: skip
    return result


# -- main -----------------------------------------------------------------------------------------------------
def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    # 64 in shards of 4: 16 shards, so that the 2-worker run's end, one worker waiting for the other's last
    # shard, is a small part of it.
    parser.add_argument("--trajectories", type=int, default=64)
    parser.add_argument("--shard-size", type=int, default=4)
    parser.add_argument("--size", type=int, default=64, help="camera image size, pixels")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--clients", type=int, default=8, help="open-loop clients per paced load")
    parser.add_argument("--rate", type=float, default=50.0, help="jobs/s (and healthz/s) of the latency phase")
    parser.add_argument("--duration", type=float, default=10.0, help="seconds of each paced phase")
    parser.add_argument(
        "--ladder",
        type=lambda s: [float(r) for r in s.split(",")],
        default=[10, 25, 50, 100, 150, 200, 300, 400, 600, 800],
        help="increasing jobs/s to try, comma-separated",
    )
    parser.add_argument("--latency-only", action="store_true", help="skip the generation rates (no workers)")
    parser.add_argument("--quick", action="store_true", help="smoke run: 8 trajectories, 2-s phases")
    parser.add_argument("--compose", action="store_true", help="also through the compose stack (root; minutes)")
    parser.add_argument("--compose-measure", type=Path, help=argparse.SUPPRESS)  # compose_rates' inner step
    args = parser.parse_args()
    if args.quick:
        args.trajectories, args.shard_size, args.size, args.duration = 8, 2, 32, 2.0
    return args


def main() -> None:
    args = parse_args()
    if args.compose_measure:
        compose_measure(args, args.compose_measure)
        return
    os.environ.update(sim_env())  # the in-process runs load the workers' robot models
    redis = Redis.from_url(BENCH_DB)
    redis.flushdb()
    result: dict[str, Any] = {
        "trajectories": args.trajectories, "shard_size": args.shard_size, "image_size": args.size,
        "clients": args.clients, "rate_jobs_per_s": args.rate, "phase_s": args.duration,
        "sustained_p99_ms": SUSTAINED_P99_MS, "ladder_jobs_per_s": args.ladder,
    }  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        group = ProcessGroup(Path(tmp))
        try:
            s3_port, api_port, overload_port = free_port(), free_port(), free_port()
            group.start("s3", moto_command(s3_port), {})
            wait_until_listening(s3_port)
            settings = Settings(
                store_uri="s3://bench/factory",
                s3_endpoint=f"127.0.0.1:{s3_port}",
                redis_url=BENCH_DB,
                api_keys={BENCH_KEY: "bench"},
                max_pending_shards_per_tenant=NO_LIMIT,
                max_pending_shards=NO_LIMIT,
                # The paced phases queue hundreds of jobs of one tenant: its quotas are not what they measure.
                max_active_jobs_per_tenant=NO_LIMIT,
                max_pending_trajectories_per_tenant=NO_LIMIT,
            )
            env = {**settings_env(settings), **sim_env()}
            api = group.start("api", api_command(api_port), env)
            wait_until_listening(api_port)
            url = f"http://127.0.0.1:{api_port}"
            if not args.latency_only:
                result.update(generation_rates(args, settings, env, group, redis, url))
            # This process's long-lived objects (imports) need no cyclic collection pass mid-measurement.
            gc.collect()
            gc.freeze()
            result.update(latency(args, url))

            rate = 2 * max(result["max_sustained_jobs_per_s"], args.ladder[0])
            # Pending shards (one per job) that the clients' untimed first requests and a quarter of the
            # timed ones fill: a server that keeps up answers the other three quarters 429.
            timed = args.clients * per_client(rate, args.duration, args.clients)
            limit = args.clients + math.ceil(timed / 4)
            stop([api])
            redis.flushdb()  # no pending shards: the limit alone decides
            low = {"DEXFACTORY_MAX_PENDING_SHARDS": str(limit), "DEXFACTORY_MAX_PENDING_SHARDS_PER_TENANT": str(limit)}
            group.start("api-overload", api_command(overload_port), {**env, **low})
            wait_until_listening(overload_port)
            figures = overload(args, f"http://127.0.0.1:{overload_port}", rate)
            result.update({**figures, "overload_pending_limit": limit})
            if args.compose:
                group.stop()  # the compose stack has the machine to itself
                result.update(compose_rates(args, result["in_process_accepted_per_s"]))
        except BaseException:
            group.stop()  # first, so that their last words are in the logs too
            kept = STATE_DIR / "bench-logs" / time.strftime("pipeline-%Y%m%dT%H%M%S")
            shutil.copytree(group.logs, kept, dirs_exist_ok=True)
            log(f"bench failed; the API's and workers' logs are in {kept}")
            raise
        finally:
            group.stop()
            redis.flushdb()
    summary(result)
    print(json.dumps(result))


def summary(r: dict[str, Any]) -> None:
    if "scaling_ratio" in r:
        print(f"generation ({r['trajectories']} trajectories, shards of {r['shard_size']}): in-process "
              f"{r['in_process_accepted_per_s']:.2f}/s, 1 worker {r['api_1_worker_accepted_per_s']:.2f}/s, "
              f"2 workers {r['api_2_workers_accepted_per_s']:.2f}/s; scaling ×{r['scaling_ratio']:.2f} "
              f"(target ≥ 1.8), service overhead ×{r['service_overhead_ratio']:.2f} (target ≤ 1.1)")  # fmt: skip
    print(f"POST /jobs at {r['rate_jobs_per_s']:g}/s ({r['clients']} open-loop clients, {r['phase_s']:g} s): "
          f"p50 {r['post_jobs_p50_ms']:.1f} ms, p99 {r['post_jobs_p99_ms']:.1f} ms; GET /healthz beside: "
          f"p50 {r['healthz_p50_ms']:.1f} ms, p99 {r['healthz_p99_ms']:.1f} ms")  # fmt: skip
    print(f"max sustained: {r['max_sustained_jobs_per_s']:g} jobs/s (p99 < {r['sustained_p99_ms']:g} ms, no errors)")
    print(f"overload at {r['overload_offered_jobs_per_s']:g} jobs/s, pending limit {r['overload_pending_limit']}: "
          f"{r['overload_429_fraction']:.1%} 429 with Retry-After, {r['overload_error_fraction']:.1%} other "
          f"errors, p99 {r['overload_p99_ms']:.1f} ms")  # fmt: skip
    if "compose_scaling_ratio" in r:
        print(f"compose: 1 sim worker {r['compose_1_worker_accepted_per_s']:.2f}/s, 2 workers "
              f"{r['compose_2_workers_accepted_per_s']:.2f}/s; scaling ×{r['compose_scaling_ratio']:.2f}, service "
              f"overhead ×{r['compose_service_overhead_ratio']:.2f} against in-process")  # fmt: skip


if __name__ == "__main__":
    main()
