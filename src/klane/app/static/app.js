// klane app: browse frames, look at BEV / camera / 3D, calibrate, annotate conditions, label lanes, edit the
// description file, run models, explain. State, the frame list, loading a frame, unsaved-edit guards, wiring.
import { bevOptions, buildLegends, drawBev, drawCamera, laneSets } from "./draw.js";
import { buildCalibForm, buildCondForm, calibDefault, calibDirty, checkDescriptions, condDirty, descDirty, drawCalibCamera, loadDescriptions, resetCalib, saveCalib, saveCond, saveDescriptions } from "./forms.js";
import { bindKeys } from "./keys.js";
import { drawLabelPreview, LabelEditor } from "./label.js";
import { bindCalibLine } from "./calibline.js";
import { bindCamera, layoutLabel } from "./camera.js";
import { buildModelSelect, chooseModel, renderMetrics, requestPrediction, scoreSet } from "./models.js";
import { bindReview } from "./review.js";
import { bindTestSplit } from "./testsplit.js";
import { initMotion } from "./motion.js";
import { autoStart, bindStart, hideConflict, showConflict, startMsg } from "./start.js";
import { $, api, bevStyle, bevUrl, bootData, densify, frameRequests, html, loadImage, logAction, projectPoints, rgb, sameJSON, saveMsg, send, setHtml, status } from "./util.js";
import { batch, changed, S, view } from "./store.js";
import { applyUrlView, readUrlState, writeUrlState } from "./urlstate.js";
import { Viewer3D } from "./viewer3d.js";


// -- frame list -------------------------------------------------------------------------------------------
const PAGE = 200;
function filterQuery() {
  const f = S.filter, q = new URLSearchParams();
  if (f.split) q.set("split", f.split);
  if (f.seq) q.set("seq", f.seq);
  if (f.words.size) q.set("cond", [...f.words].join(","));
  return q;
}
function frameTitle(fr) {
  return [fr.split, fr.num_lanes !== null ? `${fr.num_lanes} lanes` : "", fr.conditions.join(", ")].filter(Boolean).join(" · ");
}
export function updateListEntry(fr) {  // the list's line and tooltip after a save changed the frame
  const i = S.list.findIndex(x => x.ts === fr.ts);
  if (i < 0) return;
  Object.assign(S.list[i], { split: fr.split, conditions: fr.conditions, num_lanes: fr.num_lanes, files: fr.files });
  const li = $("frame-list").children[i];
  if (li) { li.title = frameTitle(S.list[i]); li.querySelector(".sp").textContent = fr.split === "unlabelled" ? "·" : fr.split; }
}
export async function loadMore(prefetched) {
  if (S.loadingList) return S.loadingList;
  if (S.list.length && S.list.length >= S.total) return;
  const q = filterQuery(); q.set("offset", S.list.length); q.set("limit", PAGE);
  S.loadingList = (prefetched || api(`/api/frames?${q}`)).then(page => {
    S.total = page.total;
    const ol = $("frame-list"), start = S.list.length;
    page.frames.forEach((fr, i) => {
      S.list.push(fr);
      const li = document.createElement("li");
      li.dataset.pos = start + i; li.dataset.ts = fr.ts; li.title = frameTitle(fr);
      setHtml(li, html`${start + i}. ${fr.seq}, ${fr.ts}<span class="sp">${fr.split === "unlabelled" ? "·" : fr.split}</span>`);
      li.onclick = () => gotoPos(start + i);
      ol.appendChild(li);
    });
    $("f-count").textContent = `${S.total} frames`;
  }).finally(() => { S.loadingList = null; });
  return S.loadingList;
}
async function resetList(prefetched, ts) {  // ts: the frame to show (the URL's), else the first
  if (!confirmLeave(null)) return false;
  S.list = []; S.total = 0; S.pos = -1; $("frame-list").replaceChildren();
  await loadMore(prefetched);
  let pos = ts ? S.list.findIndex(f => f.ts === ts) : 0;
  while (pos < 0 && S.list.length < S.total) { await loadMore(); pos = S.list.findIndex(f => f.ts === ts); }
  if (pos < 0 && S.list.length) logAction(`frame ${ts} (from the URL) is not in the tree: showing the first frame`, "error");
  if (S.list.length) await gotoPos(Math.max(pos, 0), true);
  else { showNoFrame("no frame matches the filter: change the split, sequence or condition words"); $("f-count").textContent = "0 frames"; }
  return true;
}
export async function refreshFrames() {  // the descriptions changed: same filter, same frame if it still matches
  const ts = S.frame && S.frame.ts;
  S.list = []; S.total = 0; $("frame-list").replaceChildren();
  await loadMore();
  while (S.list.length < S.total && !S.list.some(f => f.ts === ts)) await loadMore();
  const pos = S.list.findIndex(f => f.ts === ts);
  if (pos >= 0) { markCurrent(pos); await loadFrame(ts, true); } else if (S.list.length) await gotoPos(0, true);
  else showNoFrame("no frame matches the filter: change the split, sequence or condition words");
}
function markCurrent(pos) {
  S.pos = pos;
  document.querySelectorAll("#frame-list li.current").forEach(li => li.classList.remove("current"));
  const li = $("frame-list").children[pos];
  if (li) { li.classList.add("current"); li.scrollIntoView({ block: "nearest" }); }
}
export async function gotoPos(pos, confirmed) {
  while (pos >= S.list.length && S.list.length < S.total) await loadMore();
  if (pos < 0 || pos >= S.list.length) return;
  if (!confirmed && !confirmLeave(S.list[pos])) return;
  markCurrent(pos);
  await loadFrame(S.list[pos].ts, false, S.list[pos].files);
}
export const next = () => gotoPos(S.pos + 1);
export const prev = () => gotoPos(S.pos - 1);

// -- unsaved edits ----------------------------------------------------------------------------------------
// What would be lost by going to frame `to` (null: any other frame). A calibration belongs to its sequence, so
// the edit goes along to frames of the same sequence.
function unsaved(to) {
  const out = [];
  // A starting point left untouched is not lost work: the frame opens with it again.
  if (S.frame && editor.isDirty() && editor.editedSinceStart()) out.push(`the label of ${S.frame.ts}`);
  if (condDirty()) out.push(`the conditions of ${S.frame.ts}`);
  if (calibDirty() && (!to || to.seq !== S.frame.seq)) out.push(`the calibration of ${S.frame.seq}`);
  return out;
}
function confirmLeave(to) {
  const lost = unsaved(to);
  return !lost.length || confirm(`Unsaved changes: ${lost.join(", ")}. Discard them?`);
}
export function updateDirty() {
  const label = !!S.frame && editor.isDirty(), calib = calibDirty(), cond = condDirty(), desc = descDirty();
  $("l-save").disabled = !label || !S.frame || !S.frame.seq; $("l-save").textContent = label ? "Save label *" : "Save label";
  $("calib-save").disabled = !calib; $("calib-reset").disabled = !calib;
  $("cond-save").disabled = !cond && !(S.cond && S.cond.is_test && !S.cond.exists);
  $("desc-save").disabled = !desc;
}
window.addEventListener("beforeunload", e => {
  if (unsaved(null).length || descDirty()) { e.preventDefault(); e.returnValue = ""; }
});

// -- loading a frame --------------------------------------------------------------------------------------
function showNoFrame(message) {  // never leave another frame's pictures on screen
  S.token++;  // a frame still loading must not replace this message
  Object.assign(S, { frame: null, label: null, cond: null, pred: null, bevImg: null, camImg: null, camPending: false, points: null, pointsTs: null });
  document.querySelector("main").classList.add("no-frame");
  document.querySelector("main").classList.remove("loading");
  $("frame-error").textContent = message;
  setHtml($("frame-info"), html`<span class="problem">${message}</span>`);
  editor.setImage(null); editor.setLanes({}, []);
  changed();
}
async function loadFrame(ts, keepEdits, knownFiles) {  // knownFiles: the list's entry, so that all requests start at once
  const token = ++S.token, old = S.frame, oldCalib = S.calibEdit;
  status(`loading ${ts} ...`);
  document.querySelector("main").classList.add("loading");
  try {
    const req = (S.early && S.early.ts === ts) ? S.early : frameRequests(ts, knownFiles || (await api(`/api/frames/${ts}`)).files);
    S.early = null;
    // The camera picture is not waited for (decoding it is the slowest part): its views draw when it arrives.
    const camera = req.camera;
    const [frame, label, cond, bevImg] = await Promise.all([req.detail, req.label, req.cond, req.bev]);
    if (token !== S.token) return;
    const camImg = null;
    S.camPending = !!camera;
    if (camera) camera.then(img => { if (token === S.token) { S.camImg = img; S.camPending = false; changed(); } });
    const carry = old && oldCalib && old.seq === frame.seq && sameJSON(old.calibration, frame.calibration) &&
      !sameJSON(oldCalib, old.calibration || calibDefault());
    batch(() => {  // the views draw once, from the new frame's state
      Object.assign(S, { frame, label, cond, bevImg, camImg, pred: null, predError: null, explainQuery: null });
      if (S.pointsTs !== ts) { S.points = null; S.pointsTs = null; }
      S.calibEdit = carry || keepEdits ? oldCalib : Object.assign({}, frame.calibration || calibDefault());
      document.querySelector("main").classList.remove("no-frame", "loading");
      editor.setImage(bevImg);
      const present = Object.keys(label.polylines).map(Number);
      editor.setLanes(label.polylines, label.exists ? S.info.lane_colours.map((_, k) => k).filter(k => !present.includes(k)) : []);
      syncLaneTools(); hideConflict();
      $("label-status").textContent = labelStatus(label);
      $("label-msg").textContent = ""; $("calib-msg").textContent = "";
      autoStart(token);
      renderInfo(); buildCalibForm(); buildCondForm(); changed();
    });
    $("explain-images").replaceChildren();
    status(`${frame.seq} ${ts} (${frame.split})`);
    logAction(`frame ${frame.seq || "test"} ${ts} (${frame.split})${carry ? "; calibration edit kept" : ""}`);
    loadPoints(ts, token);
    requestPrediction(ts, token);
    performance.mark("klane:frame-shown");
  } catch (e) {
    if (token !== S.token) return;
    showNoFrame(`frame ${ts} could not be loaded: ${e.message}`);
    status(`${ts}: ${e.message}`, "error"); logAction(`frame ${ts}: ${e.message}`, "error");
  }
}
async function loadPoints(ts, token) {
  if (!S.frame.files.includes("pc")) { S.points = new Float32Array(0); S.pointsTs = ts; renderPointViews(); return; }
  if (S.pointsTs === ts) { renderPointViews(); return; }
  const res = await fetch(`/api/frames/${ts}/points.bin`);
  if (!res.ok || token !== S.token) return;
  S.points = new Float32Array(await res.arrayBuffer()); S.pointsTs = ts;
  viewer.setPoints(S.points.buffer);
  renderPointViews();
}
function renderPointViews() {  // the views that draw lidar points, once the points arrived
  if (!S.frame) return;
  if (S.view === "view" && $("t-points").checked) renderView();
  if (S.view === "calib") drawCalibCamera();
}
export function renderInfo() {
  const f = S.frame;
  const files = S.info.file_kinds.map((k, i) => html`${i ? html`<br>` : ""}<span class="${f.files.includes(k) ? "ok" : "missing"}">${f.files.includes(k) ? "✓" : "✗"} ${k}</span>`);
  const problems = (f.problems || []).map(p => html`<tr><td>problem</td><td class="problem">${p}</td></tr>`);
  setHtml($("frame-info"), html`<table>
    <tr><td>frame</td><td>${f.seq} / ${f.ts}</td></tr><tr><td>split</td><td>${f.split}</td></tr>
    <tr><td>conditions</td><td>${f.conditions.join(", ") || "-"}</td></tr>
    <tr><td>lanes</td><td>${f.num_lanes ?? "-"}</td></tr>
    <tr><td>sequence</td><td>${f.description.join(", ") || "-"}</td></tr>
    <tr><td>calib</td><td>${calibCell(f)}</td></tr>
    <tr><td>files</td><td>${files}</td></tr>${problems}</table>`);
}

function calibCell(f) {
  if (!f.calibration) return html`<span class=missing>none</span>`;
  if (f.calibration_nominal) return html`<span class="missing" id="calib-nominal" title="calib_seq.txt holds placeholder values (camera at the lidar, no rotation), as klane import-bag writes without --calib: lanes and points miss the camera image">nominal: not calibrated (Calibrate tab)</span>`;
  return "✓";
}
function labelStatus(label) {
  if (!label.exists) return `no label yet; saving writes ${label.path}`;
  return `editing ${label.path} (${label.vertices === "saved" ? "your saved vertices" : "vertices fitted to the cells"})`;
}

// -- rendering the views ----------------------------------------------------------------------------------
function renderView() {
  const opts = bevOptions();
  drawBev($("bev"), opts);
  drawCamera($("camera"), S.frame.calibration, laneSets(opts.label, opts.cls || opts.conf), $("t-style").value, $("t-points").checked);
  $("three-wrap").style.display = $("t-3d").checked ? "" : "none";
  if ($("t-3d").checked) render3D();
  renderMetrics();
}
let viewerDeferred = false;
function render3D() {
  if (!viewer.started && !viewerDeferred) {  // WebGL is set up once the first frame is on screen, not before it
    viewerDeferred = true;
    requestAnimationFrame(() => setTimeout(() => { if (S.view === "view" && $("t-3d").checked) render3D(); }, 0));
    return;
  }
  if (!viewer.ok) { $("three-wrap").querySelector(".hint3d").textContent = "WebGL is not available in this browser"; return; }
  const z = S.info.grid.road_z_m, opts = bevOptions();
  viewer.setLanes(laneSets(opts.label, opts.cls).map(l => ({ colour: l.colour, points: densify(l.points, 0.5).map(([x, y]) => [x, y, z]) })));
}
function renderLabelView() {
  editor.draw();
  if (cameraPane) cameraPane.draw();
  refreshPreview();
}
export function renderAll() {
  if (!S.frame) { renderMetrics(); return; }
  if (S.view === "view") renderView();
  if (S.view === "calib") drawCalibCamera();
  if (S.view === "cond") drawCamera($("cond-camera"), S.frame.calibration, laneSets(true, false), "line", false);
  if (S.view === "label") renderLabelView();
  if (S.view === "explain") drawBev($("explain-bev"), { label: true, query: S.explainQuery });
}

// -- labelling --------------------------------------------------------------------------------------------
// The final label and the checker follow the lanes on screen. Each request is numbered: only the answer to the
// newest one is drawn (an older request answered later used to win and show an older state). Right after a save
// they show the cells saved (the server keeps unchanged lanes' cells, which a preview of the polylines does not).
let previewTimer = null, previewSeq = 0, previewSaved = null;
window.klane = {};
function showPreview(cells, problems) {
  drawLabelPreview($("label-preview"), cells, S.info.grid, S.info.lane_colours);
  drawBev($("label-checker"), { label: true, labelAlpha: 0.6, cells });
  if (problems) $("label-problems").textContent = problems.length ? `problems: ${problems.join("; ")}` : "";
  window.klane.previewed = (window.klane.previewed || 0) + 1;
}
function refreshPreview() {
  clearTimeout(previewTimer);
  const seq = ++previewSeq, ts = S.frame && S.frame.ts;
  if (previewSaved && previewSaved.ts === ts && previewSaved.snap === editor.snapshot()) { showPreview(S.label.label); return; }
  previewSaved = null;
  previewTimer = setTimeout(async () => {
    try {
      const res = await send("POST", "/api/label/preview", { lanes: editor.lanesMetres() });
      if (seq === previewSeq) showPreview(res.label, res.problems);
    } catch (e) { if (seq === previewSeq) $("label-problems").textContent = e.message; }
  }, 120);
}
function onEditorChange(what) {
  if (what) logAction(what);
  syncLaneTools(); changed();
}
// opts.overwrite: over a label saved meanwhile (no lane is kept "unchanged": those cells are not what I loaded)
export async function saveLabel(opts) {
  const ts = S.frame.ts, overwrite = !!(opts && opts.overwrite);
  $("label-msg").textContent = "saving ..."; $("label-msg").className = "msg";
  try {
    const unchanged = overwrite ? [] : editor.unchangedLanes();
    const res = await send("PUT", `/api/frames/${ts}/label`, { lanes: editor.lanesMetres(), unchanged, base_version: S.label.version });
    const [frame, label] = await Promise.all([api(`/api/frames/${ts}`), api(`/api/frames/${ts}/label`)]);
    S.frame = frame; S.label = label;
    previewSaved = { ts, snap: editor.snapshot() };  // the preview shows the saved cells (changed() draws them)
    editor.markSaved();  // the user's own points stay; they are the saved state now
    editor.startSnap = null; startMsg(""); hideConflict();
    syncLaneTools(); renderInfo(); updateListEntry(frame); changed();
    saveMsg("label-msg", `saved ${res.written.join(" and ")} (lanes ${res.lanes.join(", ") || "none"})`, "ok");
    $("label-status").textContent = labelStatus(label);
  } catch (e) {
    saveMsg("label-msg", `label not saved: ${e.message}`, "error");
    if (e.status === 409) showConflict(`${e.message}. Your lanes are still here.`);
  }
}
function buildLaneButtons() {
  const span = $("lane-buttons"); span.replaceChildren();
  S.info.lane_colours.forEach((c, k) => {
    const group = document.createElement("span"); group.className = "lane-group";
    setHtml(group, html`<button class="lane-btn" id="lane-${k}" style="border-color:${rgb(c)}"><span class="sw" style="background:${rgb(c)}"></span>Line ${k}</button>
      <label title="this lane does not exist in the frame: left out of the label"><input type="checkbox" id="noline-${k}"> no line</label>`);
    span.appendChild(group);
    group.querySelector("button").onclick = () => selectLane(k);
    group.querySelector("input").onchange = e => editor.setNoLine(k, e.target.checked);
  });
  selectLane(2);
}
export function syncLaneTools() {
  S.info.lane_colours.forEach((_, k) => { $(`noline-${k}`).checked = editor.noLine.has(k); });
  $("l-new").classList.toggle("on", editor.mode === "new"); $("l-continue").classList.toggle("on", editor.mode === "continue");
  document.querySelectorAll(".lane-btn").forEach(b => b.classList.toggle("sel", b.id === `lane-${editor.lane}`));
}
export function selectLane(k) { editor.selectLane(k); syncLaneTools(); }
export function setMode(mode) { editor.setMode(mode); syncLaneTools(); }

// -- explain ----------------------------------------------------------------------------------------------
async function explainAt(e) {
  const cv = $("explain-bev"), b = cv.getBoundingClientRect(), grid = S.info.grid;
  const col = Math.floor((e.clientX - b.left) / b.width * grid.cols), row = Math.floor((e.clientY - b.top) / b.height * grid.rows);
  S.explainQuery = [Math.min(Math.max(row, 0), grid.rows - 1), Math.min(Math.max(col, 0), grid.cols - 1)];
  changed();
  await explain(`?row=${S.explainQuery[0]}&col=${S.explainQuery[1]}`);
}
async function explain(query) {  // query "" = the default patch (on an occluded lane if any)
  if (!S.info.models.explain) { $("explain-note").textContent = "Explain needs a network checkpoint: choose one in the model list."; return; }
  const ts = S.frame.ts, what = query ? `query cell row ${S.explainQuery[0]}, col ${S.explainQuery[1]}` : "default query";
  $("explain-note").textContent = `${what}: computing ...`;
  try {
    const res = await api(`/api/frames/${ts}/explain${query}`);
    if (!S.frame || S.frame.ts !== ts) return;
    setHtml($("explain-images"), html`${res.images.map(im => html`<figure><img src="data:image/png;base64,${im.png}"><figcaption>${im.title}</figcaption></figure>`)}`);
    $("explain-note").textContent = `${what}: ${res.images.length} pictures (click on the BEV for another query patch)`;
  } catch (err) { $("explain-note").textContent = `explain: ${err.message}`; }
}

// -- wiring -----------------------------------------------------------------------------------------------
export const editor = new LabelEditor($("label-canvas"), [], onEditorChange);
initMotion(editor);
export const cameraPane = bindCamera(editor, () => syncLaneTools(), () => { editor.fit(); changed(); });
const viewer = new Viewer3D.Viewer($("three"));

async function setBevStyle(style) {  // redraw the BEV of the frame on screen in the chosen style
  try { localStorage.setItem("klane.bevStyle", style); } catch (e) { /* private mode: this page only */ }
  $("bev-style").value = bevStyle(); buildLegends();
  if (!S.frame || !(S.frame.files.includes("bev_image") || S.frame.files.includes("pc"))) return;
  const ts = S.frame.ts, img = await loadImage(bevUrl(ts));
  if (!S.frame || S.frame.ts !== ts) return;
  S.bevImg = img; editor.setImage(img); changed();
  logAction(`BEV: ${S.info.palette.bev_styles[bevStyle()].title}`);
}
export function setView(v) {
  S.view = v; document.querySelector("main").dataset.view = v;
  document.querySelectorAll("#tabs button").forEach(b => b.classList.toggle("active", b.dataset.view === v));
  document.querySelectorAll(".view").forEach(s => s.classList.toggle("active", s.id === `view-${v}`));
  if (v === "label") layoutLabel(cameraPane);
  if (v === "label" && !editor.fittedOnce) { editor.fit(); editor.fittedOnce = true; }
  if (v === "desc" && !S.desc) loadDescriptions();
  changed();
}
function buildFilters() {
  const seqSel = $("f-seq");
  for (const s of S.info.sequences) { const o = document.createElement("option"); o.textContent = s; seqSel.appendChild(o); }
  const chips = $("f-words");
  for (const w of S.info.filter_words) {
    const chip = document.createElement("button"); chip.className = "chip"; chip.textContent = w; chip.id = `chip-${w}`;
    chip.type = "button"; chip.title = `show only ${w} frames (Tab to reach, Enter or Space to toggle)`;
    chip.onclick = async () => {
      const had = S.filter.words.has(w);
      if (had) S.filter.words.delete(w); else S.filter.words.add(w);
      if (await resetList()) { chip.classList.toggle("on", !had); chip.setAttribute("aria-pressed", String(!had)); } else if (had) S.filter.words.add(w); else S.filter.words.delete(w);
    };
    chips.appendChild(chip);
  }
  const onSelect = (el, key) => async () => {
    const old = S.filter[key]; S.filter[key] = el.value;
    if (!await resetList()) { S.filter[key] = old; el.value = old; }
  };
  $("f-split").onchange = onSelect($("f-split"), "split");
  seqSel.onchange = onSelect(seqSel, "seq");
  $("frame-list").addEventListener("scroll", e => { const ol = e.target; if (ol.scrollTop + ol.clientHeight > ol.scrollHeight - 200) loadMore(); });
}
function bindButtons() {
  document.querySelectorAll("#tabs button").forEach(b => { b.onclick = () => setView(b.dataset.view); });
  ["t-label", "t-conf", "t-cls", "t-style", "t-3d", "t-points", "o-label-style"].forEach(id => { $(id).onchange = changed; });
  ["o-label-alpha", "o-conf-alpha"].forEach(id => { $(id).oninput = changed; });
  $("c-points").onchange = () => { if (S.frame) drawCalibCamera(); };
  $("calib-save").onclick = saveCalib; $("calib-reset").onclick = resetCalib;
  $("cond-save").onclick = saveCond;
  $("desc-text").addEventListener("input", changed);
  $("desc-check").onclick = checkDescriptions; $("desc-save").onclick = saveDescriptions;
  $("desc-reload").onclick = () => { if (!descDirty() || confirm("Discard your edits of the description file?")) loadDescriptions(); };
  $("l-new").onclick = () => setMode("new"); $("l-continue").onclick = () => setMode("continue");
  $("l-undo").onclick = () => editor.undo(); $("l-redo").onclick = () => editor.redo();
  $("l-clear").onclick = () => editor.clearLane(); bindStart(); $("l-simplify").onclick = () => editor.simplifyLane(1.0); $("l-save").onclick = saveLabel;
  $("l-zoom-in").onclick = () => editor.zoomBy(1.5); $("l-zoom-out").onclick = () => editor.zoomBy(1 / 1.5); $("l-fit").onclick = () => editor.fit();
  $("v-reset").onclick = () => viewer.reset();
  $("model-select").onchange = e => chooseModel(e.target.value);
  $("bev-style").value = bevStyle(); $("bev-style").onchange = e => setBevStyle(e.target.value);
  $("score-set").onclick = scoreSet;
  $("explain-bev").addEventListener("click", explainAt);
  $("explain-default").onclick = () => { S.explainQuery = null; changed(); explain(""); };
  window.addEventListener("resize", () => { if (S.view === "label") { layoutLabel(cameraPane); editor.fit(); cameraPane.fit(); } changed(); });
}
export async function main() {
  const boot = bootData();  // info and the first page come with the page; the first frame's requests are running
  const firstPage = boot ? Promise.resolve(boot.page) : api(`/api/frames?offset=0&limit=${PAGE}`);
  S.early = window.klaneEarly;
  S.info = boot ? boot.info : await api("/api/info");
  view("panes", renderAll); view("buttons", updateDirty);  // what every change redraws
  const url = readUrlState(), keepUrl = () => writeUrlState(editor, cameraPane);
  view("url", keepUrl); editor.onView = keepUrl; cameraPane.onView = keepUrl;
  editor.colours = S.info.lane_colours; editor.configure(S.info.grid);
  viewer.setRamp(S.info.palette.lidar_ramp); viewer.setIntensityMax(S.info.grid.intensity_max);
  $("root-info").textContent = `${S.info.root} · ${S.info.frames} frames (${S.info.splits.train} train, ${S.info.splits.test} test)`;
  for (const p of S.info.problems) logAction(p, "error");
  bindButtons(); bindCalibLine(); buildLegends(); buildModelSelect(); buildLaneButtons(); buildFilters(); bindKeys();
  bindReview(); bindTestSplit();
  await resetList(firstPage, url.frame);
  applyUrlView(url, editor, cameraPane, setView);
  if (url.frame && S.frame && S.frame.ts !== url.frame) status(`frame ${url.frame} (from the URL) is not in the tree: showing the first frame`, "error");
  document.body.dataset.ready = "1";
  performance.mark("klane:ready");
}
Object.assign(window.klane, { S, editor, cameraPane, viewer, next, prev, gotoPos, loadFrame, projectPoints, setView, setBevStyle });
main().catch(e => status(`start-up failed: ${e.message}`, "error"));
