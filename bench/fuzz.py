"""Schemathesis against the running API: every check, every phase (examples, coverage, fuzzing, stateful).

Starts the API as a process (uvicorn, as ``make up`` runs it) on a Redis DB of its own (flushed before and
after), an S3 endpoint of its own (moto_server, in memory) and no worker: what the fuzzer queues only sits on
the queue (bounded by the per-tenant quotas) and is flushed with the DB. Runs
``schemathesis run --checks all --phases examples,coverage,fuzzing,stateful`` with two tenants' keys (the
second one for ``object_level_authorization``) and reads its JSON report. ``positive_data_acceptance`` runs as
``bench/fuzz_hooks.py``'s ``positive_data_acceptance_by_rules``: a schema-valid request refused by a rule no
schema can state (fields against each other, records that must exist) is counted under ``rule_rejections``,
not as a failure.

    .venv/bin/python bench/fuzz.py [--max-examples 40] [--seed 0]

The last line of stdout is JSON: ``{"cases", "failures", "operations", "failed_checks", "rule_rejections",
"phases", "seconds", ...}``. ``run_fuzz()`` returns the same dict (``bench/faults.py`` can call it). The exit
status is 1 when any check failed or fewer than ``--min-cases`` cases ran.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from dexfactory.settings import Settings
from redis import Redis

from services.local_stack import REPO_ROOT, api_command, moto_command, settings_env, wait_until_listening

FUZZ_DB = "redis://127.0.0.1:6379/8"
KEYS = {"fuzz-a": "fuzz-key-a-0123456789abcdef", "fuzz-b": "fuzz-key-b-0123456789abcdef"}
PHASES = "examples,coverage,fuzzing,stateful"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def fuzz_settings(s3_endpoint: str, imports: Path) -> Settings:
    """The server's own limits (the schema's bounds are written for them): no worker runs, so nothing the
    fuzzer gets accepted is ever simulated or trained; the quotas bound what it can leave on the queues."""
    return Settings(
        store_uri="s3://fuzz/factory",
        s3_endpoint=s3_endpoint,
        redis_url=FUZZ_DB,
        api_keys={key: tenant for tenant, key in KEYS.items()},
        import_root=str(imports),
    )


def _wfc_auth(path: Path) -> Path:
    """A Web Fuzzing Commons auth file: tenant fuzz-a first (every request), fuzz-b its peer (the
    object_level_authorization check replays fuzz-a's reads as fuzz-b)."""
    users = [
        {"name": tenant, "fixedHeaders": [{"name": "Authorization", "value": f"Bearer {key}"}]}
        for tenant, key in KEYS.items()
    ]
    path.write_text(json.dumps({"auth": users}))
    return path


def run_fuzz(
    max_examples: int = 40, seed: int = 0, workers: int = 1, min_cases: int = 1000, keep: Path | None = None
) -> dict[str, Any]:
    """Start the API, fuzz it, stop it; returns the summary (the JSON line)."""
    started = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="dexfactory-fuzz-") as tmp:
        root = Path(tmp)
        (root / "imports").mkdir()
        s3_port, port = _free_port(), _free_port()
        settings = fuzz_settings(f"127.0.0.1:{s3_port}", root / "imports")
        redis = Redis.from_url(FUZZ_DB)
        redis.flushdb()
        rules = (keep or root) / "rule_rejections.jsonl"
        rules.unlink(missing_ok=True)
        env = {
            **os.environ, **settings_env(settings), "PYTHONPATH": str(REPO_ROOT),
            "SCHEMATHESIS_HOOKS": "bench.fuzz_hooks", "DEXFACTORY_FUZZ_RULES": str(rules),
        }  # fmt: skip
        log = (keep or root) / "api.log"
        processes = [subprocess.Popen(moto_command(s3_port), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
        try:
            wait_until_listening(s3_port)
            with open(log, "wb") as api_log:
                processes.append(
                    subprocess.Popen(
                        api_command(port), cwd=REPO_ROOT, env=env, stdout=api_log, stderr=subprocess.STDOUT
                    )
                )
            wait_until_listening(port)
            report = (keep or root) / "schemathesis.json"
            command = [
                str(Path(sys.executable).parent / "schemathesis"), "run", f"http://127.0.0.1:{port}/openapi.json",
                "--checks", "all", "--exclude-checks", "positive_data_acceptance", "--phases", PHASES,
                "--max-examples", str(max_examples), "--seed", str(seed),
                "--workers", str(workers), "--auth-wfc", str(_wfc_auth(root / "auth.json")),
                "--suppress-health-check", "all", "--request-timeout", "30", "--continue-on-failure",
                "--report", "json", "--report-json-path", str(report), "--no-color",
            ]  # fmt: skip
            run = subprocess.run(command, cwd=root, env=env, capture_output=True, text=True, check=False)
            report.with_suffix(".txt").write_text(run.stdout + run.stderr)
            summary = {**_summary(report, run, min_cases), "rule_rejections": _rule_rejections(rules)}
        finally:
            for process in reversed(processes):
                process.terminate()
                with contextlib.suppress(subprocess.TimeoutExpired):
                    process.wait(10)
                if process.poll() is None:
                    process.kill()
            redis.flushdb()
            redis.close()
        summary["seconds"] = round(time.monotonic() - started, 1)
        summary["max_examples"] = max_examples
        summary["seed"] = seed
        return summary


def _summary(report: Path, run: subprocess.CompletedProcess[str], min_cases: int) -> dict[str, Any]:
    if not report.exists():
        return {"cases": 0, "failures": -1, "error": (run.stdout + run.stderr)[-4000:]}
    data = json.loads(report.read_text())
    return {**_read_report(data), "exit_code": run.returncode, "tail": run.stdout[-3000:]}


def _rule_rejections(log: Path) -> dict[str, int]:
    """Schema-valid requests refused by a written rule, per operation (``bench/fuzz_hooks.py`` logs them)."""
    counts: dict[str, int] = {}
    if log.exists():
        for line in log.read_text().splitlines():
            operation = json.loads(line)["operation"]
            counts[operation] = counts.get(operation, 0) + 1
    return dict(sorted(counts.items()))


def _read_report(data: dict[str, Any]) -> dict[str, Any]:
    """Cases and failures from schemathesis's JSON run report."""
    cases = data["test_cases"]
    failed = {
        f"{f['code']} {f['title']}": {"count": f["count"], "operations": f["operations"]} for f in data["failures"]
    }
    return {
        "cases": cases["generated"],
        "failures": cases["unique_failures"] + len(data["errors"]),
        "cases_with_failures": cases["with_failures"],
        "errors": len(data["errors"]),
        "operations": data["operations"]["tested"],
        "phases": {name: phase["status"] for name, phase in data["phases"].items()},
        "failed_checks": failed,
        "schemathesis": data["schemathesis_version"],
    }


def fuzz_section(args: argparse.Namespace) -> dict[str, Any]:
    """``bench/faults.py``'s section (append it to its ``SECTIONS``): the schemathesis figures of its line.
    Reads ``args.fuzz_max_examples`` and ``args.fuzz_seed`` when the caller's parser has them."""
    summary = run_fuzz(getattr(args, "fuzz_max_examples", 5), getattr(args, "fuzz_seed", 0))
    return {
        "schemathesis_cases": summary["cases"],
        "schemathesis_failures": summary["failures"],
        "schemathesis_failed_checks": summary.get("failed_checks", {}),
        "schemathesis_rule_rejections": summary.get("rule_rejections", {}),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--max-examples", type=int, default=40, help="schemathesis cases per operation and phase")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--min-cases", type=int, default=1000)
    parser.add_argument("--keep", type=Path, default=None, help="keep the API log and the report in this folder")
    args = parser.parse_args()
    if args.keep:
        args.keep.mkdir(parents=True, exist_ok=True)
    summary = run_fuzz(args.max_examples, args.seed, args.workers, args.min_cases, args.keep)
    tail = summary.pop("tail", "")
    print(tail, file=sys.stderr)
    print(json.dumps(summary))
    sys.exit(0 if summary["failures"] == 0 and summary["cases"] >= args.min_cases else 1)


if __name__ == "__main__":
    main()
