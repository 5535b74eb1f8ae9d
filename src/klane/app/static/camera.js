// The Label tab's camera pane: the frame's camera picture at up to full resolution and beyond (wheel, + / -,
// 1:1, Fit; drag or Shift + arrows pan) in a pane the labeller resizes (the splitters beside and below it), with
// the lanes being edited projected through calib_seq.txt. A click adds a vertex to the selected lane through the
// calibrated ground plane: the ray through the pixel meets the road (z = grid.road_z_m, where lanes are drawn),
// giving lidar metres and so the BEV point (klane.geometry.camera.ground_points is the same rule in Python).
// Far lanes, a few pixels on the BEV, are wide on the camera: that is where they are placed.
//
// `h` cycles the polylines shown / faded / hidden, on the BEV editor and on the camera, so that the paint they
// cover shows (the editor reads editor.lineAlpha).
import { S } from "./store.js";
import { $, densify, projectPoints, rgb, rotation, status } from "./util.js";

const LINE_MODES = { shown: 1, faded: 0.25, hidden: 0 };
const NEXT_MODE = { shown: "faded", faded: "hidden", hidden: "shown" };
const SIZE_KEY = "klane.cameraPane";

// Where the ray through pixel (u, v) meets the road plane z (lidar frame): [x, y] metres, or null when the ray
// does not reach it (at or above the horizon). The inverse of util.js projectPoints on that plane.
export function groundPoint(calib, u, v, z) {
  const R = rotation(calib), t = [calib.x, calib.y, calib.z];
  const centre = [0, 1, 2].map(j => -(R[0][j] * t[0] + R[1][j] * t[1] + R[2][j] * t[2]));  // -R^T t
  const rc = [1, (calib.px - u) / calib.fx, (calib.py - v) / calib.fy];  // camera frame: x forward, y left, z up
  const ray = [0, 1, 2].map(j => R[0][j] * rc[0] + R[1][j] * rc[1] + R[2][j] * rc[2]);  // R^T rc
  const lam = (z - centre[2]) / ray[2];
  if (!Number.isFinite(lam) || lam <= 0) return null;
  return [centre[0] + lam * ray[0], centre[1] + lam * ray[1]];
}

export class CameraPane {
  constructor(canvas, editor, onEdit) {
    this.canvas = canvas; this.editor = editor; this.onEdit = onEdit;
    this.view = { s: 1, ox: 0, oy: 0 }; this.fitted = false; this.imgSize = null; this.press = null; this.hover = null;
    this.lines = "shown";
    this.bindMouse();
  }
  size() { return [this.canvas.clientWidth || this.canvas.width, this.canvas.clientHeight || this.canvas.height]; }
  imageSize() { return S.camImg ? [S.camImg.naturalWidth, S.camImg.naturalHeight] : null; }
  toImage(sx, sy) { return [(sx - this.view.ox) / this.view.s, (sy - this.view.oy) / this.view.s]; }
  toScreen([u, v]) { return [u * this.view.s + this.view.ox, v * this.view.s + this.view.oy]; }
  eventPos(e) { const b = this.canvas.getBoundingClientRect(); return [e.clientX - b.left, e.clientY - b.top]; }
  fit() {
    const im = this.imageSize();
    if (!im) return;
    const [w, h] = this.size(), s = Math.min(w / im[0], h / im[1]);
    this.view = { s, ox: (w - im[0] * s) / 2, oy: (h - im[1] * s) / 2 }; this.fitted = true; this.changedView();
  }
  zoomTo(s, sx, sy) {
    const [w, h] = this.size();
    if (sx === undefined) { sx = w / 2; sy = h / 2; }
    const [u, v] = this.toImage(sx, sy); s = Math.min(16, Math.max(0.05, s));
    this.view = { s, ox: sx - u * s, oy: sy - v * s }; this.fitted = true; this.changedView();
  }
  zoomBy(f, sx, sy) { this.zoomTo(this.view.s * f, sx, sy); }
  pan(dx, dy) { this.view.ox += dx; this.view.oy += dy; this.changedView(); }
  changedView() { this.draw(); this.onView(); }
  onView() {}  // set by the page (the URL keeps the zoom)
  setLines(mode) {
    this.lines = mode; this.editor.lineAlpha = LINE_MODES[mode]; this.editor.draw(); this.draw();
    const b = $("cam-lines"); if (b) b.textContent = `lines: ${mode}`;
  }
  cycleLines() { this.setLines(NEXT_MODE[this.lines]); status(`polylines ${this.lines} (h: shown / faded / hidden)`); }
  // A click at screen (sx, sy): the selected lane gets the BEV point under it. Returns the point in metres or null.
  clickAt(sx, sy) {
    const calib = S.frame && S.frame.calibration, ed = this.editor;
    if (!calib) { status("this sequence has no calib_seq.txt: the camera cannot place points", "error"); return null; }
    const [u, v] = this.toImage(sx, sy), im = this.imageSize();
    this.lastClick = [u, v];
    if (im && (u < 0 || v < 0 || u > im[0] || v > im[1])) return null;
    const xy = groundPoint(calib, u, v, S.info.grid.road_z_m);
    if (!xy) { status("that pixel is at or above the horizon: its ray never meets the road", "error"); return null; }
    const [c, r] = ed.fromMetres(xy);
    if (!(c >= 0 && r >= 0 && c < ed.cols && r < ed.rows)) {
      status(`x ${xy[0].toFixed(1)} m, y ${xy[1].toFixed(1)} m is outside the BEV (x 0..${ed.xMax} m, |y| <= ${ed.yMax} m)`, "error");
      return null;
    }
    ed.addPoint(ed.clickPoint(c, r));
    this.onEdit();
    return xy;
  }
  bindMouse() {
    const cv = this.canvas;
    cv.addEventListener("contextmenu", e => e.preventDefault());
    cv.addEventListener("mousedown", e => {
      if (e.button !== 0 && e.button !== 1) return;
      const p = this.eventPos(e);
      this.press = { start: p, last: p, moved: false, pan: e.button === 1 || e.shiftKey };
      e.preventDefault();
    });
    window.addEventListener("mousemove", e => {
      if (e.target === cv) { this.hover = this.eventPos(e); if (!this.press) this.drawReadout(); }
      if (!this.press) return;
      const p = this.eventPos(e), d = this.press;
      if (!d.moved && Math.hypot(p[0] - d.start[0], p[1] - d.start[1]) > 3) d.moved = true;
      if (d.moved) { this.view.ox += p[0] - d.last[0]; this.view.oy += p[1] - d.last[1]; d.last = p; this.draw(); }
    });
    window.addEventListener("mouseup", e => {
      const d = this.press; this.press = null;
      if (!d) return;
      if (d.moved) this.onView();
      else if (!d.pan && e.button === 0) this.clickAt(...this.eventPos(e));
    });
    cv.addEventListener("mouseleave", () => { this.hover = null; this.drawReadout(); });
    cv.addEventListener("wheel", e => { e.preventDefault(); this.zoomBy(Math.exp(-e.deltaY * 0.0015), ...this.eventPos(e)); }, { passive: false });
  }
  drawReadout() {  // where the pointer is on the road (metres), so far clicks can be judged before they are made
    const el = $("cam-readout");
    if (!el) return;
    const calib = S.frame && S.frame.calibration;
    if (!this.hover || !calib) { el.textContent = ""; return; }
    const [u, v] = this.toImage(...this.hover), xy = groundPoint(calib, u, v, S.info.grid.road_z_m);
    el.textContent = xy ? `road x ${xy[0].toFixed(2)} m, y ${xy[1].toFixed(2)} m` : "above the horizon";
  }
  strokeRoad(g, calib, metres, z) {  // a polyline on the road (metres), projected every 0.5 m
    g.beginPath(); let pen = false;
    for (const p of projectPoints(calib, densify(metres, 0.5).map(([x, y]) => [x, y, z]))) {
      if (!p) { pen = false; continue; }
      const [x, y] = this.toScreen(p);
      if (pen) g.lineTo(x, y); else g.moveTo(x, y);
      pen = true;
    }
    g.stroke();
  }
  draw() {
    const cv = this.canvas;
    if (!cv.getClientRects().length) return;  // the Label tab is hidden
    const [w, h] = this.size();
    if (cv.width !== w || cv.height !== h) { cv.width = w; cv.height = h; }
    const im = this.imageSize();
    if (im && (!this.fitted || !this.imgSize || im[0] !== this.imgSize[0] || im[1] !== this.imgSize[1])) {
      const first = !this.imgSize;  // a zoom restored from the URL is kept for the first picture, not for another size
      this.imgSize = im;
      if (!this.fitted || !first) { this.fit(); return; }
    }
    const g = cv.getContext("2d"), { s, ox, oy } = this.view;
    g.setTransform(1, 0, 0, 1, 0, 0); g.fillStyle = "#202124"; g.fillRect(0, 0, w, h);
    if (!S.camImg) {
      g.fillStyle = "#999"; g.font = "14px sans-serif";
      g.fillText(S.camPending ? "loading the camera image ..." : "no camera image for this frame", 12, 24);
      return;
    }
    g.imageSmoothingEnabled = s < 2;
    g.drawImage(S.camImg, ox, oy, im[0] * s, im[1] * s);
    const calib = S.frame && S.frame.calibration, alpha = LINE_MODES[this.lines];
    if (!calib || !alpha) { this.drawReadout(); return; }
    const ed = this.editor, z = S.info.grid.road_z_m, colours = S.info.lane_colours;
    g.save(); g.beginPath(); g.rect(ox, oy, im[0] * s, im[1] * s); g.clip();  // lanes on the picture only
    g.globalAlpha = alpha;
    for (const [k, pts] of Object.entries(ed.lanes)) {
      if (!pts.length) continue;
      const metres = pts.map(p => ed.toMetres(p)), sel = String(k) === String(ed.lane);
      g.strokeStyle = rgb(colours[k]); g.lineWidth = sel ? 2.5 : 1.8; g.setLineDash(ed.noLine.has(+k) ? [6, 5] : []);
      this.strokeRoad(g, calib, metres, z); g.setLineDash([]);
      for (const p of projectPoints(calib, metres.map(([x, y]) => [x, y, z]))) {
        if (!p) continue;
        const [x, y] = this.toScreen(p);
        g.beginPath(); g.arc(x, y, sel ? 4 : 3, 0, 2 * Math.PI); g.fillStyle = rgb(colours[k]); g.fill();
        if (sel) { g.strokeStyle = "#fff"; g.lineWidth = 1; g.stroke(); }
      }
    }
    g.setLineDash([8, 6]); g.lineWidth = 1.5;  // the model's proposals not yet accepted, dashed as on the BEV
    for (const [k, pts] of Object.entries(ed.proposals)) {
      if (!pts.length || JSON.stringify(pts) === JSON.stringify(ed.lanes[k])) continue;
      g.strokeStyle = rgb(colours[k]); this.strokeRoad(g, calib, pts.map(p => ed.toMetres(p)), z);
    }
    g.setLineDash([]);
    g.restore();
    this.drawReadout();
  }
}

// -- the pane's size: a splitter between the BEV and the side column, one between the camera and the checker -----
function savedSize() {
  try { return JSON.parse(localStorage.getItem(SIZE_KEY)) || {}; } catch (e) { return {}; }
}
export function layoutLabel(pane) {  // the default: the BEV pane about as wide as its image, the camera above the checker
  const panes = $("label-panes"), side = $("label-side"), cam = $("label-cam");
  if (!panes || !panes.getClientRects().length) return;
  const saved = savedSize(), W = panes.clientWidth, H = panes.clientHeight;
  const bevW = saved.bev ? saved.bev * W : Math.min(Math.max(1.3 * H * 0.5, 300), 0.5 * W);
  $("label-bev-pane").style.flex = `0 0 ${Math.round(Math.min(Math.max(bevW, 200), W - 320))}px`;
  const sideW = side.clientWidth, im = pane.imageSize() || [1920, 1200];
  const camH = saved.cam ? saved.cam * H : Math.min(sideW * im[1] / im[0], 0.62 * H);
  cam.style.height = `${Math.round(Math.max(camH, 120))}px`;
}
function bindSplitter(handle, onMove) {
  handle.addEventListener("mousedown", e => {
    e.preventDefault();
    const move = ev => onMove(ev), up = () => { window.removeEventListener("mousemove", move); window.removeEventListener("mouseup", up); };
    window.addEventListener("mousemove", move); window.addEventListener("mouseup", up);
  });
}
function storeSize(key, value) {
  const saved = savedSize(); saved[key] = value;
  try { localStorage.setItem(SIZE_KEY, JSON.stringify(saved)); } catch (e) { /* private mode: this page only */ }
}

// The pane and its controls; `onEdit` runs after a click added a vertex (the page syncs its lane tools).
export function bindCamera(editor, onEdit, redraw) {
  const pane = new CameraPane($("label-camera"), editor, onEdit);
  const relayout = () => { layoutLabel(pane); redraw(); };
  bindSplitter($("label-split"), e => {
    const b = $("label-panes").getBoundingClientRect();
    storeSize("bev", Math.min(Math.max((e.clientX - b.left) / b.width, 0.1), 0.8)); relayout();
  });
  bindSplitter($("label-cam-split"), e => {
    const b = $("label-cam").getBoundingClientRect(), H = $("label-panes").clientHeight;
    storeSize("cam", Math.min(Math.max((e.clientY - b.top) / H, 0.15), 0.95)); relayout();
  });
  $("cam-in").onclick = () => pane.zoomBy(1.5); $("cam-out").onclick = () => pane.zoomBy(1 / 1.5);
  $("cam-one").onclick = () => pane.zoomTo(1); $("cam-fit").onclick = () => pane.fit();
  $("cam-lines").onclick = () => pane.cycleLines();
  return pane;
}
// Keyboard shortcuts of the pane (keys.js lists them with the others).
export function cameraShortcuts(pane, plain) {
  const step = 80;
  return [
    { keys: "h", what: "polylines shown / faded / hidden (BEV and camera), to see the paint under them", view: "label", when: e => plain(e) && e.key === "h", run: () => pane().cycleLines() },
    { keys: "+ / -", what: "zoom the camera in / out (wheel: at the pointer)", view: "label", when: e => plain(e) && ["+", "=", "-"].includes(e.key), run: e => pane().zoomBy(e.key === "-" ? 1 / 1.5 : 1.5) },
    { keys: "Shift + ← → ↑ ↓", what: "pan the camera (or drag it)", view: "label", when: e => plain(e) && e.shiftKey && e.key.startsWith("Arrow"), run: e => pane().pan(...{ ArrowLeft: [step, 0], ArrowRight: [-step, 0], ArrowUp: [0, step], ArrowDown: [0, -step] }[e.key]) },
    { keys: "F", what: "fit the camera to its pane (1:1 button: full resolution)", view: "label", when: e => plain(e) && e.key === "F", run: () => pane().fit() },
  ];
}
