"""Pipeline benchmark: accepted episodes per second through the services, and POST /jobs latency.

    python bench/pipeline.py [--trajectories 64] [--shard-size 4] [--size 64] [--clients 32] [--posts 640]

Starts its own S3 endpoint (moto_server), the API (uvicorn), its admitter and sim workers as processes on a dedicated
Redis DB, and measures, for the same shards (same spec and seed, so the same episodes):
- the in-process rate: ``run_shard`` for every shard in one process (one core), no services, twice, in a
  fresh process each time (as cold as a new worker), before and after the 1-worker run (their mean
  cancels the machine's drift over the minutes between: one run's rate swung by 15%);
- the rate through the API with 1 sim worker and with 2 (POST to the job's ``succeeded``, finalize included);
- POST /jobs latency at ``--clients`` concurrent clients (no worker running: jobs only queue), each sending
  its next request as soon as the last is answered (the server saturated: latency ≈ clients / throughput),
  with the admitter as the product runs it (it yields to a burst of POSTs for up to ``admission_defer_s``,
  and each round's burst is shorter than that); beside, the same clients on GET /healthz (the floor:
  server stack and client, no work), flat out with an eager admitter instead (``admission_defer_s`` 0:
  admitting while the burst arrives, the baseline), and flat out with no admitter running (the API alone),
  then how fast the admitter makes that backlog durable and queues it (``admitted_per_s``); all in
  ``--rounds`` interleaved rounds (the medians are reported: one round's p99 swings by ×2 on a shared
  machine); then the same clients paced at ``--paced-rate`` requests per second in all (a busy but not
  saturated API; with the defaults 2 s, twice ``admission_defer_s``: in the second second the admitter no
  longer waits); last, ``--sustained-posts`` flat out, a burst longer than admission waits, timed only
  after ``admission_defer_s`` (admission running beside: what a burst past that costs).
Prints a summary, then one JSON line: ``scaling_ratio`` = 2-worker / 1-worker rate (target ≥ 1.8 on 2
cores), ``service_overhead_ratio`` = mean in-process / 1-worker rate (target ≤ 1.1), ``post_jobs_p50_ms``,
``post_jobs_p99_ms`` (target p99 < 25 ms).
"""

from __future__ import annotations

import dexfactory.headless  # noqa: F401 - first: sets MUJOCO_GL before anything imports mujoco

# isort: split
import argparse
import asyncio
import functools
import gc
import json
import multiprocessing
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import aiohttp
import httpx
import uvloop
from dexfactory.datasets.shard import run_shard
from dexfactory.datasets.spec import GenerationSpec
from dexfactory.jobs.admission import ADMISSIONS, ADMITTING, EPOCH, STAGED
from dexfactory.settings import Settings
from dexfactory.sim.render import FrameRenderer
from dexfactory.sim.simulation import GraspSimulation
from dexfactory.storage import ObjectStore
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
BENCH_DB = "redis://127.0.0.1:6379/14"


def log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def job_body(args: argparse.Namespace, dataset_id: str, seed: int | None = None) -> dict[str, Any]:
    return {
        "num_trajectories": args.trajectories,
        "shard_size": args.shard_size,
        "seed": args.seed if seed is None else seed,
        "render": {"width": args.size, "height": args.size},
        "dataset": {"id": dataset_id},
    }


def in_process_rate(spec: GenerationSpec, store: ObjectStore, job_id: str) -> float:
    """Accepted episodes per second of ``run_shard`` over every shard, one process, reused sim and renderer
    built before the clock starts (as a worker builds them before it listens)."""
    sim = GraspSimulation(spec.sim_config)
    renderer = FrameRenderer(spec.render.width, spec.render.height)
    start = time.perf_counter()
    accepted = 0
    for index in range(spec.num_shards):
        accepted += run_shard(spec, job_id, index, store, sim=sim, renderer=renderer)["accepted"]
    return accepted / (time.perf_counter() - start)


def cold_in_process_rate(spec: GenerationSpec, settings: Settings, job_id: str) -> float:
    """``in_process_rate`` in a freshly spawned process: nothing imported, built or cached yet, as in a new
    worker (a second run in the same process was 13% faster)."""
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        return pool.submit(_in_process_rate, spec, settings, job_id).result()


def _in_process_rate(spec: GenerationSpec, settings: Settings, job_id: str) -> float:
    return in_process_rate(spec, settings.open_store(), job_id)


#: The API's environment beside an admitter process: it leaves admission to that process.
API_BESIDE_ADMITTER = {"DEXFACTORY_ADMIT_IN_API": "false"}
#: What an admitter process logs once it admits (services.api.admitter).
ADMITTER_READY = "admitting jobs staged in"


def admitter_command() -> list[str]:
    return [sys.executable, "-m", "services.api.admitter"]


def wait_until(condition: Callable[[], bool], what: str, timeout_s: float, poll_s: float = 0.1) -> None:
    """Poll ``condition`` until it holds; TimeoutError naming ``what`` did not happen within ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise TimeoutError(f"{what} in {timeout_s} s")
        time.sleep(poll_s)


def wait_for_log(path: Path, text: str, timeout_s: float = 60.0) -> None:
    wait_until(
        lambda: path.exists() and text in path.read_text(errors="replace"),
        f"{path.name} did not log {text!r}",
        timeout_s,
    )


def wait_for_workers(redis: Redis, count: int, timeout_s: float = 120.0) -> None:
    """Worker start-up (imports, EGL) is not part of a job's time: wait until they listen."""
    wait_until(
        lambda: len(Worker.all(connection=redis)) >= count, f"{count} worker(s) did not register", timeout_s, 0.2
    )


def answer(response: httpx.Response, expected: int) -> dict[str, Any]:
    """The JSON body of an API answer, or an error that says what the API answered instead."""
    if response.status_code != expected:
        raise RuntimeError(
            f"{response.request.method} {response.request.url.path} answered {response.status_code}, not "
            f"{expected}: {response.text[:2000]}"
        )
    body: dict[str, Any] = response.json()
    return body


def api_rate(client: httpx.Client, body: dict[str, Any]) -> tuple[float, dict[str, Any]]:
    start = time.perf_counter()
    job = answer(client.post("/jobs", json=body), 202)
    while job["state"] not in {"succeeded", "failed", "cancelled"}:
        time.sleep(0.1)
        job = answer(client.get(f"/jobs/{job['job_id']}"), 200)
    elapsed = time.perf_counter() - start
    if job["state"] != "succeeded":
        raise RuntimeError(f"bench job {job['job_id']} {job['state']}: {job['errors']}")
    return job["progress"]["accepted"] / elapsed, job


#: Untimed requests each client sends first.
WARMUP_REQUESTS = 3
#: (client number, request number; negative while warming up) → (method, path, JSON body bytes or None)
Request = Callable[[int, int], tuple[str, str, bytes | None]]


def latencies(
    base_url: str,
    clients: int,
    total: int,
    request: Request,
    rate_per_s: float | None = None,
    skip_first_s: float = 0.0,
    when_timed: Callable[[], None] | None = None,
) -> tuple[list[float], float]:
    """Seconds per request: ``clients`` concurrent connections, each sending ``total // clients`` requests one
    after the other, after ``WARMUP_REQUESTS`` untimed ones (connections, the server's Redis pool and caches
    warm: the steady state is measured). The load comes from one aiohttp event loop, which takes a fraction
    of the CPU a thread per client would, so on a 2-core machine the server is what is measured. Returns the
    latencies and the rate (timed requests per second, from the first timed request to the last answer).

    With ``rate_per_s`` the clients are paced instead of flat out: each sends on a fixed schedule (together
    ``rate_per_s``), and a latency counts from the scheduled time, so a request held up behind a slow one is
    charged for its wait (no coordinated omission).

    ``skip_first_s``: leave out the latencies of requests sent within that many seconds of the first timed
    one (they still count in the rate); ``when_timed`` is called as the first request after them is sent."""

    spans: list[tuple[float, float]] = []
    timed_from: list[float] = []  # when the first client sent its first timed request
    timing = False  # whether a request after skip_first_s has been sent

    async def measure() -> list[float]:
        headers = {"Authorization": f"Bearer {BENCH_KEY}", "Content-Type": "application/json"}
        connector = aiohttp.TCPConnector(limit=clients)
        async with aiohttp.ClientSession(base_url, connector=connector, headers=headers) as session:

            async def run(worker: int) -> list[float]:
                nonlocal timing
                mine: list[float] = []
                first = 0.0
                period = None if rate_per_s is None else clients / rate_per_s
                # Paced clients start spread over one period, so the server sees a steady stream.
                due = time.perf_counter() + (0.0 if period is None else period * worker / clients)
                for i in range(-WARMUP_REQUESTS, total // clients):
                    method, path, body = request(worker, i)
                    if period is not None:
                        await asyncio.sleep(max(0.0, due - time.perf_counter()))
                    start = time.perf_counter() if period is None else due
                    if period is not None:
                        due += period
                    if i == 0:
                        first = start
                        timed_from.append(start)
                    async with session.request(method, path, data=body) as response:
                        text = await response.text()
                    if i >= 0 and start - timed_from[0] >= skip_first_s:
                        if not timing:
                            timing = True
                            if when_timed is not None:
                                when_timed()
                        mine.append(time.perf_counter() - start)
                    assert 200 <= response.status < 300, text
                spans.append((first, time.perf_counter()))
                return mine

            per_client = await asyncio.gather(*(run(w) for w in range(clients)))
        return [t for samples in per_client for t in samples]

    # This process holds ~2·10^5 long-lived objects (the simulator's imports): one full pass of the cyclic
    # collector over them takes ~0.1 s, and it stalled every client at once mid-measurement. Freeze them.
    gc.collect()
    gc.freeze()
    samples = uvloop.run(measure())
    return samples, clients * (total // clients) / (max(e for _, e in spans) - min(s for s, _ in spans))


def percentiles_ms(samples: list[float]) -> tuple[float, float]:
    cuts = statistics.quantiles(samples, n=100, method="inclusive")
    return cuts[49] * 1e3, cuts[98] * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    # 64 in shards of 4: 16 shards, so that the 2-worker run's end, when one worker waits for the other's
    # last shard, is a small part of it (with 8 shards it was up to a tenth, and the ratio measured that).
    parser.add_argument("--trajectories", type=int, default=64)
    parser.add_argument("--shard-size", type=int, default=4)
    parser.add_argument("--size", type=int, default=64, help="camera image size, pixels")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--clients", type=int, default=32)
    parser.add_argument("--posts", type=int, default=640)
    parser.add_argument("--posts-only", action="store_true", help="measure POST /jobs only (no workers)")
    parser.add_argument("--rounds", type=int, default=3, help="flat-out rounds (healthz, POST); medians reported")
    parser.add_argument(
        "--paced-rate", type=float, default=320.0, help="POSTs per second the paced clients offer, all together"
    )
    parser.add_argument(
        "--sustained-posts",
        type=int,
        default=6400,
        help="POSTs flat out at the end, for longer than admission waits (only those after it are timed)",
    )
    parser.add_argument("--api-workers", type=int, default=1, help="API processes (uvicorn --workers)")
    args = parser.parse_args()

    redis = Redis.from_url(BENCH_DB)
    redis.flushdb()
    with tempfile.TemporaryDirectory() as tmp:
        group = ProcessGroup(Path(tmp))
        try:
            s3_port, api_port = free_port(), free_port()
            group.start("s3", moto_command(s3_port), {})
            wait_until_listening(s3_port)
            settings = Settings(
                store_uri="s3://bench/factory",
                s3_endpoint=f"127.0.0.1:{s3_port}",
                redis_url=BENCH_DB,
                api_keys={BENCH_KEY: "bench"},
            )
            env = {**settings_env(settings), **sim_env()}
            admitter = group.start("admitter", admitter_command(), env)
            # The baseline's admitter, paused but for its rounds: it admits while a burst arrives. Paused once
            # it admits and the first reconcile pass is done (EPOCH set): its start-up (imports, at normal
            # priority) is then not in a round, and it cannot be paused holding the first pass's lock (until
            # that pass ends, every POST asks the store whether its dataset exists).
            eager = group.start("eager-admitter", admitter_command(), {**env, "DEXFACTORY_ADMISSION_DEFER_S": "0"})
            for name in ("admitter", "eager-admitter"):
                wait_for_log(group.logs / f"{name}.log", ADMITTER_READY)
            wait_until(lambda: bool(redis.exists(EPOCH)), "no admitter finished its first reconcile pass", 60, 0.05)
            eager.send_signal(signal.SIGSTOP)
            group.start("api", api_command(api_port, args.api_workers), {**env, **API_BESIDE_ADMITTER})
            wait_until_listening(api_port)
            base_url = f"http://127.0.0.1:{api_port}"
            client = httpx.Client(base_url=base_url, headers={"Authorization": f"Bearer {BENCH_KEY}"}, timeout=30)

            result: dict[str, Any] = {"trajectories": args.trajectories, "shard_size": args.shard_size,
                                      "image_size": args.size}  # fmt: skip
            if not args.posts_only:
                result.update(generation_rates(args, settings, env, group, redis, client))

            # The floor: the same clients and server stack on an endpoint that does nothing.
            def drained() -> None:
                while redis.llen(STAGED) or redis.hlen(ADMITTING):
                    time.sleep(0.01)

            def post(worker: int, i: int, tag: str = "lat") -> tuple[str, str, bytes]:
                body = {**job_body(args, f"{tag}-{worker}-{i + WARMUP_REQUESTS}"), "num_trajectories": 1}
                return "POST", "/jobs", json.dumps(body).encode()

            def flat_out(tag: str, instead: subprocess.Popen[bytes] | None) -> tuple[list[float], float, float]:
                """Flat out with the admitter paused (SIGSTOP) and ``instead`` running in its place (None:
                no admitter, the API alone, as where the admitter and the S3 endpoint it writes to run
                elsewhere; Redis absorbs the burst). Then how fast the admitters store and queue the
                backlog left (jobs/s)."""
                admitter.send_signal(signal.SIGSTOP)
                if instead is not None:
                    instead.send_signal(signal.SIGCONT)
                try:
                    samples, per_s = latencies(base_url, args.clients, args.posts, functools.partial(post, tag=tag))
                finally:
                    admitter.send_signal(signal.SIGCONT)
                backlog, start = redis.llen(STAGED) + redis.hlen(ADMITTING), time.perf_counter()
                drained()
                if instead is not None:
                    instead.send_signal(signal.SIGSTOP)  # idle now: it holds no job
                return samples, per_s, backlog / (time.perf_counter() - start)

            # The floor, the headline, the baseline and the API alone, interleaved in rounds: on a shared
            # machine one round's p99 swings by ×2, and the machine's speed drifts from minute to minute.
            healthz, posts, baseline, alone, admitted = [], [], [], [], []
            for r in range(args.rounds):
                floor, floor_per_s = latencies(
                    base_url, args.clients, args.posts, lambda w, i: ("GET", "/healthz", None)
                )
                healthz.append((*percentiles_ms(floor), floor_per_s))
                posted, posts_per_s = latencies(
                    base_url, args.clients, args.posts, functools.partial(post, tag=f"lat{r}")
                )
                drained()
                posts.append((*percentiles_ms(posted), posts_per_s))
                eagerly, eager_per_s, _ = flat_out(f"eager{r}", eager)
                baseline.append((*percentiles_ms(eagerly), eager_per_s))
                by_itself, alone_per_s, admitted_per_s = flat_out(f"alone{r}", None)
                alone.append((*percentiles_ms(by_itself), alone_per_s))
                admitted.append(admitted_per_s)
                log(f"round {r + 1}: GET /healthz p50 {healthz[-1][0]:.1f} ms, p99 {healthz[-1][1]:.1f} ms, "
                    f"{floor_per_s:.0f}/s; POST /jobs p50 {posts[-1][0]:.1f} ms, p99 {posts[-1][1]:.1f} ms, "
                    f"{posts_per_s:.0f}/s; eager admitter p50 {baseline[-1][0]:.1f} ms, p99 {baseline[-1][1]:.1f} ms, "
                    f"{eager_per_s:.0f}/s; API alone p50 {alone[-1][0]:.1f} ms, p99 {alone[-1][1]:.1f} ms, "
                    f"{alone_per_s:.0f}/s, then admitted at {admitted_per_s:.0f} jobs/s")  # fmt: skip
            floor_p50, floor_p99, floor_per_s = (statistics.median(v) for v in zip(*healthz, strict=True))
            p50, p99, posts_per_s = (statistics.median(v) for v in zip(*posts, strict=True))
            eager_p50, eager_p99, eager_per_s = (statistics.median(v) for v in zip(*baseline, strict=True))
            alone_p50, alone_p99, alone_per_s = (statistics.median(v) for v in zip(*alone, strict=True))
            admitted_per_s = statistics.median(admitted)
            log(f"POST /jobs at {args.clients} clients, median of {args.rounds} rounds: p50 {p50:.1f} ms, "
                f"p99 {p99:.1f} ms, {posts_per_s:.0f}/s (GET /healthz p50 {floor_p50:.1f} ms, "
                f"p99 {floor_p99:.1f} ms; eager admitter p50 {eager_p50:.1f} ms, p99 {eager_p99:.1f} ms, "
                f"{eager_per_s:.0f}/s; API alone p50 {alone_p50:.1f} ms, p99 {alone_p99:.1f} ms, "
                f"{alone_per_s:.0f}/s; admitted afterwards at {admitted_per_s:.0f} jobs/s)")  # fmt: skip
            paced, paced_per_s = latencies(
                base_url, args.clients, args.posts, lambda w, i: post(w, i, "paced"), rate_per_s=args.paced_rate
            )
            drained()
            paced_p50, paced_p99 = percentiles_ms(paced)
            log(f"... paced at {args.paced_rate:.0f}/s offered: p50 {paced_p50:.1f} ms, p99 {paced_p99:.1f} ms, "
                f"{paced_per_s:.0f}/s")  # fmt: skip
            # Last, as its backlog is left undrained: flat out for longer than admission waits, timed after.
            defer_s = settings.admission_defer_s
            timed_at: list[tuple[int, float]] = []  # (admissions so far, when) as timing starts

            def note_admissions() -> None:
                timed_at.append((int(redis.get(ADMISSIONS) or 0), time.perf_counter()))

            sustained, sustained_per_s = latencies(
                base_url, args.clients, args.sustained_posts, lambda w, i: post(w, i, "sustained"),
                skip_first_s=defer_s, when_timed=note_admissions,
            )  # fmt: skip
            ((admitted_before, timed_start),) = timed_at
            sustained_admitted_per_s = (int(redis.get(ADMISSIONS) or 0) - admitted_before) / (
                time.perf_counter() - timed_start
            )
            sustained_p50, sustained_p99 = percentiles_ms(sustained)
            log(f"... flat out for {args.sustained_posts} POSTs, timed after the first {defer_s:g} s: p50 "
                f"{sustained_p50:.1f} ms, p99 {sustained_p99:.1f} ms, {sustained_per_s:.0f}/s "
                f"({len(sustained)} timed), admitting {sustained_admitted_per_s:.0f} jobs/s meanwhile")  # fmt: skip
            client.close()
        except BaseException:
            group.stop()  # first, so that their last words are in the logs too
            # The processes' logs say why (they go with the temporary folder otherwise).
            kept = STATE_DIR / "bench-logs" / time.strftime("pipeline-%Y%m%dT%H%M%S")
            shutil.copytree(group.logs, kept, dirs_exist_ok=True)
            log(f"bench failed; the API's, admitter's and workers' logs are in {kept}")
            raise
        finally:
            group.stop()
            redis.flushdb()
    result.update({
        "post_jobs_clients": args.clients,
        "healthz_p50_ms": round(floor_p50, 2),
        "healthz_p99_ms": round(floor_p99, 2),
        "healthz_per_s": round(floor_per_s, 1),
        "post_jobs_p50_ms": round(p50, 2),
        "post_jobs_p99_ms": round(p99, 2),
        "post_jobs_per_s": round(posts_per_s, 1),
        "post_jobs_rounds": args.rounds,
        "post_jobs_p99_ms_by_round": [round(p[1], 2) for p in posts],
        "post_jobs_paced_offered_per_s": args.paced_rate,
        "post_jobs_paced_p50_ms": round(paced_p50, 2),
        "post_jobs_paced_p99_ms": round(paced_p99, 2),
        "post_jobs_sustained_posts": args.sustained_posts,
        "post_jobs_sustained_timed_after_s": defer_s,
        "post_jobs_sustained_p50_ms": round(sustained_p50, 2),
        "post_jobs_sustained_p99_ms": round(sustained_p99, 2),
        "post_jobs_sustained_per_s": round(sustained_per_s, 1),
        "post_jobs_sustained_admitted_per_s": round(sustained_admitted_per_s, 1),
        "post_jobs_eager_admitter_p50_ms": round(eager_p50, 2),
        "post_jobs_eager_admitter_p99_ms": round(eager_p99, 2),
        "post_jobs_eager_admitter_per_s": round(eager_per_s, 1),
        "post_jobs_eager_admitter_p99_ms_by_round": [round(p[1], 2) for p in baseline],
        "post_jobs_api_alone_p50_ms": round(alone_p50, 2),
        "post_jobs_api_alone_p99_ms": round(alone_p99, 2),
        "post_jobs_api_alone_per_s": round(alone_per_s, 1),
        "post_jobs_api_alone_p99_ms_by_round": [round(p[1], 2) for p in alone],
        "admitted_per_s": round(admitted_per_s, 1),
    })  # fmt: skip
    print(json.dumps(result))


def generation_rates(
    args: argparse.Namespace,
    settings: Settings,
    env: dict[str, str],
    group: ProcessGroup,
    redis: Redis,
    client: httpx.Client,
) -> dict[str, float | list[float]]:
    """In-process, 1-worker and 2-worker accepted episodes per second for the same job."""
    spec = GenerationSpec.model_validate(job_body(args, "in-process"))
    log(f"{spec.num_trajectories} trajectories in {spec.num_shards} shards, {args.size}x{args.size} images")
    in_process = [cold_in_process_rate(spec, settings, "bench-in-process-before")]
    log(f"in-process: {in_process[0]:.2f} accepted/s")
    rates: dict[int, float] = {}
    for n in (1, 2):
        if n == 2:
            in_process.append(cold_in_process_rate(spec, settings, "bench-in-process-after"))
            log(f"in-process again: {in_process[1]:.2f} accepted/s")
        names = [f"sim-{n}-{i}" for i in range(n)]
        procs = [group.start(name, worker_command("sim"), env) for name in names]
        wait_for_workers(redis, n)
        rates[n], job = api_rate(client, job_body(args, f"api-{n}-workers"))
        log(f"{n} worker(s): {rates[n]:.2f} accepted/s (attempted {job['progress']['attempted']})")
        for proc in procs:
            proc.terminate()
        for proc in procs:
            proc.wait(timeout=60)
        while Worker.all(connection=redis):  # a stopped worker deregisters itself
            time.sleep(0.1)
    return {
        "in_process_accepted_per_s": round(statistics.mean(in_process), 3),
        "in_process_accepted_per_s_before_after": [round(r, 3) for r in in_process],
        "api_1_worker_accepted_per_s": round(rates[1], 3),
        "api_2_workers_accepted_per_s": round(rates[2], 3),
        "scaling_ratio": round(rates[2] / rates[1], 3),
        "service_overhead_ratio": round(statistics.mean(in_process) / rates[1], 3),
    }


if __name__ == "__main__":
    main()
