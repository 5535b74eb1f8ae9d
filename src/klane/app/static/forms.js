// The editing forms: calibration (live re-projection), a test frame's conditions, the whole description file.
// Each form knows whether it holds unsaved edits (dirty), enables its Save only then, and reports beside it.
import { refreshFrames, renderInfo, updateListEntry } from "./app.js";
import { drawCamera, laneSets } from "./draw.js";
import { changed, S } from "./store.js";
import { $, api, html, sameJSON, saveMsg, send, setHtml } from "./util.js";

// The calibration a sequence without calib_seq.txt starts from: the server's one placeholder (/api/info).
export const calibDefault = () => S.info.calib_placeholder;
const CALIB_SPAN = { fx: [500, 1], fy: [500, 1], px: [300, 1], py: [300, 1], roll: [10, 0.05], pitch: [10, 0.05], yaw: [10, 0.05], x: [1, 0.005], y: [1, 0.005], z: [1, 0.005] };

// -- calibration ------------------------------------------------------------------------------------------
const calibBase = () => (S.frame && S.frame.calibration) || calibDefault();
export const calibDirty = () => !!S.frame && !!S.calibEdit && !sameJSON(S.calibEdit, Object.assign({}, calibBase()));
export function drawCalibCamera() {
  drawCamera($("calib-camera"), S.calibEdit, laneSets(true, true), "line", $("c-points").checked);
}
function calibHeading() {
  const nominal = S.frame.calibration_nominal ? " (nominal placeholder values: lanes miss the picture until calibrated)" : "";
  $("calib-seq").textContent = `${S.frame.seq}${S.frame.calibration ? nominal : " (no calib_seq.txt yet)"}`;
}
export function buildCalibForm() {
  const form = $("calib-form"); form.replaceChildren();
  calibHeading();
  for (const k of S.info.calib_fields) {
    const v = S.calibEdit[k], [span, step] = CALIB_SPAN[k], unit = S.info.calib_ranges[k].unit;
    const row = document.createElement("div"); row.className = "row";
    setHtml(row, html`<label for="calib-${k}">${k}</label><input type="range" id="calib-${k}-range" min="${v - span}" max="${v + span}" step="${step}" value="${v}"><input type="number" id="calib-${k}" step="${step}" value="${v}"><span class="unit">${unit}</span>`);
    form.appendChild(row);
    const num = row.querySelector(`#calib-${k}`), range = row.querySelector(`#calib-${k}-range`);
    const set = (val, from) => {
      const x = parseFloat(val);
      if (!Number.isFinite(x)) return;
      S.calibEdit[k] = x;
      if (from !== num) num.value = val;
      if (from !== range) range.value = val;
      changed();
    };
    num.addEventListener("input", () => set(num.value, num));
    range.addEventListener("input", () => set(range.value, range));
  }
  changed();
}
export function resetCalib() { S.calibEdit = Object.assign({}, calibBase()); buildCalibForm(); }
export async function saveCalib() {
  const values = {};
  for (const k of S.info.calib_fields) values[k] = parseFloat($(`calib-${k}`).value);
  const bad = Object.entries(values).filter(([, v]) => !Number.isFinite(v)).map(([k]) => k);
  if (bad.length) { saveMsg("calib-msg", `calibration not saved: ${bad.join(", ")} must be numbers`, "error"); return; }
  try {
    const res = await send("PUT", `/api/sequences/${S.frame.seq}/calib`, { values, base_version: S.frame.versions.calib });
    S.frame.versions.calib = res.version; S.frame.calibration = res.values; S.frame.calibration_nominal = res.nominal; S.calibEdit = Object.assign({}, res.values);
    const kept = res.backup ? `; previous file kept as ${res.backup}` : "";
    saveMsg("calib-msg", `saved ${res.written.join(", ")}${kept}`, "ok");
    changed(); renderInfo(); calibHeading();
  } catch (e) { saveMsg("calib-msg", `calibration not saved: ${e.message}`, "error"); }
}

// -- conditions -------------------------------------------------------------------------------------------
function condSelection() {
  const words = [...$("cond-form").querySelectorAll("input:checked")].map(i => i.value);
  return { words: words.sort(), lanes: $("cond-lanes") ? $("cond-lanes").value.trim() : "" };
}
export const condDirty = () => !!(S.cond && S.cond.is_test && $("cond-lanes")) &&
  !sameJSON(condSelection(), { words: [...S.cond.conditions].sort(), lanes: S.cond.num_lanes === null ? "" : String(S.cond.num_lanes) });
export function buildCondForm() {
  const form = $("cond-form"), c = S.info.conditions, cur = new Set(S.cond.conditions), test = S.cond.is_test;
  $("cond-ts").textContent = `${S.frame.seq} / ${S.frame.ts}`;
  const box = (type, name, w) => html`<label><input type="${type}" name="${name}" value="${w}" id="cond-${w}"${cur.has(w) ? html` checked` : ""}> ${w}</label>`;
  const group = (legend, type, name, words) => html`<fieldset><legend>${legend}</legend>${words.map(w => box(type, name, w))}</fieldset>`;
  setHtml(form, html`${group("time", "radio", "time", c.time)}${group("road", "radio", "road", c.road)}${group("shape", "checkbox", "", c.shape)}${group("occlusion", "radio", "occlusion", c.occ)}
    <fieldset><legend>lanes</legend><input type="number" id="cond-lanes" min="0" max="${c.max_lanes}" value="${S.cond.num_lanes ?? ""}"></fieldset>`);
  form.querySelectorAll("input").forEach(i => { i.disabled = !test; i.addEventListener("input", changed); i.addEventListener("change", changed); });
  for (const group of c.exclusive) for (const w of group) {  // the server's rule: one word of each group
    const el = $(`cond-${w}`);
    if (el && el.type === "checkbox") el.addEventListener("change", () => { if (el.checked) group.filter(o => o !== w).forEach(o => { $(`cond-${o}`).checked = false; }); });
  }
  $("cond-msg").textContent = "";
  $("cond-note").textContent = test ? (S.cond.exists ? "Saving replaces this frame's line of description_frames_test.txt only." : "This test frame has no description line yet; saving adds one.")
    : `This is ${/^[aeiou]/.test(S.frame.split) ? "an" : "a"} ${S.frame.split} frame: conditions are annotated for test frames only.`;
  changed();
}
export async function saveCond() {
  const { words, lanes } = condSelection(), max = S.info.conditions.max_lanes, n = Number(lanes);
  if (lanes === "" || !Number.isInteger(n) || n < 0 || n > max) {
    saveMsg("cond-msg", `conditions not saved: enter the number of lanes (a whole number 0..${max})`, "error"); return;
  }
  try {
    const res = await send("PUT", `/api/frames/${S.frame.ts}/conditions`, { num_lanes: n, conditions: words, base_version: S.cond.version });
    Object.assign(S.cond, { version: res.version, conditions: res.conditions, num_lanes: res.num_lanes, exists: true });
    S.frame.conditions = res.conditions; S.frame.num_lanes = res.num_lanes;
    updateListEntry(S.frame); renderInfo(); changed();
    saveMsg("cond-msg", `saved conditions of ${S.frame.ts}: ${res.num_lanes} lanes, ${res.conditions.join(", ")}`, "ok");
  } catch (e) { saveMsg("cond-msg", `conditions not saved: ${e.message}`, "error"); }
}

// -- the whole description file ---------------------------------------------------------------------------
export const descDirty = () => !!S.desc && $("desc-text").value !== S.desc.text;
function showDescProblems(problems, notes) {
  setHtml($("desc-problems"), html`${problems.map(p => html`<li>${p}</li>`)}`);
  $("desc-words").textContent = notes && notes.length ? notes.join("; ") : "";
}
export async function loadDescriptions() {
  try {
    S.desc = await api("/api/descriptions");
    $("desc-text").value = S.desc.text; $("desc-title").textContent = S.desc.path;
    showDescProblems(S.desc.problems, S.desc.notes); changed();
  } catch (e) { saveMsg("desc-msg", `cannot read the description file: ${e.message}`, "error"); }
}
export async function checkDescriptions() {
  try {
    const res = await send("POST", "/api/descriptions/check", { text: $("desc-text").value });
    showDescProblems(res.problems, res.notes);
    const msg = res.problems.length ? `${res.problems.length} bad line(s)` : `${res.lines} lines, no problem`;
    $("desc-msg").textContent = msg; $("desc-msg").className = `msg ${res.problems.length ? "error" : "ok"}`;
  } catch (e) { saveMsg("desc-msg", `check failed: ${e.message}`, "error"); }
}
export async function saveDescriptions() {
  const text = $("desc-text").value;
  try {
    const res = await send("PUT", "/api/descriptions", { text, base_version: S.desc.version });
    Object.assign(S.desc, { text, version: res.version }); showDescProblems([], []);
    const kept = res.backup ? `; previous file kept as ${res.backup}` : "";
    saveMsg("desc-msg", `saved ${res.written.join(", ")}: ${res.lines} lines, ${res.changed} frame(s) changed${kept}`, "ok");
    changed(); await refreshFrames();
  } catch (e) { saveMsg("desc-msg", `description file not saved: ${e.message}`, "error"); }
}
