// dexfactory web console: plain JS, no framework, nothing fetched but this server's API.
// The job form's fields and defaults come from the API's own OpenAPI document (GenerationSpec).

const KEY_STORE = "dexfactory.apiKey";
import { refreshObjects, setUpObjects } from "./objects.js";

const VIEWS = ["new-job", "jobs", "datasets", "policies", "bc-runs", "evaluations", "objects"];
export const ACTIVE = new Set(["queued", "running"]); // dexfactory.runs.ACTIVE (tests/unit/test_runs.py checks)
const KINDS = {
  constant: ["value"],
  uniform: ["low", "high"],
  normal: ["mean", "std", "clip_low", "clip_high"],
  choice: ["values", "weights"],
};
const LABELS = {
  elevation_deg: "elevation (°)", azimuth_deg: "azimuth (°)", standoff_m: "stand-off (m)",
  a1: "a1 semi-axis x (m)", a2: "a2 semi-axis y (m)", a3: "a3 semi-axis z (m)",
  eps1: "ε1 z profile", eps2: "ε2 cross-section",
};

export const $ = (sel, root = document) => root.querySelector(sel);

/** An element: h("td", {class: "x"}, "text", child). Strings become text nodes (never HTML). */
export function h(tag, attrs = {}, ...children) {
  const el = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === undefined || v === null || v === false) continue;
    if (k.startsWith("on")) el.addEventListener(k.slice(2), v);
    else if (k === "class") el.className = v;
    else el.setAttribute(k, v === true ? "" : v);
  }
  for (const c of children.flat()) if (c !== null && c !== undefined) el.append(c instanceof Node ? c : String(c));
  return el;
}
const SVGNS = "http://www.w3.org/2000/svg";
function s(tag, attrs = {}, ...children) {
  const el = document.createElementNS(SVGNS, tag);
  for (const [k, v] of Object.entries(attrs)) el.setAttribute(k, v);
  for (const c of children) el.append(c instanceof Node ? c : String(c));
  return el;
}

// ---------------------------------------------------------------------------------------------- API
const key = () => sessionStorage.getItem(KEY_STORE) || "";

class ApiError extends Error {
  constructor(status, detail) {
    super(typeof detail === "string" ? detail : JSON.stringify(detail));
    this.status = status;
    this.detail = detail;
  }
}

export async function api(path, { method = "GET", body, headers = {}, as = "json" } = {}) {
  if (!key()) throw new ApiError(401, "enter an API key first");
  const init = { method, headers: { Authorization: `Bearer ${key()}`, ...headers } };
  if (body instanceof FormData) {
    init.body = body; // multipart: the browser writes its Content-Type and boundary
  } else if (body !== undefined) {
    init.body = JSON.stringify(body);
    init.headers["Content-Type"] = "application/json";
  }
  const response = await fetch(path, init);
  if (!response.ok) {
    let detail = response.statusText;
    try { detail = (await response.json()).detail ?? detail; } catch { /* not JSON */ }
    throw new ApiError(response.status, detail);
  }
  if (as === "blob") return response.blob();
  return response.json();
}

function notice(message) {
  const el = $("#notice");
  el.textContent = message || "";
  el.hidden = !message;
}

export function errorText(err) {
  if (err instanceof ApiError && Array.isArray(err.detail)) {
    return err.detail.map((d) => `${(d.loc || []).filter((x) => x !== "body").join(".")}: ${d.msg}`).join("; ");
  }
  return err.message || String(err);
}

// --------------------------------------------------------------------------------------- formatting
const pct = (x) => (x === null || x === undefined ? "–" : `${(100 * x).toFixed(1)}%`);
const num = (x, d = 3) => (typeof x === "number" ? (Number.isInteger(x) ? String(x) : x.toFixed(d)) : x ?? "–");
function duration(seconds) {
  if (seconds === null || seconds === undefined) return "–";
  if (seconds < 60) return `${Math.round(seconds)} s`;
  if (seconds < 3600) return `${Math.floor(seconds / 60)} min ${Math.round(seconds % 60)} s`;
  return `${(seconds / 3600).toFixed(1)} h`;
}
export const when = (iso) => (iso ? new Date(iso).toLocaleString() : "–");
const stateCell = (state) => h("td", { class: `state state-${state}` }, state);

// ------------------------------------------------------------------------------------ the job form
let schema = null; // OpenAPI components.schemas
let defaults = null; // GenerationSpec defaults

async function loadSchema() {
  const doc = await (await fetch("/openapi.json")).json();
  schema = doc.components.schemas;
  const props = schema.GenerationSpec.properties;
  defaults = {};
  for (const [name, prop] of Object.entries(props)) if ("default" in prop) defaults[name] = prop.default;
}

function distributionEditor(group, name, value) {
  const id = `${group}-${name}`;
  const params = h("div", { class: "params" });
  const select = h("select", { id: `${id}-kind`, name: `${id}-kind`, "data-group": group, "data-field": name },
    ...Object.keys(KINDS).map((k) => h("option", { value: k }, k)));
  const draw = (dist) => {
    params.replaceChildren();
    for (const p of KINDS[dist.kind]) {
      const list = p === "values" || p === "weights";
      const v = dist[p];
      const input = h("input", {
        id: `${id}-${p}`, name: `${id}-${p}`, "data-param": p,
        type: list ? "text" : "number", step: "any", inputmode: list ? "decimal" : undefined,
        required: p === "clip_low" || p === "clip_high" || p === "weights" ? undefined : true,
        placeholder: list ? "comma-separated" : p.startsWith("clip") ? "none" : undefined,
        value: v === undefined || v === null ? "" : Array.isArray(v) ? v.join(", ") : String(v),
      });
      params.append(h("label", { for: `${id}-${p}` }, p.replace("_", " "), input));
    }
  };
  select.value = value.kind;
  draw(value);
  select.addEventListener("change", () => {
    const current = readDistribution(group, name);
    const mid = current.value ?? current.mean ?? (current.low !== undefined ? (current.low + current.high) / 2 : 0);
    const lo = current.low ?? current.clip_low ?? mid;
    const hi = current.high ?? current.clip_high ?? mid;
    const next = { kind: select.value, value: mid, low: lo, high: hi, mean: mid, std: (hi - lo) / 4, values: [mid] };
    draw(next);
    schedulePreview();
  });
  return h("div", { class: "dist", id: `${id}` },
    h("label", { class: "name", for: `${id}-kind` }, LABELS[name] || name), select, params);
}

function readDistribution(group, name) {
  const root = $(`#${group}-${name}`);
  const dist = { kind: $(`#${group}-${name}-kind`).value };
  for (const input of root.querySelectorAll("input[data-param]")) {
    const p = input.dataset.param;
    const raw = input.value.trim();
    if (p === "values" || p === "weights") {
      if (raw) dist[p] = raw.split(/[,\s]+/).filter(Boolean).map(Number);
    } else if (raw !== "") {
      dist[p] = Number(raw);
    }
  }
  return dist;
}

function fillForm() {
  const d = defaults;
  const skill = $("#skill-fields"), object = $("#object-fields");
  skill.querySelectorAll(".dist").forEach((e) => e.remove());
  object.querySelectorAll(".dist").forEach((e) => e.remove());
  for (const [name, value] of Object.entries(d.skill_distribution)) skill.append(distributionEditor("skill", name, value));
  for (const [name, value] of Object.entries(d.object_distribution)) object.append(distributionEditor("object", name, value));
  const hands = schema.SceneConfig.properties.hand.enum;
  $("#f-hand").replaceChildren(...hands.map((x) => h("option", { value: x }, x)));
  $("#f-hand").value = d.scene.hand;
  $("#f-num_trajectories").value = d.num_trajectories;
  $("#f-shard_size").value = d.shard_size;
  $("#f-width").value = d.render.width;
  $("#f-height").value = d.render.height;
  $("#f-policy").value = d.policy;
  $("#f-seed").value = d.seed;
  $("#f-max_attempts_per_trajectory").value = d.max_attempts_per_trajectory;
  $("#f-keep_rejected").checked = !!d.keep_rejected;
  $("#f-dataset").value = "";
  $("#f-append").checked = false;
}

function objectDistribution() {
  const out = {};
  for (const name of Object.keys(defaults.object_distribution)) out[name] = readDistribution("object", name);
  return out;
}

function readSpec() {
  // A number as typed, never truncated: the server takes 16.0 or 1e3 as the integers they are and refuses
  // 2.9 with a 422 the form shows. An empty (or unreadable) field goes as null, which is refused as well.
  const int = (id) => {
    const raw = $(id).value.trim();
    return raw === "" ? null : Number(raw);
  };
  const skill = {};
  for (const name of Object.keys(defaults.skill_distribution)) skill[name] = readDistribution("skill", name);
  const spec = {
    num_trajectories: int("#f-num_trajectories"),
    shard_size: int("#f-shard_size"),
    seed: int("#f-seed"),
    max_attempts_per_trajectory: int("#f-max_attempts_per_trajectory"),
    keep_rejected: $("#f-keep_rejected").checked,
    policy: $("#f-policy").value.trim(),
    scene: { ...defaults.scene, hand: $("#f-hand").value },
    render: { ...defaults.render, width: int("#f-width"), height: int("#f-height") },
    skill_distribution: skill,
    object_distribution: objectDistribution(),
  };
  const dataset = $("#f-dataset").value.trim();
  if (dataset) spec.dataset = { id: dataset, append: $("#f-append").checked };
  return spec;
}

function showFormErrors(err) {
  const list = $("#job-form-errors");
  list.replaceChildren();
  if (err instanceof ApiError && Array.isArray(err.detail)) {
    for (const d of err.detail) {
      const where = (d.loc || []).filter((x) => x !== "body").join(".");
      const msg = String(d.msg).replace(/^Value error, /, "");
      list.append(h("li", {}, where ? `${where}: ${msg}` : msg));
    }
  } else if (err) {
    list.append(h("li", {}, errorText(err)));
  }
}

async function submitJob(event) {
  event.preventDefault();
  const button = $("#submit-job");
  const state = $("#job-form-state");
  showFormErrors(null);
  button.disabled = true;
  state.textContent = "Submitting…";
  try {
    const job = await api("/jobs", { method: "POST", body: readSpec(), headers: { "Idempotency-Key": crypto.randomUUID() } });
    state.textContent = `Queued ${job.job_id} → dataset ${job.dataset_id}`;
    location.hash = "#jobs";
  } catch (err) {
    state.textContent = `Not submitted (${err.status || "error"})`;
    showFormErrors(err);
  } finally {
    button.disabled = false;
  }
}

let previewTimer = null;
let previewUrl = null;
function schedulePreview() {
  clearTimeout(previewTimer);
  if (key()) previewTimer = setTimeout(drawPreview, 600);
}

async function drawPreview() {
  const state = $("#preview-state");
  const img = $("#preview-image");
  state.textContent = "Drawing…";
  try {
    const body = { object_distribution: objectDistribution(), count: 6, seed: Number($("#preview-seed").value) || 0 };
    const blob = await api("/previews/shapes", { method: "POST", body, as: "blob" });
    if (previewUrl) URL.revokeObjectURL(previewUrl);
    previewUrl = URL.createObjectURL(blob);
    img.src = previewUrl;
    img.alt = "Six superquadrics sampled from p(φ), each labelled with its semi-axes and exponents";
    state.textContent = "Six draws of p(φ), all at one scale (each tile is 24 cm across).";
  } catch (err) {
    state.textContent = `No preview: ${errorText(err)}`;
  }
}

// --------------------------------------------------------------------------------------------- jobs
let pollTimer = null;

async function refreshJobs() {
  clearTimeout(pollTimer);
  if (!key()) return;
  let jobs;
  try {
    jobs = (await api("/jobs?limit=50")).items;
  } catch (err) {
    notice(`Jobs: ${errorText(err)}`);
    return;
  }
  const tbody = $("#jobs-table tbody");
  tbody.replaceChildren(...jobs.map(jobRow));
  if (!jobs.length) tbody.append(h("tr", {}, h("td", { colspan: 9 }, "No jobs yet.")));
  if (jobs.some((j) => ACTIVE.has(j.state)) && currentView() === "jobs") pollTimer = setTimeout(refreshJobs, 2000);
}

function jobRow(job) {
  const p = job.progress;
  const cancel = ACTIVE.has(job.state)
    ? h("button", { type: "button", class: "secondary", onclick: () => cancelJob(job.job_id), "aria-label": `Cancel ${job.job_id}` }, "Cancel")
    : job.state === "succeeded"
      ? h("a", { href: `#datasets/${job.dataset_id}` }, "Open dataset")
      : null;
  const errors = job.errors && job.errors.length
    ? h("details", {}, h("summary", {}, `${job.errors.length} error${job.errors.length > 1 ? "s" : ""}`), h("pre", {}, job.errors.join("\n")))
    : null;
  const row = h("tr", { "data-job": job.job_id, "data-state": job.state },
    h("td", {}, h("code", {}, job.job_id)),
    stateCell(job.state),
    h("td", {}, job.dataset_id),
    h("td", {}, h("progress", { max: p.target || 1, value: p.accepted, "aria-label": `${p.accepted} of ${p.target} accepted` }),
      ` ${p.accepted}/${p.target}`),
    h("td", {}, p.attempted),
    h("td", {}, p.accepted),
    h("td", {}, pct(p.yield)),
    h("td", {}, job.state === "running" ? duration(p.eta_s) : "–"),
    h("td", {}, cancel, errors),
  );
  // Column names per cell: on a phone each row reads as a card of "name value" lines (console.css).
  const names = [...document.querySelectorAll("#jobs-table thead th")].map((th) => th.textContent);
  [...row.children].forEach((td, i) => { td.dataset.label = names[i] || ""; });
  return row;
}

async function cancelJob(jobId) {
  try {
    await api(`/jobs/${jobId}/cancel`, { method: "POST" });
  } catch (err) {
    notice(`Cancel: ${errorText(err)}`);
  }
  refreshJobs();
}

// ----------------------------------------------------------------------------------------- datasets
const videoUrls = new Map(); // dataset/path → object URL

async function refreshDatasets(open) {
  if (!key()) return;
  let items;
  try {
    items = (await api("/datasets?limit=100")).items;
  } catch (err) {
    notice(`Datasets: ${errorText(err)}`);
    return;
  }
  const tbody = $("#datasets-table tbody");
  tbody.replaceChildren(...items.map((d) => h("tr", { class: d.dataset_id === open ? "selected" : undefined },
    h("td", {}, h("a", { href: `#datasets/${d.dataset_id}` }, d.dataset_id)),
    h("td", {}, d.episodes), h("td", {}, d.frames), h("td", {}, pct(d.yield)), h("td", {}, when(d.updated_at)))));
  if (!items.length) tbody.append(h("tr", {}, h("td", { colspan: 5 }, "No datasets yet: submit a job.")));
  if (open) openDataset(open);
  else $("#dataset-detail").replaceChildren();
}

async function openDataset(id) {
  const detail = $("#dataset-detail");
  detail.replaceChildren(h("p", { class: "muted" }, `Loading ${id}…`));
  let manifest, episodes, attempts;
  try {
    [manifest, episodes, attempts] = await Promise.all([
      api(`/datasets/${id}`), api(`/datasets/${id}/episodes`), api(`/datasets/${id}/attempts`),
    ]);
  } catch (err) {
    detail.replaceChildren(h("p", { class: "errors" }, `${id}: ${errorText(err)}`));
    return;
  }
  const counts = manifest.counts || {};
  const camera = manifest.cameras[0];
  const videoKey = `observation.images.${camera}`;
  const stats = h("dl", { class: "stats" },
    ...[["kind", manifest.kind], ["episodes", counts.episodes], ["frames", manifest.info.total_frames],
      ["accepted / attempted", `${counts.accepted ?? "–"} / ${counts.attempted ?? "–"}`],
      ["yield", counts.attempted ? pct(counts.accepted / counts.attempted) : "–"], ["fps", manifest.info.fps],
      ["cameras", manifest.cameras.join(", ")], ["policies", manifest.policies.join(", ")],
      ["jobs", manifest.jobs.map((j) => j.job_id).join(", ")], ["code version", manifest.code_version],
      ["updated", when(manifest.updated_at)]]
      .flatMap(([k, v]) => [h("dt", {}, k), h("dd", {}, v ?? "–")]));
  const video = h("video", { id: "episode-video", controls: true, muted: true, playsinline: true, preload: "auto",
    "aria-label": "Episode video" });
  const videoState = h("p", { class: "muted", role: "status", "aria-live": "polite" }, "Choose an episode to play it.");
  const rows = episodes.map((e) => h("tr", {},
    h("td", {}, e.episode_index), h("td", {}, e.length),
    h("td", {}, num(e["shape.a1"]), " × ", num(e["shape.a2"]), " × ", num(e["shape.a3"])),
    h("td", {}, num(e["shape.eps1"], 2), " / ", num(e["shape.eps2"], 2)),
    h("td", {}, num(e["skill.elevation_deg"], 1), "° / ", num(e["skill.azimuth_deg"], 1), "°"),
    h("td", {}, e["verdict.reason"] ?? (e.accepted ? "ok" : "–")),
    h("td", {}, h("button", { type: "button", class: "secondary play", "data-episode": e.episode_index,
      onclick: () => playEpisode(id, e, videoKey, video, videoState) }, `Play episode ${e.episode_index}`))));
  const table = h("div", { class: "table-wrap" }, h("table", { id: "episodes-table" },
    h("caption", { class: "sr-only" }, `Episodes of ${id}`),
    h("thead", {}, h("tr", {}, ...["#", "frames", "a1 × a2 × a3 (m)", "ε1 / ε2", "elevation / azimuth", "verdict", ""]
      .map((t) => h("th", { scope: "col" }, t)))),
    h("tbody", {}, ...rows)));
  const frames = h("div", { class: "frames", id: "episode-frames" });
  detail.replaceChildren(
    h("h3", { id: "dataset-title", tabindex: "-1" }, `Dataset ${id}`),
    h("div", { class: "cards" },
      h("div", { class: "card" }, h("h3", {}, "Stats"), stats),
      h("div", { class: "card" }, h("h3", {}, "Success vs shape"), successPlot(attempts)),
      h("div", { class: "card" }, h("h3", {}, "Episode video"), video, videoState)),
    h("h3", {}, "First and last frames"), frames,
    h("h3", {}, "Episodes"), table);
  $("#dataset-title").focus();
  if (episodes.length) firstLastFrames(id, episodes.slice(0, 12), videoKey, frames, manifest.info.fps);
}

function videoPath(episode, videoKey) {
  const chunk = String(episode[`videos/${videoKey}/chunk_index`]).padStart(3, "0");
  const file = String(episode[`videos/${videoKey}/file_index`]).padStart(3, "0");
  return `videos/${videoKey}/chunk-${chunk}/file-${file}.mp4`;
}

async function videoUrl(datasetId, path) {
  const k = `${datasetId}/${path}`;
  if (!videoUrls.has(k)) {
    const blob = await api(`/datasets/${datasetId}/content/${path}`, { as: "blob" });
    videoUrls.set(k, URL.createObjectURL(new Blob([blob], { type: "video/mp4" })));
  }
  return videoUrls.get(k);
}

async function playEpisode(datasetId, episode, videoKey, video, state) {
  const from = episode[`videos/${videoKey}/from_timestamp`];
  const to = episode[`videos/${videoKey}/to_timestamp`];
  state.textContent = `Loading episode ${episode.episode_index}…`;
  try {
    const url = await videoUrl(datasetId, videoPath(episode, videoKey));
    if (video.src !== url) {
      video.src = url;
      await new Promise((ok, fail) => { video.onloadedmetadata = ok; video.onerror = () => fail(new Error("the browser cannot decode this video")); });
    }
    video.currentTime = from;
    video.ontimeupdate = () => { if (video.currentTime >= to) { video.pause(); video.currentTime = Math.max(from, to - 0.05); } };
    await video.play().catch(() => {});
    state.textContent = `Episode ${episode.episode_index}: ${from.toFixed(1)}–${to.toFixed(1)} s of ${videoPath(episode, videoKey)}`;
    video.dataset.episode = episode.episode_index;
  } catch (err) {
    state.textContent = `Cannot play: ${errorText(err)}`;
  }
}

async function firstLastFrames(datasetId, episodes, videoKey, root, fps) {
  // Decoded by the browser: a hidden video per file, seeked to each episode's first and last frame.
  const videos = new Map();
  const seek = (video, t) => new Promise((ok) => { video.onseeked = ok; video.currentTime = t; });
  try {
    for (const e of episodes) {
      const path = videoPath(e, videoKey);
      if (!videos.has(path)) {
        const video = h("video", { muted: true, preload: "auto" });
        video.src = await videoUrl(datasetId, path);
        await new Promise((ok, fail) => { video.onloadeddata = ok; video.onerror = fail; });
        videos.set(path, video);
      }
      const video = videos.get(path);
      const from = e[`videos/${videoKey}/from_timestamp`], to = e[`videos/${videoKey}/to_timestamp`];
      for (const [t, label] of [[from + 0.5 / fps, "first"], [to - 0.5 / fps, "last"]]) {
        await seek(video, t);
        const canvas = h("canvas", { width: video.videoWidth, height: video.videoHeight, role: "img",
          "aria-label": `episode ${e.episode_index}, ${label} frame` });
        canvas.getContext("2d").drawImage(video, 0, 0);
        root.append(h("figure", {}, canvas, h("figcaption", {}, `#${e.episode_index} ${label}`)));
      }
    }
    root.dataset.ready = "true";
  } catch {
    root.append(h("p", { class: "muted" }, "This browser could not decode the dataset's video."));
  }
}

function successPlot(attempts) {
  if (!attempts.length) return h("p", { class: "muted" }, "No attempts recorded.");
  const W = 320, H = 260, L = 40, B = 36, R = 10, T = 10;
  const x = (e) => L + (e / 2.05) * (W - L - R), y = (e) => H - B - (e / 2.05) * (H - B - T);
  const svg = s("svg", { class: "plot", viewBox: `0 0 ${W} ${H}`, role: "img",
    "aria-label": "Grasp outcome by shape exponents: ε1 across, ε2 up; green circles accepted, red crosses rejected" });
  svg.append(s("line", { x1: L, y1: H - B, x2: W - R, y2: H - B, stroke: "#888" }), s("line", { x1: L, y1: T, x2: L, y2: H - B, stroke: "#888" }));
  for (const t of [0, 0.5, 1, 1.5, 2]) {
    svg.append(s("text", { x: x(t), y: H - B + 14, "text-anchor": "middle" }, t), s("text", { x: L - 6, y: y(t) + 4, "text-anchor": "end" }, t));
  }
  svg.append(s("text", { x: (L + W) / 2, y: H - 4, "text-anchor": "middle" }, "ε1 (0 boxy, 2 pointed)"),
    s("text", { x: 12, y: (T + H - B) / 2, transform: `rotate(-90 12 ${(T + H - B) / 2})`, "text-anchor": "middle" }, "ε2"));
  let ok = 0;
  for (const a of attempts) {
    const cx = x(a.shape.eps1), cy = y(a.shape.eps2);
    if (a.success) {
      ok += 1;
      svg.append(s("circle", { cx, cy, r: 3.5, fill: "#1b7a3a", "fill-opacity": 0.75 }));
    } else {
      svg.append(s("path", { d: `M${cx - 3},${cy - 3}L${cx + 3},${cy + 3}M${cx - 3},${cy + 3}L${cx + 3},${cy - 3}`, stroke: "#b42318", "stroke-width": 1.6 }));
    }
  }
  const reasons = {};
  for (const a of attempts) if (!a.success) reasons[a.reason] = (reasons[a.reason] || 0) + 1;
  return h("div", { id: "success-plot" }, svg,
    h("div", { class: "legend" }, h("span", { style: "--c:#1b7a3a" }, `accepted ${ok}`), h("span", { style: "--c:#b42318" }, `rejected ${attempts.length - ok}`)),
    Object.keys(reasons).length ? h("p", { class: "muted" }, "Failures: ", Object.entries(reasons).map(([r, n]) => `${r} ×${n}`).join(", ")) : null);
}

// ------------------------------------------------------------------------------ curves and tables
const COLOURS = ["#1f5fbf", "#b42318", "#1b7a3a", "#8a5a00", "#6b3fa0", "#0f7c86"];

/** Lines of ``keys`` of ``points`` against ``xKey`` (one y axis: give keys of one scale). */
function curvePlot(points, xKey, wanted, title) {
  if (!points || !points.length) return h("p", { class: "muted" }, "No curve yet.");
  const keys = wanted.filter((k) => points.some((p) => typeof p[k] === "number"));
  if (!keys.length) return h("p", { class: "muted" }, "No curve yet.");
  const xs = points.map((p, i) => (typeof p[xKey] === "number" ? p[xKey] : i));
  const W = 480, H = 220, L = 48, B = 30, R = 10, T = 10;
  const ys = keys.flatMap((k) => points.map((p) => p[k]).filter((v) => typeof v === "number" && Number.isFinite(v)));
  const [x0, x1] = [Math.min(...xs), Math.max(...xs)];
  let [y0, y1] = [Math.min(...ys), Math.max(...ys)];
  if (y0 === y1) { y0 -= 1; y1 += 1; }
  const fx = (v) => L + ((v - x0) / (x1 - x0 || 1)) * (W - L - R), fy = (v) => H - B - ((v - y0) / (y1 - y0)) * (H - B - T);
  const svg = s("svg", { class: "plot", viewBox: `0 0 ${W} ${H}`, role: "img", "aria-label": `${title}: ${keys.join(", ")} against ${xKey}` });
  svg.append(s("line", { x1: L, y1: H - B, x2: W - R, y2: H - B, stroke: "#888" }), s("line", { x1: L, y1: T, x2: L, y2: H - B, stroke: "#888" }),
    s("text", { x: L - 4, y: fy(y1) + 4, "text-anchor": "end" }, num(y1, 3)), s("text", { x: L - 4, y: fy(y0), "text-anchor": "end" }, num(y0, 3)),
    s("text", { x: L, y: H - B + 14 }, num(x0, 0)), s("text", { x: W - R, y: H - B + 14, "text-anchor": "end" }, num(x1, 0)),
    s("text", { x: (L + W) / 2, y: H - 2, "text-anchor": "middle" }, xKey));
  keys.forEach((k, i) => {
    const d = points.map((p, j) => (typeof p[k] === "number" ? `${fx(xs[j])},${fy(p[k])}` : null)).filter(Boolean).join(" ");
    svg.append(s("polyline", { points: d, fill: "none", stroke: COLOURS[i % COLOURS.length], "stroke-width": 1.8 }));
    points.forEach((p, j) => {
      if (typeof p[k] === "number") svg.append(s("circle", { cx: fx(xs[j]), cy: fy(p[k]), r: 2.2, fill: COLOURS[i % COLOURS.length] }));
    });
  });
  return h("div", {}, svg, h("div", { class: "legend" }, ...keys.map((k, i) => h("span", { style: `--c:${COLOURS[i % COLOURS.length]}` }, k))));
}

function recordTable(rows, caption) {
  if (!rows || !rows.length) return null;
  const cols = [...new Set(rows.flatMap((r) => Object.keys(r).filter((k) => typeof r[k] !== "object" || r[k] === null)))];
  return h("div", { class: "table-wrap" }, h("table", {}, h("caption", { class: "sr-only" }, caption),
    h("thead", {}, h("tr", {}, ...cols.map((c) => h("th", { scope: "col" }, c)))),
    h("tbody", {}, ...rows.map((r) => h("tr", {}, ...cols.map((c) => h("td", {}, num(r[c]))))))));
}

export async function listInto(root, path, render, empty) {
  if (!key()) return;
  try {
    const items = (await api(path)).items;
    root.replaceChildren(items.length ? h("div", { class: "cards" }, ...items.map(render)) : h("p", { class: "muted" }, empty));
  } catch (err) {
    root.replaceChildren(h("p", { class: "errors" }, errorText(err)));
  }
}

const policyCard = (p) => h("article", { class: "card" }, h("h3", {}, p.policy_id),
  h("dl", { class: "stats" }, h("dt", {}, "status"), h("dd", { class: `state state-${p.status}` }, p.status),
    h("dt", {}, "timesteps"), h("dd", {}, `${p.timesteps_done} / ${p.spec.total_timesteps ?? "–"}`),
    h("dt", {}, "hand"), h("dd", {}, p.spec.scene?.hand ?? "–"), h("dt", {}, "created"), h("dd", {}, when(p.created_at))),
  p.error ? h("p", { class: "errors" }, p.error) : null,
  h("h4", {}, "Held-out success"), curvePlot(p.learning_curve, "timesteps", ["residual_success", "reference_success"], "held-out success"),
  h("h4", {}, "Evaluations"),
  recordTable((p.evaluations || []).map((e) => ({
    timesteps: e.timesteps,
    residual: e.residual ? `${e.residual.successes}/${e.residual.n} (${pct(e.residual.success_rate)})` : "–",
    reference: e.reference ? `${e.reference.successes}/${e.reference.n} (${pct(e.reference.success_rate)})` : "–",
  })), "evaluations during training") || h("p", { class: "muted" }, "None yet."));

function bcCard(r) {
  const p = r.progress;
  return h("article", { class: "card" }, h("h3", {}, r.run_id),
  h("dl", { class: "stats" }, h("dt", {}, "status"), h("dd", { class: `state state-${r.status}` }, r.status),
    h("dt", {}, "progress"), h("dd", {}, h("progress", { max: 1, value: p.fraction, "aria-label": `training ${pct(p.fraction)}` }), ` ${pct(p.fraction)}`),
    h("dt", {}, "epochs"), h("dd", {}, `${p.epochs_done} / ${p.epochs}`), h("dt", {}, "samples seen"), h("dd", {}, p.samples_seen),
    h("dt", {}, "rate"), h("dd", {}, p.samples_per_s == null ? "–" : `${Math.round(p.samples_per_s)} samples/s`),
    h("dt", {}, "latest losses"), h("dd", {}, p.train_loss == null ? "–" : `train ${p.train_loss.toPrecision(3)}, val ${p.val_loss == null ? "–" : p.val_loss.toPrecision(3)}`),
    h("dt", {}, "time to go"), h("dd", {}, p.eta_s == null || r.status !== "running" ? "–" : duration(p.eta_s)),
    h("dt", {}, "datasets"), h("dd", {}, (r.spec.datasets || []).map((d) => `${d.id} ×${d.weight}`).join(", ")),
    h("dt", {}, "evaluations"), h("dd", {}, (r.evaluations || []).join(", ") || "–")),
  r.error ? h("p", { class: "errors" }, r.error) : null,
  h("h4", {}, "Loss curves"), curvePlot(r.curves, "epoch", ["train_loss", "val_loss"], "loss curves"));
}

function evaluationCard(e) {
  const res = e.results;
  const groups = res ? Object.entries(res.groups).map(([g, v]) => ({ group: g, successes: v.successes, trials: v.trials, rate: v.trials ? pct(v.successes / v.trials) : "–" })) : [];
  const objects = res ? res.objects.map((o) => ({ object: o.name, group: o.group, successes: o.successes, trials: o.trials,
    rate: o.trials ? pct(o.successes / o.trials) : "–", failures: Object.entries(o.reasons || {}).map(([r, n]) => `${r} ×${n}`).join(", ") })) : [];
  return h("article", { class: "card" }, h("h3", {}, e.evaluation_id),
    h("dl", { class: "stats" }, h("dt", {}, "status"), h("dd", { class: `state state-${e.status}` }, e.status),
      h("dt", {}, "policy"), h("dd", {}, `${e.spec.policy?.kind ?? "–"} ${e.spec.policy?.id ?? ""}`),
      h("dt", {}, "domain"), h("dd", {}, e.spec.domain ?? "–"),
      h("dt", {}, "trials"), h("dd", {}, `${e.progress.trials_done} / ${e.progress.trials_total}`)),
    e.error ? h("p", { class: "errors" }, e.error) : null,
    recordTable(groups, "successes per group"), recordTable(objects, "successes per object"),
    res ? stripImages(e.evaluation_id, res.objects) : null);
}

function stripImages(evaluationId, objects) {
  const root = h("div", { class: "strips" });
  objects.forEach(async (o, i) => {
    if (!o.strip) return;
    try {
      const blob = await api(`/evaluations/${evaluationId}/strips/${i}`, { as: "blob" });
      root.append(h("figure", {}, h("img", { src: URL.createObjectURL(blob), alt: `First and last frames of ${o.name}'s first trials` }),
        h("figcaption", {}, o.name)));
    } catch { /* no strip stored */ }
  });
  return root;
}

// ------------------------------------------------------------------------------------------ routing
function currentView() {
  const v = location.hash.slice(1).split("/")[0];
  return VIEWS.includes(v) ? v : "new-job";
}

function route(event) {
  const view = currentView();
  const arg = decodeURIComponent(location.hash.slice(1).split("/").slice(1).join("/"));
  for (const section of document.querySelectorAll("[data-view]")) section.hidden = section.dataset.view !== view;
  for (const a of document.querySelectorAll("nav a")) {
    if (a.getAttribute("href") === `#${view}`) a.setAttribute("aria-current", "page");
    else a.removeAttribute("aria-current");
  }
  if (!key()) notice("Enter your API key above to use the console.");
  if (event && event.type === "hashchange" && !location.hash.includes("/")) {
    $(`[data-view="${view}"] h2`).focus(); // keyboard and screen-reader users land on the section they chose
  }
  if (view === "jobs") refreshJobs();
  if (view === "datasets") refreshDatasets(arg || null);
  if (view === "policies") listInto($("#policies-list"), "/policies?limit=50", policyCard, "No policies yet.");
  if (view === "bc-runs") listInto($("#bc-runs-list"), "/bc-runs?limit=50", bcCard, "No BC runs yet.");
  if (view === "evaluations") listInto($("#evaluations-list"), "/evaluations?limit=50", evaluationCard, "No evaluations yet.");
  if (view === "objects") refreshObjects();
}

function showKeyState() {
  $("#key-state").textContent = key() ? "key set for this tab" : "no key";
  $("#api-key").value = key() ? "••••••••" : "";
}

async function main() {
  $("#key-form").addEventListener("submit", (event) => {
    event.preventDefault();
    const value = $("#api-key").value.trim();
    if (value && value !== "••••••••") sessionStorage.setItem(KEY_STORE, value);
    showKeyState();
    notice("");
    route();
    schedulePreview();
  });
  $("#key-forget").addEventListener("click", () => { sessionStorage.removeItem(KEY_STORE); showKeyState(); route(); });
  $("#api-key").addEventListener("focus", (e) => { if (e.target.value === "••••••••") e.target.value = ""; });
  showKeyState();
  try {
    await loadSchema();
  } catch (err) {
    notice(`Cannot read the API's schema: ${errorText(err)}`);
    return;
  }
  fillForm();
  $("#job-form").addEventListener("submit", submitJob);
  setUpObjects();
  $("#reset-job").addEventListener("click", () => { fillForm(); schedulePreview(); });
  $("#object-fields").addEventListener("input", schedulePreview);
  $("#preview-button").addEventListener("click", drawPreview);
  $("#preview-seed").addEventListener("input", schedulePreview);
  window.addEventListener("hashchange", route);
  route();
  schedulePreview();
  for (const h2 of document.querySelectorAll("[data-view] h2")) h2.tabIndex = -1;
  document.body.dataset.ready = "true";
}

main();
