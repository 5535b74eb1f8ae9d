// Models from the page (the published visualisation tool's "load ckpt / inference"): choose one, see its predictions,
// precision / recall / F1 (computed by the server from klane's benchmark counts) and its speed; score a filtered set.
import { setView } from "./app.js";
import { clearProposals, loadProposals } from "./start.js";
import { changed, S } from "./store.js";
import { $, api, html, logAction, pct, send, setHtml, status } from "./util.js";

export function buildModelSelect() {
  const sel = $("model-select"), m = S.info.models;
  setHtml(sel, html`<option value="">no model</option>${m.choices.map(c =>
    html`<option value="${c.id}" title="${c.path || c.kind}">${c.name}</option>`)}`);
  sel.value = m.active || "";
  sel.disabled = !m.choices.length;
  if (!m.choices.length) sel.title = "no model offered: start the app with --ckpt, --ckpt-dir or --model heuristic";
  updateModelInfo();
}
function updateModelInfo() {
  const m = S.info.models, t = m.timing;
  const load = t && t.load_ms !== null ? ` (loaded in ${(t.load_ms / 1000).toFixed(1)} s)` : "";
  $("model-info").textContent = m.active ? `${m.name}${load}` : "";
  const tab = document.querySelector("#tabs button[data-view=explain]");
  tab.disabled = !m.explain;
  tab.title = m.explain ? "block heatmaps and attention of the network" :
    "Explain needs a network checkpoint: choose one in the model list (or start the app with --ckpt CKPT)";
  if (!m.explain && S.view === "explain") setView("view");
  $("score-set").disabled = !m.active;
}
export async function chooseModel(id) {
  const sel = $("model-select");
  sel.disabled = true; status(id ? `loading model ${id} ...` : "model unloaded");
  try {
    S.info.models = await send("PUT", "/api/models/active", { id: id || null });
    logAction(id ? `model: ${S.info.models.name}${S.info.models.timing && S.info.models.timing.load_ms !== null ? ` loaded in ${(S.info.models.timing.load_ms / 1000).toFixed(1)} s` : ""}` : "model: none", "ok");
  } catch (e) {
    logAction(`model not loaded: ${e.message}`, "error"); status(`model not loaded: ${e.message}`, "error");
    S.info.models = await api("/api/models");
  }
  sel.disabled = false; sel.value = S.info.models.active || "";
  updateModelInfo(); S.pred = null; $("score-result").textContent = ""; clearProposals();
  if (S.frame) { requestPrediction(S.frame.ts, S.token); changed(); }
}
export function requestPrediction(ts, token) {
  if (!S.info.models.active) { renderMetrics(); return; }
  api(`/api/frames/${ts}/prediction`).then(pred => {
    if (token !== S.token) return;
    S.pred = pred; S.info.models.timing = pred.timing; changed();
    loadProposals(ts, token);  // the model's lanes as editable proposals (start.js)
  }).catch(e => { if (token === S.token) { S.predError = e.message; renderMetrics(); } });
}
function scoreCells(s) {
  return ["conf", "cls"].map((k, i) => html`${i ? html` &nbsp; ` : ""}${k}: P <b id="m-${k}-p">${pct(s[k].precision)}</b> R <b id="m-${k}-r">${pct(s[k].recall)}</b> F1 <b id="f1-${k}">${pct(s[k].f1)}</b>`);
}
function timingText(p) {
  const t = p.timing, now = p.time_ms === null ? "cached" : `${p.time_ms.toFixed(1)} ms`;
  const mean = t && t.mean_ms ? `; mean ${t.mean_ms.toFixed(1)} ms = ${t.fps.toFixed(1)} fps over ${t.frames} frame(s)` : "";
  return `${now}${mean}`;
}
export function renderMetrics() {
  const m = $("metrics"), active = S.info.models.active;
  if (!active) { m.textContent = "no model: choose one in the model list for predictions, precision, recall and F1"; return; }
  if (!S.pred) { m.textContent = S.predError ? `prediction: ${S.predError}` : `${S.info.models.name}: running ...`; return; }
  const p = S.pred, time = html`<span id="m-time">${timingText(p)}</span>`;
  setHtml(m, p.scores ? html`${p.model}: ${scoreCells(p.scores)} &nbsp; ${time}` : html`${p.model}: this frame has no label, no scores &nbsp; ${time}`);
}
export async function scoreSet() {
  const f = S.filter, body = { split: f.split, seq: f.seq, cond: [...f.words].join(",") }, out = $("score-result");
  const what = [f.split, f.seq, [...f.words].join("+")].filter(Boolean).join(", ") || "all frames";
  try {
    let job = await send("POST", "/api/score", body);
    out.textContent = `scoring ${what}: 0 / ${job.total} ...`;
    while (job.state === "running") {
      await new Promise(r => setTimeout(r, 250));
      job = await api("/api/score");
      out.textContent = `scoring ${what}: ${job.done} / ${job.total} ...`;
    }
    if (job.state !== "done") throw new Error(job.error || job.state);
    const r = job.result, skipped = job.skipped.length ? ` (${job.skipped.length} skipped)` : "";
    setHtml(out, html`${what}, ${r.frames} frames${skipped}: ${["conf", "cls"].map((k, i) => html`${i ? html` &nbsp; ` : ""}${k} P ${pct(r[k].precision)} R ${pct(r[k].recall)} F1 <b>${pct(r[k].f1)}</b>`)}`);
    logAction(`scored ${what}: ${r.frames} frames, conf F1 ${pct(r.conf.f1)}, cls F1 ${pct(r.cls.f1)}`, "ok");
  } catch (e) { out.textContent = `scoring failed: ${e.message}`; logAction(`scoring failed: ${e.message}`, "error"); }
}
