// klane app: browse frames, look at BEV / camera / 3D, calibrate, annotate conditions, label lanes, explain.
"use strict";

const S = {
  info: null, list: [], total: 0, pos: -1, loadingList: null, filter: { split: "", seq: "", words: new Set() },
  view: "view", frame: null, label: null, pred: null, cond: null, calibEdit: null, bevImg: null, camImg: null,
  points: null, pointsTs: null, token: 0, labelDirty: false, explainQuery: null,
};
const $ = id => document.getElementById(id);
const CALIB_DEFAULT = { fx: 1000, fy: 1000, px: 960, py: 600, roll: 0, pitch: 0, yaw: 0, x: 0, y: 0, z: 0 };
const CALIB_SPAN = { fx: [500, 1], fy: [500, 1], px: [300, 1], py: [300, 1], roll: [10, 0.05], pitch: [10, 0.05], yaw: [10, 0.05], x: [1, 0.005], y: [1, 0.005], z: [1, 0.005] };

// -- helpers ----------------------------------------------------------------------------------------------
function status(msg, kind) { const f = $("status"); f.textContent = msg; f.className = kind || ""; }
async function api(path, opts) {
  const res = await fetch(path, opts);
  const text = await res.text();
  let body = null;
  try { body = text ? JSON.parse(text) : null; } catch (e) { body = { detail: text }; }
  if (!res.ok) { const err = new Error((body && body.detail) || `${res.status} ${res.statusText}`); err.status = res.status; throw err; }
  return body;
}
function send(method, path, body) {
  return api(path, { method, headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) });
}
function loadImage(src) {
  return new Promise((resolve, reject) => {
    const img = new Image(); img.onload = () => resolve(img); img.onerror = () => reject(new Error(`cannot load ${src}`)); img.src = src;
  });
}
function rgb(c, a) { return a === undefined ? `rgb(${c.join(",")})` : `rgba(${c.join(",")},${a})`; }
const fmtF1 = v => (v === null || v === undefined) ? "-" : (100 * v).toFixed(2);

// -- camera projection (klane-format.md: R = Rz(yaw) Ry(pitch) Rx(roll), p_c = R p + t) ----------------------
function rotation(calib) {
  const d = Math.PI / 180, [cr, sr] = [Math.cos(calib.roll * d), Math.sin(calib.roll * d)];
  const [cp, sp] = [Math.cos(calib.pitch * d), Math.sin(calib.pitch * d)], [cy, sy] = [Math.cos(calib.yaw * d), Math.sin(calib.yaw * d)];
  return [
    [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
    [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
    [-sp, cp * sr, cp * cr],
  ];
}
function projectPoints(calib, xyz) {  // -> [[u, v] | null]
  const R = rotation(calib), t = [calib.x, calib.y, calib.z];
  return xyz.map(([x, y, z]) => {
    const c = R.map((row, i) => row[0] * x + row[1] * y + row[2] * z + t[i]);
    if (c[0] <= 0) return null;
    return [calib.px - calib.fx * c[1] / c[0], calib.py - calib.fy * c[2] / c[0]];
  });
}
function densify(points, step) {  // polyline in metres -> points every `step` metres
  const out = [];
  for (let i = 0; i < points.length; i++) {
    const a = points[i]; out.push(a);
    if (i + 1 === points.length) break;
    const b = points[i + 1], n = Math.floor(Math.hypot(b[0] - a[0], b[1] - a[1]) / step);
    for (let k = 1; k < n; k++) out.push([a[0] + (b[0] - a[0]) * k / n, a[1] + (b[1] - a[1]) * k / n]);
  }
  return out;
}

// -- frame list -------------------------------------------------------------------------------------------
function filterQuery() {
  const f = S.filter, q = new URLSearchParams();
  if (f.split) q.set("split", f.split);
  if (f.seq) q.set("seq", f.seq);
  if (f.words.size) q.set("cond", [...f.words].join(","));
  return q;
}
async function loadMore() {
  if (S.loadingList) return S.loadingList;
  if (S.list.length && S.list.length >= S.total) return;
  const q = filterQuery(); q.set("offset", S.list.length); q.set("limit", 200);
  S.loadingList = api(`/api/frames?${q}`).then(page => {
    S.total = page.total;
    const ol = $("frame-list"), start = S.list.length;
    page.frames.forEach((fr, i) => {
      S.list.push(fr);
      const li = document.createElement("li");
      li.dataset.pos = start + i; li.dataset.ts = fr.ts;
      li.title = [fr.split, fr.num_lanes !== null ? `${fr.num_lanes} lanes` : "", fr.conditions.join(", ")].filter(Boolean).join(" · ");
      li.innerHTML = `${start + i}. ${fr.seq}, ${fr.ts}<span class="sp">${fr.split === "unlabelled" ? "·" : fr.split}</span>`;
      li.onclick = () => gotoPos(start + i);
      ol.appendChild(li);
    });
    $("f-count").textContent = `${S.total} frames`;
  }).finally(() => { S.loadingList = null; });
  return S.loadingList;
}
async function resetList() {
  S.list = []; S.total = 0; S.pos = -1; $("frame-list").innerHTML = "";
  await loadMore();
  if (S.list.length) await gotoPos(0); else { status("no frame matches the filter"); $("f-count").textContent = "0 frames"; }
}
async function gotoPos(pos) {
  while (pos >= S.list.length && S.list.length < S.total) await loadMore();
  if (pos < 0 || pos >= S.list.length) return;
  if (S.labelDirty && !confirm("Discard the unsaved label edits of this frame?")) return;
  S.pos = pos;
  document.querySelectorAll("#frame-list li.current").forEach(li => li.classList.remove("current"));
  const li = $("frame-list").children[pos];
  if (li) { li.classList.add("current"); li.scrollIntoView({ block: "nearest" }); }
  await loadFrame(S.list[pos].ts);
}
const next = () => gotoPos(S.pos + 1);
const prev = () => gotoPos(S.pos - 1);

// -- loading a frame --------------------------------------------------------------------------------------
async function loadFrame(ts) {
  const token = ++S.token;
  status(`loading ${ts} ...`);
  try {
    const frame = await api(`/api/frames/${ts}`);
    const [label, cond, bevImg, camImg] = await Promise.all([
      api(`/api/frames/${ts}/label`),
      api(`/api/frames/${ts}/conditions`),
      frame.files.includes("bev_image") || frame.files.includes("pc") ? loadImage(`/api/frames/${ts}/bev.png`) : null,
      frame.files.includes("frontal_img") ? loadImage(`/api/frames/${ts}/camera.jpg`).catch(() => null) : null,
    ]);
    if (token !== S.token) return;
    Object.assign(S, { frame, label, cond, bevImg, camImg, pred: null, labelDirty: false, explainQuery: null });
    S.calibEdit = Object.assign({}, frame.calibration || CALIB_DEFAULT);
    editor.setImage(bevImg); editor.setLanes(label.polylines); markDirty(false);
    $("label-status").textContent = label.exists ? `editing ${label.path}` : `no label yet; saving writes ${label.path}`;
    renderInfo(); buildCalibForm(); buildCondForm(); renderAll();
    $("explain-images").innerHTML = "";
    status(`${frame.seq} ${ts} (${frame.split})`);
    if (S.info.model) {
      api(`/api/frames/${ts}/prediction`).then(pred => { if (token === S.token) { S.pred = pred; renderAll(); } })
        .catch(e => { if (token === S.token) { $("metrics").textContent = `prediction: ${e.message}`; } });
    }
  } catch (e) { if (token === S.token) status(`${ts}: ${e.message}`, "error"); }
}
function renderInfo() {
  const f = S.frame, kinds = ["pc", "bev_tensor", "label", "bev_image", "bev_image_label", "frontal_img"];
  const files = kinds.map(k => `<span class="${f.files.includes(k) ? "ok" : "missing"}">${f.files.includes(k) ? "✓" : "✗"} ${k}</span>`).join("<br>");
  $("frame-info").innerHTML = `<table>
    <tr><td>frame</td><td>${f.seq} / ${f.ts}</td></tr><tr><td>split</td><td>${f.split}</td></tr>
    <tr><td>conditions</td><td>${f.conditions.join(", ") || "-"}</td></tr>
    <tr><td>lanes</td><td>${f.num_lanes ?? "-"}</td></tr>
    <tr><td>sequence</td><td>${f.description.join(", ") || "-"}</td></tr>
    <tr><td>calib</td><td>${f.calibration ? "✓" : "<span class=missing>none</span>"}</td></tr>
    <tr><td>files</td><td>${files}</td></tr></table>`;
}

// -- drawing ----------------------------------------------------------------------------------------------
function drawBev(cv, opts) {
  const g = cv.getContext("2d"), grid = S.info.grid, colours = S.info.lane_colours;
  const cw = grid.image_cols / grid.cols, ch = grid.image_rows / grid.rows;  // 4 x 8 pixels a cell
  g.imageSmoothingEnabled = false;
  g.fillStyle = "#000"; g.fillRect(0, 0, cv.width, cv.height);
  if (S.bevImg) g.drawImage(S.bevImg, 0, 0, cv.width, cv.height);
  if (opts.conf && S.pred) {
    for (let i = 0; i < S.pred.conf.length; i++) {
      const p = S.pred.conf[i] / 255;
      if (p < 0.05) continue;
      g.fillStyle = `rgba(0,230,255,${(0.15 + 0.7 * p).toFixed(3)})`;
      g.fillRect((i % grid.cols) * cw, Math.floor(i / grid.cols) * ch, cw, ch);
    }
  }
  if (opts.label && S.label && S.label.label) {
    const L = S.label.label;
    for (let r = 0; r < grid.rows; r++) for (let c = 0; c < grid.cols; c++) {
      const v = L[r * grid.label_cols + c];
      if (v < 6) { g.fillStyle = rgb(colours[v]); g.fillRect(c * cw, r * ch, cw, ch); }
    }
  }
  if (opts.cls && S.pred) {
    for (let i = 0; i < S.pred.cls.length; i++) {
      const v = S.pred.cls[i];
      if (v >= 6 || S.pred.conf[i] < 128) continue;
      const c = i % grid.cols, r = Math.floor(i / grid.cols);
      g.strokeStyle = rgb(colours[v]); g.lineWidth = 1.5; g.strokeRect(c * cw - 1, r * ch, cw + 2, ch);
    }
  }
  if (opts.query) {
    const [r, c] = opts.query; g.strokeStyle = "#fff"; g.lineWidth = 2; g.strokeRect(c * cw - 6, r * ch - 12, cw + 12, ch + 24);
  }
}
function laneSets(useLabel, usePred) {  // [{colour, points (metres), pred}]
  const out = [], colours = S.info.lane_colours;
  if (useLabel && S.label) for (const [k, pts] of Object.entries(S.label.polylines)) out.push({ colour: colours[k], points: pts, pred: false });
  if (usePred && S.pred) for (const [k, pts] of Object.entries(S.pred.polylines)) out.push({ colour: colours[k], points: pts, pred: true });
  return out;
}
function drawCamera(cv, calib, lanes, style) {
  const g = cv.getContext("2d"), z = S.info.grid.road_z_m;
  if (S.camImg && (cv.width !== S.camImg.naturalWidth || cv.height !== S.camImg.naturalHeight)) {
    cv.width = S.camImg.naturalWidth; cv.height = S.camImg.naturalHeight;
  }
  g.fillStyle = "#202124"; g.fillRect(0, 0, cv.width, cv.height);
  if (S.camImg) g.drawImage(S.camImg, 0, 0);
  else { g.fillStyle = "#777"; g.font = "40px sans-serif"; g.fillText("no camera image for this frame", 40, 70); }
  if (!calib) return;
  const lw = Math.max(2, cv.width / 320);
  for (const lane of lanes) {
    const uv = projectPoints(calib, densify(lane.points, 0.5).map(([x, y]) => [x, y, z]));
    g.strokeStyle = rgb(lane.colour); g.fillStyle = rgb(lane.colour); g.lineWidth = lane.pred ? lw * 0.8 : lw;
    if (style === "dots") {
      for (const p of uv) if (p) {
        g.beginPath(); g.arc(p[0], p[1], lw * 1.6, 0, 2 * Math.PI);
        if (lane.pred) g.stroke(); else g.fill();
      }
    } else {
      g.setLineDash(lane.pred ? [lw * 6, lw * 4] : []);
      g.beginPath(); let pen = false;
      for (const p of uv) {
        if (!p || Math.abs(p[0]) > 1e5 || Math.abs(p[1]) > 1e5) { pen = false; continue; }
        if (pen) g.lineTo(p[0], p[1]); else g.moveTo(p[0], p[1]);
        pen = true;
      }
      g.stroke(); g.setLineDash([]);
    }
  }
}
function renderView() {
  const opts = { label: $("t-label").checked, conf: $("t-conf").checked, cls: $("t-cls").checked };
  drawBev($("bev"), opts);
  drawCamera($("camera"), S.frame.calibration, laneSets(opts.label, opts.cls || opts.conf), $("t-style").value);
  $("three-wrap").style.display = $("t-3d").checked ? "" : "none";
  if ($("t-3d").checked) render3D();
  const m = $("metrics");
  if (!S.info.model) m.textContent = "no model loaded (start with --ckpt CKPT or --model heuristic for predictions and F1)";
  else if (!S.pred) m.textContent = `model ${S.info.model.name}: running ...`;
  else if (!S.pred.f1) m.textContent = `model ${S.pred.model}: frame has no label, no F1`;
  else m.innerHTML = `${S.pred.model}: conf F1 = <b id="f1-conf">${fmtF1(S.pred.f1.conf)}</b> &nbsp; cls F1 = <b id="f1-cls">${fmtF1(S.pred.f1.cls)}</b>`;
}
async function render3D() {
  if (!viewer.ok) { $("three-wrap").querySelector(".hint3d").textContent = "WebGL is not available in this browser"; return; }
  const ts = S.frame.ts, z = S.info.grid.road_z_m;
  viewer.setLanes(laneSets($("t-label").checked, $("t-cls").checked).map(l => ({ colour: l.colour, points: densify(l.points, 0.5).map(([x, y]) => [x, y, z]) })));
  if (S.pointsTs === ts || !S.frame.files.includes("pc")) { if (!S.frame.files.includes("pc")) viewer.setPoints(new ArrayBuffer(0)); return; }
  S.pointsTs = ts;
  const res = await fetch(`/api/frames/${ts}/points.bin`);
  if (!res.ok || S.frame.ts !== ts) return;
  viewer.setPoints(await res.arrayBuffer());
}
function renderAll() {
  if (!S.frame) return;
  if (S.view === "view") renderView();
  if (S.view === "calib") drawCamera($("calib-camera"), S.calibEdit, laneSets(true, true), "line");
  if (S.view === "cond") drawCamera($("cond-camera"), S.frame.calibration, laneSets(true, false), "line");
  if (S.view === "label") { editor.draw(); refreshPreview(); }
  if (S.view === "explain") drawBev($("explain-bev"), { label: true, query: S.explainQuery });
}

// -- calibration ------------------------------------------------------------------------------------------
function buildCalibForm() {
  const form = $("calib-form"); form.innerHTML = "";
  $("calib-seq").textContent = `${S.frame.seq}${S.frame.calibration ? "" : " (no calib_seq.txt yet)"}`;
  for (const k of S.info.calib_fields) {
    const v = S.calibEdit[k], [span, step] = CALIB_SPAN[k];
    const row = document.createElement("div"); row.className = "row";
    row.innerHTML = `<label for="calib-${k}">${k}</label><input type="range" id="calib-${k}-range" min="${v - span}" max="${v + span}" step="${step}" value="${v}"><input type="number" id="calib-${k}" step="${step}" value="${v}">`;
    form.appendChild(row);
    const num = row.querySelector(`#calib-${k}`), range = row.querySelector(`#calib-${k}-range`);
    const set = (val, from) => {
      S.calibEdit[k] = parseFloat(val);
      if (from !== num) num.value = val;
      if (from !== range) range.value = val;
      drawCamera($("calib-camera"), S.calibEdit, laneSets(true, true), "line");
    };
    num.addEventListener("input", () => set(num.value, num));
    range.addEventListener("input", () => set(range.value, range));
  }
}
async function saveCalib() {
  const values = {};
  for (const k of S.info.calib_fields) values[k] = parseFloat($(`calib-${k}`).value);
  try {
    const res = await send("PUT", `/api/sequences/${S.frame.seq}/calib`, { values, base_version: S.frame.versions.calib });
    S.frame.versions.calib = res.version; S.frame.calibration = res.values; S.calibEdit = Object.assign({}, res.values);
    status(`saved ${res.written.join(", ")} (previous file kept as .bak)`, "ok");
  } catch (e) { status(`calibration not saved: ${e.message}`, "error"); }
}

// -- conditions -------------------------------------------------------------------------------------------
function buildCondForm() {
  const form = $("cond-form"), c = S.info.conditions, cur = new Set(S.cond.conditions), test = S.cond.is_test;
  $("cond-ts").textContent = `${S.frame.seq} / ${S.frame.ts}`;
  const radios = (name, words) => `<fieldset><legend>${name}</legend>${words.map(w => `<label><input type="radio" name="${name}" value="${w}" id="cond-${w}" ${cur.has(w) ? "checked" : ""}> ${w}</label>`).join("")}</fieldset>`;
  form.innerHTML = radios("time", c.time) + radios("road", c.road) +
    `<fieldset><legend>shape</legend>${c.shape.map(w => `<label><input type="checkbox" value="${w}" id="cond-${w}" ${cur.has(w) ? "checked" : ""}> ${w}</label>`).join("")}</fieldset>` +
    radios("occlusion", c.occ) +
    `<fieldset><legend>lanes</legend><input type="number" id="cond-lanes" min="0" max="12" value="${S.cond.num_lanes ?? ""}"></fieldset>`;
  form.querySelectorAll("input").forEach(i => { i.disabled = !test; });
  // lightcurve and curve exclude each other
  for (const [a, b] of [["lightcurve", "curve"], ["curve", "lightcurve"]]) {
    const el = $(`cond-${a}`); if (el) el.addEventListener("change", () => { if (el.checked) $(`cond-${b}`).checked = false; });
  }
  $("cond-save").disabled = !test;
  $("cond-note").textContent = test ? (S.cond.exists ? "Saving replaces this frame's line of description_frames_test.txt only." : "This test frame has no description line yet; saving adds one.")
    : `This is a ${S.frame.split} frame: conditions are annotated for test frames only.`;
}
async function saveCond() {
  const words = [...$("cond-form").querySelectorAll("input:checked")].map(i => i.value);
  const lanes = parseInt($("cond-lanes").value, 10);
  try {
    const res = await send("PUT", `/api/frames/${S.frame.ts}/conditions`, { num_lanes: isNaN(lanes) ? -1 : lanes, conditions: words, base_version: S.cond.version });
    S.cond.version = res.version; S.cond.conditions = res.conditions; S.cond.num_lanes = res.num_lanes; S.cond.exists = true;
    S.frame.conditions = res.conditions; S.frame.num_lanes = res.num_lanes; renderInfo();
    status(`saved conditions of ${S.frame.ts}: ${res.num_lanes} lanes, ${res.conditions.join(", ")}`, "ok");
  } catch (e) { status(`conditions not saved: ${e.message}`, "error"); }
}

// -- labelling --------------------------------------------------------------------------------------------
let previewTimer = null;
function refreshPreview() {
  clearTimeout(previewTimer);
  previewTimer = setTimeout(async () => {
    try {
      const res = await send("POST", "/api/label/preview", { lanes: editor.lanesMetres() });
      editor.drawPreview(res.label, S.info.grid);
      $("label-problems").textContent = res.problems.length ? `problems: ${res.problems.join("; ")}` : "";
    } catch (e) { $("label-problems").textContent = e.message; }
  }, 150);
}
async function saveLabel() {
  const ts = S.frame.ts;
  try {
    const res = await send("PUT", `/api/frames/${ts}/label`, { lanes: editor.lanesMetres(), base_version: S.label.version });
    markDirty(false);
    const [frame, label] = await Promise.all([api(`/api/frames/${ts}`), api(`/api/frames/${ts}/label`)]);
    S.frame = frame; S.label = label; renderInfo();
    const li = $("frame-list").children[S.pos];
    if (li) li.querySelector(".sp").textContent = frame.split;
    status(`saved ${res.written.join(" and ")} (lanes ${res.lanes.join(", ") || "none"})`, "ok");
    $("label-status").textContent = `editing ${label.path}`;
  } catch (e) { status(`label not saved: ${e.message}`, "error"); }
}
function buildLaneButtons() {
  const span = $("lane-buttons"); span.innerHTML = "";
  S.info.lane_colours.forEach((c, k) => {
    const b = document.createElement("button");
    b.className = "lane-btn"; b.id = `lane-${k}`; b.textContent = `Line ${k}`;
    b.style.color = rgb(c); b.style.borderColor = rgb(c);
    b.onclick = () => selectLane(k);
    span.appendChild(b);
  });
  selectLane(2);
}
function selectLane(k) {
  editor.selectLane(k);
  document.querySelectorAll(".lane-btn").forEach(b => b.classList.toggle("sel", b.id === `lane-${k}`));
}

// -- explain ----------------------------------------------------------------------------------------------
async function explainAt(e) {
  const cv = $("explain-bev"), b = cv.getBoundingClientRect(), grid = S.info.grid;
  const col = Math.floor((e.clientX - b.left) / b.width * grid.cols), row = Math.floor((e.clientY - b.top) / b.height * grid.rows);
  S.explainQuery = [Math.min(Math.max(row, 0), grid.rows - 1), Math.min(Math.max(col, 0), grid.cols - 1)];
  renderAll();
  await explain(`?row=${S.explainQuery[0]}&col=${S.explainQuery[1]}`);
}
async function explain(query) {  // query "" = the default patch (on an occluded lane if any)
  if (!S.info.model || !S.info.model.explain) { $("explain-note").textContent = "Explain needs a network checkpoint: start the app with --ckpt CKPT."; return; }
  const ts = S.frame.ts, what = query ? `query cell row ${S.explainQuery[0]}, col ${S.explainQuery[1]}` : "default query";
  $("explain-note").textContent = `${what}: computing ...`;
  try {
    const res = await api(`/api/frames/${ts}/explain${query}`);
    if (S.frame.ts !== ts) return;
    $("explain-images").innerHTML = res.images.map(im => `<figure><img src="data:image/png;base64,${im.png}"><figcaption>${im.title}</figcaption></figure>`).join("");
    $("explain-note").textContent = `${what}: ${res.images.length} pictures (click on the BEV for another query patch)`;
  } catch (err) { $("explain-note").textContent = `explain: ${err.message}`; }
}

// -- wiring -----------------------------------------------------------------------------------------------
function markDirty(dirty) { S.labelDirty = dirty; $("l-save").textContent = dirty ? "Save label *" : "Save label"; }
const editor = new LabelEditor($("label-canvas"), $("label-preview"), [], () => { markDirty(true); if (S.view === "label") refreshPreview(); });
const viewer = new Viewer3D.Viewer($("three"));

function setView(v) {
  S.view = v;
  document.querySelectorAll("#tabs button").forEach(b => b.classList.toggle("active", b.dataset.view === v));
  document.querySelectorAll(".view").forEach(s => s.classList.toggle("active", s.id === `view-${v}`));
  if (v === "label" && !editor.fittedOnce) { editor.fit(); editor.fittedOnce = true; }
  renderAll();
}
function buildFilters() {
  const seqSel = $("f-seq");
  for (const s of S.info.sequences) { const o = document.createElement("option"); o.textContent = s; seqSel.appendChild(o); }
  const c = S.info.conditions, words = [...c.time, ...c.road, "normal", ...c.shape, ...c.occ];
  const chips = $("f-words");
  for (const w of words) {
    const chip = document.createElement("span"); chip.className = "chip"; chip.textContent = w; chip.id = `chip-${w}`;
    chip.onclick = () => { chip.classList.toggle("on"); if (S.filter.words.has(w)) S.filter.words.delete(w); else S.filter.words.add(w); resetList(); };
    chips.appendChild(chip);
  }
  $("f-split").onchange = () => { S.filter.split = $("f-split").value; resetList(); };
  seqSel.onchange = () => { S.filter.seq = seqSel.value; resetList(); };
  $("frame-list").addEventListener("scroll", e => { const ol = e.target; if (ol.scrollTop + ol.clientHeight > ol.scrollHeight - 200) loadMore(); });
}
function bindKeys() {
  document.addEventListener("keydown", e => {
    const tag = (e.target.tagName || "").toLowerCase();
    if (["input", "select", "textarea"].includes(tag) || e.altKey || e.metaKey) return;
    if (S.view === "label") {
      if (/^[0-5]$/.test(e.key)) { selectLane(+e.key); return; }
      if (e.key === "z" || e.key === "Z") { if (e.shiftKey) editor.redo(); else editor.undo(); e.preventDefault(); return; }
      if (e.key === "y") { editor.redo(); e.preventDefault(); return; }
    }
    if (e.ctrlKey) return;
    if (["ArrowRight", "ArrowDown", "j", "PageDown"].includes(e.key)) { next(); e.preventDefault(); }
    if (["ArrowLeft", "ArrowUp", "k", "PageUp"].includes(e.key)) { prev(); e.preventDefault(); }
  });
}
async function main() {
  S.info = await api("/api/info");
  editor.colours = S.info.lane_colours; editor.configure(S.info.grid);
  $("root-info").textContent = `${S.info.root} · ${S.info.frames} frames (${S.info.splits.train} train, ${S.info.splits.test} test)`;
  $("model-info").textContent = S.info.model ? `model: ${S.info.model.name}` : "no model";
  document.querySelectorAll("#tabs button").forEach(b => { b.onclick = () => setView(b.dataset.view); });
  ["t-label", "t-conf", "t-cls", "t-style", "t-3d"].forEach(id => { $(id).onchange = renderAll; });
  $("calib-save").onclick = saveCalib;
  $("calib-reset").onclick = () => { S.calibEdit = Object.assign({}, S.frame.calibration || CALIB_DEFAULT); buildCalibForm(); renderAll(); };
  $("cond-save").onclick = saveCond;
  $("l-undo").onclick = () => editor.undo(); $("l-redo").onclick = () => editor.redo();
  $("l-clear").onclick = () => editor.clearLane(); $("l-simplify").onclick = () => editor.simplifyLane(1.0); $("l-save").onclick = saveLabel;
  $("l-zoom-in").onclick = () => editor.zoomBy(1.5); $("l-zoom-out").onclick = () => editor.zoomBy(1 / 1.5); $("l-fit").onclick = () => editor.fit();
  $("explain-bev").addEventListener("click", explainAt);
  $("explain-default").onclick = () => { S.explainQuery = null; renderAll(); explain(""); };
  window.addEventListener("resize", () => { if (S.view === "label") editor.fit(); renderAll(); });
  buildLaneButtons(); buildFilters(); bindKeys();
  await resetList();
  document.body.dataset.ready = "1";
}
window.klane = { S, editor, viewer, next, prev, gotoPos, loadFrame, projectPoints, setView };
main().catch(e => status(`start-up failed: ${e.message}`, "error"));
