"""The web console at ``/`` and the offline API docs.

The HTTP checks run on an app over a local store. The browser test drives Debian's chromium through
Playwright against the real stack as processes (the API under uvicorn, a sim worker, Redis, moto S3): it enters
a key, submits a small job through the form, sees it finish, opens its dataset and plays an episode, and keeps
a screenshot under ``$DEXFACTORY_TEST_ARTIFACTS`` (default ``tests/artifacts/``)."""

import importlib.util
import io
import os
import re
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any
from urllib.parse import urlparse

import pytest
from dexfactory.settings import Settings
from fastapi.testclient import TestClient

from services.local_stack import (
    ProcessGroup,
    api_command,
    free_port,
    settings_env,
    sim_env,
    wait_until_listening,
    worker_command,
)
from tests.services.conftest import KEYS, auth

if TYPE_CHECKING:
    from playwright.sync_api import Route

CHROMIUM = Path(os.environ.get("DEXFACTORY_CHROMIUM", "/usr/bin/chromium"))
ARTIFACTS = Path(os.environ.get("DEXFACTORY_TEST_ARTIFACTS", Path(__file__).resolve().parents[1] / "artifacts"))
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture
def local_client(tmp_path: Path) -> Iterator[TestClient]:
    """The API over a local store; these routes touch neither Redis nor a dataset."""
    from services.api.main import create_app

    settings = Settings(store_uri=str(tmp_path / "store"), api_keys={key: tenant for tenant, key in KEYS.items()})
    with TestClient(create_app(settings)) as client:
        yield client


def _assets(html: str) -> list[str]:
    return re.findall(r"""(?:src|href)\s*=\s*["']([^"']+)["']""", html)


@pytest.mark.parametrize("page", ["/docs", "/redoc", "/"])
def test_pages_reference_only_local_assets(local_client: TestClient, page: str) -> None:
    response = local_client.get(page)
    assert response.status_code == 200 and response.headers["content-type"].startswith("text/html")
    assert "default-src 'self'" in response.headers["content-security-policy"]  # the browser refuses the rest
    assets = _assets(response.text)
    assert assets, "the page loads no script or style at all?"
    for url in assets:
        parsed = urlparse(url)
        assert not parsed.scheme and not parsed.netloc, f"{page} loads {url} from elsewhere"
        if url.startswith("/") and not url.startswith("//"):
            if url.split("#")[0] in {"/docs"}:  # the console's link to the docs page
                continue
            asset = local_client.get(url)
            assert asset.status_code == 200 and asset.content, url
    if page == "/docs":
        assert "validatorUrl" in response.text  # no badge fetched from the online validator
    if page == "/redoc":
        assert "fonts.googleapis" not in response.text


def test_preview_draws_the_posted_distribution(local_client: TestClient) -> None:
    body = {"object_distribution": {"eps1": {"kind": "constant", "value": 1.0}}, "count": 4, "seed": 3}
    first = local_client.post("/previews/shapes", json=body, headers=auth())
    assert first.status_code == 200 and first.headers["content-type"] == "image/png"
    assert first.content.startswith(PNG)
    assert local_client.post("/previews/shapes", json=body, headers=auth()).content == first.content  # seeded
    other = local_client.post("/previews/shapes", json={**body, "seed": 4}, headers=auth())
    assert other.content != first.content
    bad = {"object_distribution": {"a1": {"kind": "uniform", "low": -0.1, "high": 0.05}}}
    rejected = local_client.post("/previews/shapes", json=bad, headers=auth())
    assert rejected.status_code == 422 and rejected.json()["detail"][0]["loc"] == ["body", "object_distribution"]
    assert local_client.post("/previews/shapes", json={"count": 13}, headers=auth()).status_code == 422
    assert local_client.post("/previews/shapes", json={}).status_code == 401


def test_dataset_routes_answer_404_for_what_is_not_there(local_client: TestClient) -> None:
    missing = (
        "/datasets/nope/episodes",
        "/datasets/nope/attempts",
        "/datasets/nope/content/manifest.json",
        "/evaluations/eval-0123456789ab-01234567/strips/0",
    )
    for path in missing:
        response = local_client.get(path, headers=auth())
        assert response.status_code == 404, path
    assert local_client.get("/datasets/nope/episodes").status_code == 401


# ------------------------------------------------------------------------------------------------ browser
def _browser_missing() -> str | None:
    if importlib.util.find_spec("playwright") is None:
        return "playwright is not installed (pip install playwright; no browser download needed)"
    if not CHROMIUM.exists():
        return f"no chromium at {CHROMIUM} (apt-get install chromium, as deploy/system-packages.sh does)"
    return None


def _canned() -> dict[str, dict[str, Any]]:
    curve = [{"timesteps": t, "residual_success": r, "reference_success": 0.78} for t, r in ((0, 0.7), (2048, 0.8))]
    policy = {
        "policy_id": "pol-0123456789ab-01234567", "status": "succeeded", "spec": {"total_timesteps": 2048},
        "created_at": "2026-12-18T10:00:00Z", "timesteps_done": 2048, "learning_curve": curve,
        "evaluations": [{"timesteps": 2048, "residual": {"successes": 32, "n": 40, "success_rate": 0.8},
                         "reference": {"successes": 31, "n": 40, "success_rate": 0.775}}],
    }  # fmt: skip
    bc_run = {
        "run_id": "bc-0123456789ab-01234567", "status": "running",
        "progress": {"fraction": 0.5, "epochs_done": 2, "epochs": 4, "samples_seen": 512, "samples_per_s": 400.0,
                     "train_loss": 0.25, "val_loss": 0.5, "eta_s": 90},
        "spec": {"datasets": [{"id": "console-grasps", "weight": 1}]}, "evaluations": [],
        "curves": [{"epoch": 1, "train_loss": 0.9, "val_loss": 1.0}, {"epoch": 2, "train_loss": 0.5, "val_loss": 0.7}],
    }  # fmt: skip
    evaluation = {
        "evaluation_id": "eval-0123456789ab-01234567", "status": "succeeded",
        "spec": {"policy": {"kind": "bc", "id": bc_run["run_id"]}, "domain": "heldout"},
        "progress": {"trials_done": 20, "trials_total": 20},
        "results": {
            "objects": [{"name": "orange_box", "group": "ID", "successes": 15, "trials": 20, "table": "15/20",
                         "reasons": {"slipped": 5}, "strip": "evaluations/strip.png"}],
            "groups": {"ID": {"successes": 15, "trials": 20, "table": "15/20"}}, "domain": {},
        },
    }  # fmt: skip
    return {
        "policies": {"items": [policy], "next_cursor": None},
        "bc-runs": {"items": [bc_run], "next_cursor": None},
        "evaluations": {"items": [evaluation], "next_cursor": None},
    }


CANNED = _canned()


def _png() -> bytes:
    from PIL import Image

    out = io.BytesIO()
    Image.new("RGB", (96, 32), (200, 120, 40)).save(out, format="PNG")
    return out.getvalue()


def _answer(body: dict[str, Any]) -> "Callable[[Route], None]":
    return lambda route: route.fulfill(json=body)


@pytest.fixture
def stack(settings: Settings, tmp_path: Path) -> Iterator[str]:
    """The API and one sim worker as processes over the real Redis and S3; the API's URL."""
    group = ProcessGroup(tmp_path / "state")
    env = {**settings_env(settings), **sim_env()}
    port = free_port()
    try:
        group.start("api", api_command(port), env)
        group.start("sim-worker", worker_command("sim"), env)
        wait_until_listening(port)
        yield f"http://127.0.0.1:{port}"
    finally:
        group.stop()
        assert group.running() == []


@pytest.fixture
def api_only(settings: Settings, tmp_path: Path) -> Iterator[str]:
    """The API alone as a process over the real Redis and S3 (jobs stay queued); its URL."""
    group = ProcessGroup(tmp_path / "state")
    port = free_port()
    try:
        group.start("api", api_command(port), settings_env(settings))
        wait_until_listening(port)
        yield f"http://127.0.0.1:{port}"
    finally:
        group.stop()
        assert group.running() == []


@pytest.mark.skipif(_browser_missing() is not None, reason=_browser_missing() or "")
def test_the_form_sends_numbers_as_typed(api_only: str) -> None:
    """2.9 trajectories is not rounded down to 2 (the server's 422 is shown), and a seed of 1e3 is 1000, not 1."""
    from playwright.sync_api import expect, sync_playwright

    posted: list[dict[str, Any]] = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=["--no-sandbox", "--disable-gpu"])
        try:
            page = browser.new_page()
            page.on(
                "request",
                lambda r: posted.append(r.post_data_json) if r.method == "POST" and r.url.endswith("/jobs") else None,
            )
            page.goto(api_only + "/")
            expect(page.locator("body[data-ready=true]")).to_have_count(1)
            page.get_by_label("API key").fill(KEYS["alpha"])
            page.get_by_role("button", name="Use key").click()
            page.get_by_label("Image width (px, even)").fill("64")
            page.get_by_label("Image height (px, even)").fill("64")
            page.get_by_label("Shard size").fill("2")
            page.get_by_label("Trajectories (accepted demonstrations)").fill("2.9")
            page.get_by_role("button", name="Submit job").click()
            errors = page.locator("#job-form-errors li")
            expect(errors).to_have_text(["num_trajectories: Input should be a valid integer"])
            assert posted[-1]["num_trajectories"] == 2.9

            page.get_by_label("Trajectories (accepted demonstrations)").fill("")
            page.get_by_role("button", name="Submit job").click()
            expect(errors).to_have_text(["num_trajectories: Input should be a valid integer"])
            assert posted[-1]["num_trajectories"] is None  # not the 0 Number("") would be

            page.get_by_label("Trajectories (accepted demonstrations)").fill("2.0")
            page.get_by_label("Seed", exact=True).fill("1e3")
            page.get_by_label("Dataset id (empty: named after the job)").fill("console-numbers")
            page.get_by_role("button", name="Submit job").click()
            expect(page.locator("#job-form-state")).to_contain_text("→ dataset console-numbers", timeout=10_000)
            assert (posted[-1]["num_trajectories"], posted[-1]["seed"]) == (2, 1000)
        finally:
            browser.close()


@pytest.mark.slow
@pytest.mark.skipif(_browser_missing() is not None, reason=_browser_missing() or "")
def test_console_submits_a_job_and_opens_its_dataset(stack: str) -> None:
    from playwright.sync_api import expect, sync_playwright

    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    foreign: list[str] = []
    page_errors: list[str] = []
    refused: dict[str, str] = {}
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=["--no-sandbox", "--disable-gpu"])
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.on("request", lambda r: None if r.url.startswith((stack, "blob:", "data:")) else foreign.append(r.url))
            page.on("pageerror", lambda e: page_errors.append(str(e)))
            page.on("requestfailed", lambda r: refused.update({r.url: r.failure or ""}))
            page.goto(stack + "/")
            expect(page.locator("body[data-ready=true]")).to_have_count(1)
            # The form shows the spec's defaults before anything is typed.
            expect(page.get_by_label("Trajectories (accepted demonstrations)")).to_have_value("24")
            expect(page.locator("#skill-elevation_deg-low")).to_have_value("70")

            page.get_by_label("API key").fill(KEYS["alpha"])
            page.get_by_role("button", name="Use key").click()
            expect(page.locator("#key-state")).to_have_text("key set for this tab")
            page.get_by_role("button", name="Draw shapes").click()
            expect(page.locator("#preview-state")).to_contain_text("Six draws", timeout=10_000)
            assert page.evaluate("document.querySelector('#preview-image').naturalWidth") > 0

            page.get_by_label("Image width (px, even)").fill("63")  # H.264 needs even sizes: the server says so
            page.get_by_role("button", name="Submit job").click()
            errors = page.locator("#job-form-errors li")
            expect(errors).to_have_text("render width and height must be even (H.264 video)")

            page.get_by_label("Trajectories (accepted demonstrations)").fill("2")
            page.get_by_label("Shard size").fill("2")
            page.get_by_label("Image width (px, even)").fill("64")
            page.get_by_label("Image height (px, even)").fill("64")
            page.get_by_label("Dataset id (empty: named after the job)").fill("console-grasps")
            page.get_by_label("Policy", exact=True).fill("reference")
            page.screenshot(path=str(ARTIFACTS / "console-new-job.png"), full_page=True)
            page.get_by_role("button", name="Submit job").click()

            row = page.locator("#jobs-table tbody tr[data-job]")
            expect(row).to_have_count(1, timeout=10_000)
            expect(row).to_have_attribute("data-state", "succeeded", timeout=90_000)
            expect(row).to_contain_text("2/2")
            page.screenshot(path=str(ARTIFACTS / "console-jobs.png"), full_page=True)

            row.get_by_role("link", name="Open dataset").click()
            expect(page.locator("#dataset-title")).to_have_text("Dataset console-grasps")
            expect(page.locator("#episodes-table tbody tr")).to_have_count(2)
            expect(page.locator("#success-plot svg circle")).to_have_count(2)  # both slots' accepted attempts
            expect(page.locator("#episode-frames[data-ready=true] canvas")).to_have_count(4, timeout=20_000)
            page.get_by_role("button", name="Play episode 1").click()
            expect(page.locator("#episode-video[data-episode='1']")).to_have_count(1, timeout=10_000)
            assert page.evaluate("document.querySelector('#episode-video').videoWidth") == 64
            page.screenshot(path=str(ARTIFACTS / "console-dataset.png"), full_page=True)

            # Policies, BC runs and evaluations: their records as the API answers them, canned (training
            # one takes minutes), drawn as curves and tables.
            for resource, items in CANNED.items():
                page.route(f"{stack}/{resource}?limit=50", _answer(items))
            page.get_by_role("link", name="Policies").click()
            expect(page.locator("#policies-title")).to_be_focused()
            expect(page.locator("#policies-list svg polyline")).to_have_count(2)
            expect(page.locator("#policies-list table")).to_contain_text("31/40 (77.5%)")
            page.get_by_role("link", name="BC runs").click()
            expect(page.locator("#bc-runs-list svg polyline")).to_have_count(2)
            bc_card = page.locator("#bc-runs-list")
            for shown in ("2 / 4", "400 samples/s", "train 0.250, val 0.500", "1 min 30 s"):
                expect(bc_card).to_contain_text(shown)
            strip = f"{stack}/evaluations/{CANNED['evaluations']['items'][0]['evaluation_id']}/strips/0"
            page.route(strip, lambda route: route.fulfill(body=_png(), content_type="image/png"))
            page.get_by_role("link", name="Evaluations").click()
            expect(page.get_by_alt_text("First and last frames of orange_box's first trials")).to_have_count(1)
            expect(page.locator("#evaluations-list table").first).to_contain_text("75.0%")
            expect(page.locator("#evaluations-list")).to_contain_text("slipped ×5")
            page.screenshot(path=str(ARTIFACTS / "console-evaluations.png"), full_page=True)

            # The API's docs render from local files alone (any other request lands in ``foreign``).
            page.goto(stack + "/docs")
            expect(page.locator(".swagger-ui .info .title")).to_contain_text("dexfactory", timeout=20_000)
            page.goto(stack + "/redoc")
            expect(page.locator("h1").first).to_contain_text("dexfactory", timeout=20_000)

            phone = browser.new_page(viewport={"width": 390, "height": 844}, is_mobile=True)
            phone.goto(stack + "/#jobs")
            phone.get_by_label("API key").fill(KEYS["alpha"])
            phone.get_by_label("API key").press("Enter")  # the key form submits from the keyboard
            expect(phone.locator("#jobs-table tbody tr[data-job]")).to_have_count(1)
            accepted = phone.locator("#jobs-table tbody tr[data-job] td[data-label=Accepted]")
            expect(accepted).to_have_text("2")  # the job reads as a card: each value after its column's name
            assert accepted.evaluate("td => getComputedStyle(td, '::before').content") == '"Accepted"'
            box = accepted.bounding_box()
            assert box is not None and box["x"] + box["width"] <= 390
            scroll = phone.evaluate("document.documentElement.scrollWidth")
            assert scroll <= 390, f"the page scrolls sideways on a phone ({scroll} px)"
            phone.screenshot(path=str(ARTIFACTS / "console-phone.png"), full_page=True)
        finally:
            browser.close()
    # What a page asks of elsewhere, the browser must refuse itself (the pages' Content-Security-Policy), not
    # merely fail to reach: ReDoc's bundle asks for its vendor's logo.
    allowed_out = {u for u in foreign if refused.get(u) in {"csp", "net::ERR_BLOCKED_BY_CSP"}}
    assert set(foreign) == allowed_out, f"the console asked elsewhere for {foreign}: {refused}"
    assert not page_errors, page_errors


@pytest.mark.skipif(_browser_missing() is not None, reason=_browser_missing() or "")
def test_console_uploads_a_mesh_and_shows_its_pictures(stack: str, tmp_path: Path) -> None:
    """A mesh chosen in the Objects page is uploaded, imported by the sim worker, and shown with its pictures;
    a file in the wrong units is refused with the server's words."""
    from dexfactory.objects.shapes import box_with_hole
    from playwright.sync_api import expect, sync_playwright

    mesh = box_with_hole()
    good, wrong = tmp_path / "block.stl", tmp_path / "huge.stl"
    good.write_bytes(mesh.export(file_type="stl"))
    mesh.apply_scale(1000.0)
    wrong.write_bytes(mesh.export(file_type="stl"))
    page_errors: list[str] = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=["--no-sandbox", "--disable-gpu"])
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            page.on("pageerror", lambda e: page_errors.append(str(e)))
            page.goto(stack + "/#objects")
            expect(page.locator("body[data-ready=true]")).to_have_count(1)
            page.get_by_label("API key").fill(KEYS["alpha"])
            page.get_by_role("button", name="Use key").click()
            page.get_by_label("Mesh or point cloud file").set_input_files(str(wrong))
            page.get_by_role("button", name="Upload").click()
            expect(page.locator("#object-form-errors li")).to_contain_text("did you mean units=mm?")
            page.get_by_label("Mesh or point cloud file").set_input_files(str(good))
            page.get_by_label("Density (kg/m³, optional)").fill("800")
            page.get_by_role("button", name="Upload").click()
            card = page.locator("#objects-list article", has_text="block")
            expect(card.locator(".state")).to_have_text("succeeded", timeout=60_000)
            expect(card).to_contain_text("convex parts")
            picture = card.locator("figure.object-pictures img")
            expect(picture).to_have_count(1, timeout=10_000)
            page.wait_for_function("document.querySelector('figure.object-pictures img').naturalWidth === 768")
            ARTIFACTS.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(ARTIFACTS / "console-objects.png"), full_page=True)
            assert page_errors == []
        finally:
            browser.close()
