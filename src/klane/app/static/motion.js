// Ego motion in the Label tab: the accumulated BEV. With it on, the editor shows the labelling view of the frame
// and its N neighbours each side, registered into the frame by the sequence's ego motion (the server's
// /api/frames/{ts}/bev_accum.png), so far paint that a frame hits with a few rings shows as lines. The frame's
// own view stays in S.bevImg (the checker and the View tab draw it); only the editor's picture changes.
import { S, view } from "./store.js";
import { $, bevStyle, html, logAction, setHtml } from "./util.js";

const M = { on: false, n: 3, key: null, img: null };
let editor = null;

function note(text, kind) { const el = $("l-accum-msg"); el.textContent = text; el.className = `msg ${kind || ""}`; }

async function fetchImage(url) {  // [the picture, frames drawn], or an Error with the server's one-line reason
  const res = await fetch(url);
  if (!res.ok) {
    let detail = `${res.status} ${res.statusText}`;
    try { detail = (await res.json()).detail || detail; } catch (e) { /* not JSON: the status line */ }
    throw new Error(detail);
  }
  const frames = +res.headers.get("X-Frames"), src = URL.createObjectURL(await res.blob());
  return new Promise((resolve, reject) => {
    const img = new Image();
    img.onload = () => { URL.revokeObjectURL(src); resolve([img, frames]); };
    img.onerror = () => { URL.revokeObjectURL(src); reject(new Error(`cannot decode ${url}`)); };
    img.src = src;
  });
}

async function refresh() {  // a store view: after every change, the editor shows the right picture
  if (!editor) return;
  const f = S.frame;
  if (!M.on || !f) {
    if (M.img && editor.image === M.img) editor.setImage(S.bevImg);
    M.key = null; M.img = null;
    if (!M.on) note("");
    return;
  }
  const key = `${f.ts}|${M.n}|${bevStyle()}`;
  if (M.key === key) { if (M.img && editor.image !== M.img) editor.setImage(M.img); return; }
  M.key = key; M.img = null;
  note("accumulating ...");
  try {
    const [img, frames] = await fetchImage(`/api/frames/${f.ts}/bev_accum.png?n=${M.n}&style=${bevStyle()}`);
    if (M.key !== key || !M.on) return;
    M.img = img; editor.setImage(img);
    note(`${frames} frames registered by ego motion`);
  } catch (e) {
    if (M.key !== key) return;
    note(`accumulated BEV: ${e.message}`, "error");
    if (editor.image !== S.bevImg) editor.setImage(S.bevImg);
  }
}

export function setAccumulated(on) {
  M.on = !!on; $("l-accum").checked = M.on; M.key = null;
  logAction(`accumulated BEV ${M.on ? `on (${M.n} frames each side)` : "off"}`);
  refresh();
}
export const toggleAccumulated = () => setAccumulated(!M.on);

// Motion-aware propagation: what the start answer says about the ego motion and the lanes' drift, for the
// toolbar's start message (the server moved the lanes; klane.app.motion).
export function motionNote(res) {
  const drift = Object.entries(res.drift || {});
  let text = res.ego_motion ? ", moved by ego motion" : "";
  if (drift.length) {
    const lanes = drift.map(([k, v]) => `lane ${k} ${Math.abs(100 * v).toFixed(0)} cm ${v > 0 ? "left" : "right"}`);
    text += `; off the paint: ${lanes.join(", ")} (Shift + , / . moves all lanes)`;
  }
  return { text, warn: drift.length > 0 };
}

// "Move all lanes": every lane sideways by dc image pixels (4 cm each), one undo step.
export function nudgeAll(dc) {
  const ks = Object.keys(editor.lanes).filter(k => editor.lanes[k].length);
  if (!ks.length) return false;
  editor.push();
  for (const k of ks) editor.lanes[k] = editor.lanes[k].map(([c, r]) => [Math.min(Math.max(c + dc, 0), editor.cols - 0.01), r]);
  editor.changed(`all lanes: moved ${Math.abs(dc * editor.pixel * 100).toFixed(0)} cm ${dc < 0 ? "left" : "right"}`);
  return true;
}

export function initMotion(labelEditor) {
  editor = labelEditor;
  const spans = [1, 2, 3, 5, 8].map(n => html`<option value="${n}"${n === M.n ? " selected" : ""}>${n}</option>`);
  setHtml($("motion-tools"), html`<label title="b: the BEV of the neighbouring frames registered by ego motion (far paint as lines)"><input type="checkbox" id="l-accum"> accumulated</label>
    <label title="frames before and after">&plusmn;<select id="l-accum-n">${spans}</select></label> <span id="l-accum-msg" class="msg"></span>`);
  $("l-accum").addEventListener("change", e => setAccumulated(e.target.checked));
  $("l-accum-n").addEventListener("change", e => { M.n = +e.target.value; M.key = null; refresh(); });
  view("motion", refresh);
}
