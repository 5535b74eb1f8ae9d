// klane app helpers: requests, messages, the action history, camera projection.

export const $ = id => document.getElementById(id);

export function status(msg, kind) { const f = $("status"); f.textContent = msg; f.className = kind || ""; }

// The action history (the published labelling tool's log): newest first, at most 300 entries.
export function logAction(text, kind) {
  const ol = $("history"), li = document.createElement("li"), t = new Date();
  const stamp = [t.getHours(), t.getMinutes(), t.getSeconds()].map(v => String(v).padStart(2, "0")).join(":");
  setHtml(li, html`<span class="t">${stamp}</span>${text}`);
  li.title = text; if (kind) li.className = kind;
  ol.insertBefore(li, ol.firstChild);
  while (ol.children.length > 300) ol.removeChild(ol.lastChild);
}
// A save's result where the user looks (beside the button), in the footer and in the history.
export function saveMsg(id, text, kind) {
  const el = $(id); el.textContent = text; el.className = `msg ${kind || ""}`;
  status(text, kind); logAction(text, kind);
}

export async function api(path, opts) {
  const res = await fetch(path, opts);
  const text = await res.text();
  let body;
  try { body = text ? JSON.parse(text) : null; } catch (e) { body = { detail: text }; }
  if (!res.ok) { const err = new Error((body && body.detail) || `${res.status} ${res.statusText}`); err.status = res.status; throw err; }
  return body;
}
export function send(method, path, body) {
  return api(path, { method, headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) });
}
export function loadImage(src) {
  return new Promise((resolve, reject) => {
    const img = new Image(); img.onload = () => resolve(img); img.onerror = () => reject(new Error(`cannot load ${src}`)); img.src = src;
  });
}
export function rgb(c, a) { return a === undefined ? `rgb(${c.join(",")})` : `rgba(${c.join(",")},${a})`; }
export const pct = v => (v === null || v === undefined) ? "-" : (100 * v).toFixed(2);

// -- the one escaping rule: markup only from html`...`, every value in it escaped ---------------------------
// A value inside html`...` is text (escaped for element content and quoted attributes) unless it is itself an
// html`...` result or a list of them; setHtml takes only such a result, so no server string reaches markup raw.
// No other file writes innerHTML (eslint's no-restricted-syntax holds that).
class SafeHtml { constructor(s) { this.s = s; } toString() { return this.s; } }
const ESCAPES = { "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" };
const escapeHtml = s => String(s).replace(/[&<>"']/g, c => ESCAPES[c]);
function htmlValue(v) {
  if (v instanceof SafeHtml) return v.s;
  if (Array.isArray(v)) return v.map(htmlValue).join("");
  return v === null || v === undefined ? "" : escapeHtml(v);
}
export function html(strings, ...values) {
  let out = strings[0];
  values.forEach((v, i) => { out += htmlValue(v) + strings[i + 1]; });
  return new SafeHtml(out);
}
export function setHtml(el, safe) {
  if (!(safe instanceof SafeHtml)) throw new TypeError("setHtml takes markup built by html`...` only");
  el.innerHTML = safe.s;
}
export const sameJSON = (a, b) => JSON.stringify(a) === JSON.stringify(b);

// -- camera projection (docs/format.md: R = Rz(yaw) Ry(pitch) Rx(roll), p_c = R p + t) ----------------------
export function rotation(calib) {
  const d = Math.PI / 180, [cr, sr] = [Math.cos(calib.roll * d), Math.sin(calib.roll * d)];
  const [cp, sp] = [Math.cos(calib.pitch * d), Math.sin(calib.pitch * d)], [cy, sy] = [Math.cos(calib.yaw * d), Math.sin(calib.yaw * d)];
  return [
    [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
    [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
    [-sp, cp * sr, cp * cr],
  ];
}
export function projectPoints(calib, xyz) {  // -> [[u, v] | null]
  const R = rotation(calib), t = [calib.x, calib.y, calib.z];
  return xyz.map(([x, y, z]) => {
    const c = R.map((row, i) => row[0] * x + row[1] * y + row[2] * z + t[i]);
    if (c[0] <= 0) return null;
    return [calib.px - calib.fx * c[1] / c[0], calib.py - calib.fy * c[2] / c[0]];
  });
}
export function densify(points, step) {  // polyline in metres -> points every `step` metres
  const out = [];
  for (let i = 0; i < points.length; i++) {
    const a = points[i]; out.push(a);
    if (i + 1 === points.length) break;
    const b = points[i + 1], n = Math.floor(Math.hypot(b[0] - a[0], b[1] - a[1]) / step);
    for (let k = 1; k < n; k++) out.push([a[0] + (b[0] - a[0]) * k / n, a[1] + (b[1] - a[1]) * k / n]);
  }
  return out;
}
// Colour of a value t in [0, 1] on a ramp of [r, g, b] stops (the palette's lidar ramp).
export function rampColour(stops, t) {
  const x = Math.min(Math.max(t, 0), 1) * (stops.length - 1), i = Math.min(Math.floor(x), stops.length - 2), f = x - i;
  return stops[i].map((v, k) => Math.round(v + (stops[i + 1][k] - v) * f));
}

// -- the first frame: its requests start while the page's scripts load --------------------------------------
// How the BEV is shown: "tool" (the published labelling tool's view, the default) or "grey" (grey levels).
export function bevStyle() {
  try { return localStorage.getItem("klane.bevStyle") === "grey" ? "grey" : "tool"; } catch (e) { return "tool"; }
}
export function bevUrl(ts) { return `/api/frames/${ts}/bev.png?style=${bevStyle()}`; }
export function frameRequests(ts, files) {  // every request of a frame, started at once
  const req = {
    ts,
    detail: api(`/api/frames/${ts}`),
    label: api(`/api/frames/${ts}/label`),
    cond: api(`/api/frames/${ts}/conditions`),
    bev: files.includes("bev_image") || files.includes("pc") ? loadImage(bevUrl(ts)) : Promise.resolve(null),
    camera: files.includes("frontal_img") ? loadImage(`/api/frames/${ts}/camera.jpg`).catch(() => null) : null,
  };
  [req.detail, req.label, req.cond, req.bev].forEach(p => p.catch(() => {}));  // awaited later; errors handled there
  return req;
}
// The server puts /api/info and the first page of the frame list into the page (<script id="klane-boot">).
export function bootData() {
  const el = document.getElementById("klane-boot");
  return el ? JSON.parse(el.textContent) : null;
}
function startFirstFrame() {
  const boot = bootData(), want = new URLSearchParams(location.hash.slice(1)).get("frame");  // the URL's frame (urlstate.js)
  const first = boot && (boot.page.frames.find(f => f.ts === want) || boot.page.frames[0]);
  return first ? frameRequests(first.ts, first.files) : null;
}
window.klaneEarly = startFirstFrame();  // this file loads in the page's head, right after the boot data
