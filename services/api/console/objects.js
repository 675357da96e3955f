// The console's object library: upload a mesh or point cloud, watch its import, look at what was made.
import { $, ACTIVE, api, errorText, h, listInto, when } from "./console.js";

let polling = null;

function results(o) {
  const r = o.results;
  if (!r) return [];
  const cm = (m) => (100 * m).toFixed(1);
  const sq = r.superquadric.shape;
  return [
    ["extents", `${r.extents_m.map(cm).join(" × ")} cm`],
    ["mass", `${Math.round(1000 * r.mass_kg)} g (${Math.round(r.density_kg_m3)} kg/m³)`],
    ["watertight as uploaded", r.watertight ? "yes" : "no"],
    ["repairs", r.repairs.join("; ") || "none"],
    ["collision", r.collision ? `${r.collision.parts} convex parts, ${r.collision.hull_vertices} hull vertices` : "its fitted superquadric"],
    ["superquadric", `a = ${cm(sq.a1)}, ${cm(sq.a2)}, ${cm(sq.a3)} cm; ε = ${sq.eps1.toFixed(2)}, ${sq.eps2.toFixed(2)}; RMS error ${(1000 * r.superquadric.rms_error_m).toFixed(1)} mm`],
    ["rest poses", String(r.rest_poses)],
  ];
}

function pictures(o) {
  const figure = h("figure", { class: "object-pictures" });
  api(`/objects/${o.object_id}/pictures`, { as: "blob" })
    .then((blob) => figure.append(
      h("img", { src: URL.createObjectURL(blob), alt: `${o.name}: its mesh, its collision parts and its fitted superquadric` }),
      h("figcaption", {}, "mesh · collision parts · fitted superquadric")))
    .catch(() => { /* not imported yet */ });
  return figure;
}

function objectCard(o) {
  const rows = [["id", o.object_id], ["status", o.status], ["file", `${o.filename} (${o.kind}, ${o.properties.units})`],
    ["created", when(o.created_at)], ...results(o)];
  return h("article", { class: "card" }, h("h3", {}, o.name),
    h("dl", { class: "stats" }, ...rows.flatMap(([k, v]) => [h("dt", {}, k), h("dd", k === "status" ? { class: `state state-${v}` } : {}, v)])),
    o.error ? h("p", { class: "errors" }, o.error) : null,
    o.status === "succeeded" ? pictures(o) : null);
}

/** The library's cards; polled every 2 s while an import is queued or running and the page is shown. */
export async function refreshObjects() {
  clearTimeout(polling);
  await listInto($("#objects-list"), "/objects?limit=50", objectCard, "No objects yet: upload a mesh above.");
  const busy = [...document.querySelectorAll("#objects-list .state")].some((e) => ACTIVE.has(e.textContent));
  if (busy && !$("#view-objects").hidden) polling = setTimeout(refreshObjects, 2000);
}

async function upload(event) {
  event.preventDefault();
  const form = event.target;
  const state = $("#object-form-state");
  const errors = $("#object-form-errors");
  errors.replaceChildren();
  const body = new FormData();
  for (const [name, value] of new FormData(form)) if (value !== "" && !(value instanceof File && !value.name)) body.append(name, value);
  if (!body.has("file")) { state.textContent = "Choose a file first."; return; }
  state.textContent = "Uploading…";
  try {
    const o = await api("/objects", { method: "POST", body });
    state.textContent = `${o.name} uploaded: importing (its card below follows it)`;
    form.reset();
    refreshObjects();
  } catch (err) {
    state.textContent = "Not uploaded.";
    const detail = Array.isArray(err.detail) ? err.detail.map((d) => d.msg) : [errorText(err)];
    errors.replaceChildren(...detail.map((m) => h("li", {}, m)));
  }
}

export function setUpObjects() {
  $("#object-form").addEventListener("submit", upload);
}
