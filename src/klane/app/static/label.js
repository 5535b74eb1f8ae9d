// The lane labelling editor: polylines per lane id 0..5 on the 1152 x 576 BEV labelling image (4 cm pixels).
// Points are kept in continuous image coordinates (col c, row r; (0, 0) is the top-left corner) and sent as
// lidar metres: x = 46.08 - 0.04 r, y = 11.52 - 0.04 c.
//
// Modes: "continue" adds a click to the selected lane at its nearer end (or inserts it on a segment), so a lane
// never jumps back from its far end; "new" starts the selected lane afresh with the next click, then continues.
// "No line" lanes are kept in the editor but left out of the label.
//
// Only the selected lane's points are grabbed, moved or deleted: a click near another lane's point adds to the
// selected lane (switching lanes silently made the next click extend the wrong one). Lanes are selected by the
// lane buttons or keys 0-5.
//
// Starting points (start.js): a frame may open with lanes taken from a neighbouring labelled frame or from the
// model (setStart), undoable, not saved until the labeller saves; the model's lanes are also shown as proposals
// (dashed, hollow points) that one key accepts (acceptProposal / acceptAll).
//
// A click lands on its pixel's centre, after the published tool's border snap (klane.geometry.labels.snap_click):
// within 8 pixels of the top or bottom the row goes to the border row; within 8 pixels of the left or right (not in
// the bottom band) the column goes to its 4-pixel cell's outer edge. So lanes reach the border as the tool's do.
import { sameJSON } from "./util.js";

export class LabelEditor {
  constructor(canvas, colours, onChange) {
    this.canvas = canvas; this.colours = colours; this.onChange = onChange || (() => {});
    this.image = null; this.rows = 1152; this.cols = 576; this.pixel = 0.04; this.xMax = 46.08; this.yMax = 11.52;
    this.snapPx = 8; this.cellW = 4; this.cellH = 8;
    this.lanes = {}; this.lane = 2; this.mode = "continue"; this.noLine = new Set();
    this.undoStack = []; this.redoStack = []; this.loaded = {}; this.loadedNoLine = new Set();
    this.view = { s: 1, ox: 0, oy: 0 }; this.drag = null; this.fitted = false; this.hover = null;
    this.proposals = {}; this.startSnap = null; this.startWhat = null;
    this.lineAlpha = 1; this.onView = () => {};  // polylines' opacity (camera.js: h); called when zoom or pan change
    this.bindMouse();
    // the canvas changes size (the toolbar wraps under a long message): a fitted view is fitted again, so the whole
    // image stays on the canvas (the near edge fell under the status bar, its clicks lost)
    if (window.ResizeObserver) new ResizeObserver(() => { if (this.fitView && sameJSON(this.view, this.fitView) && canvas.getClientRects().length) this.fit(); }).observe(canvas);
  }
  configure(grid) {
    this.rows = grid.image_rows; this.cols = grid.image_cols; this.pixel = grid.pixel_m;
    this.xMax = grid.roi_x[1]; this.yMax = grid.roi_y[1];
    this.snapPx = grid.border_snap_px; this.cellW = grid.image_cols / grid.cols; this.cellH = grid.image_rows / grid.rows;
  }
  snapClick(col, row) {  // integer pixel -> the pixel the tool puts the click on (null outside the image)
    const W = this.cols, H = this.rows, off = this.snapPx, gx = this.cellW, gy = this.cellH;
    if (col < 0 || col >= W || row < 0 || row >= H) return null;
    if (row < off) return [col, 0];
    if (col < off && row < H - off) return [Math.floor(col / gx) * gx, row];
    if (col >= W - off && row < H - off) return [(Math.floor(col / gx) + 1) * gx - 1, row];
    if (row >= H - off) return [col, (Math.floor(row / gy) + 1) * gy - 1];
    return [col, row];
  }
  clickPoint(c, r) {  // continuous image position -> the stored point: the snapped pixel's centre, or null
    const px = this.snapClick(Math.floor(c), Math.floor(r));
    return px && [px[0] + 0.5, px[1] + 0.5];
  }
  // -- coordinates ----------------------------------------------------------------------------------------
  toMetres([c, r]) { return [+(this.xMax - r * this.pixel).toFixed(4), +(this.yMax - c * this.pixel).toFixed(4)]; }
  fromMetres([x, y]) { return [(this.yMax - y) / this.pixel, (this.xMax - x) / this.pixel]; }
  toScreen([c, r]) { return [c * this.view.s + this.view.ox, r * this.view.s + this.view.oy]; }
  toImage(sx, sy) { return [(sx - this.view.ox) / this.view.s, (sy - this.view.oy) / this.view.s]; }
  eventPos(e) { const b = this.canvas.getBoundingClientRect(); return [e.clientX - b.left, e.clientY - b.top]; }
  // -- state ----------------------------------------------------------------------------------------------
  setImage(img) { this.image = img; if (!this.fitted) this.fit(); this.draw(); }
  setLanes(polylines, noLine) {  // a frame's label as loaded: the reference for "unchanged" and "dirty"
    this.lanes = {};
    for (const [k, pts] of Object.entries(polylines || {})) this.lanes[k] = pts.map(p => this.fromMetres(p));
    this.noLine = new Set(noLine || []); this.loaded = JSON.parse(JSON.stringify(this.lanes));
    this.loadedNoLine = new Set(this.noLine); this.undoStack = []; this.redoStack = [];
    this.proposals = {}; this.startSnap = null; this.startWhat = null;
    this.mode = (this.lanes[this.lane] || []).length ? "continue" : "new";
    this.draw(); this.onChange(null);
  }
  replaceLanes(polylines, what) {  // other lanes in place of the current ones (undoable), e.g. another tab's save
    this.push(); this.lanes = {};
    for (const [k, pts] of Object.entries(polylines || {})) this.lanes[k] = pts.map(p => this.fromMetres(p));
    this.noLine = new Set(); this.mode = (this.lanes[this.lane] || []).length ? "continue" : "new";
    this.changed(what);
  }
  setStart(polylines, what) {  // a starting point: lanes to begin from, not saved work until the labeller saves
    this.replaceLanes(polylines, `starting point: ${what}`);
    this.startSnap = this.snapshot(); this.startWhat = what;
  }
  editedSinceStart() { return this.startSnap === null || this.snapshot() !== this.startSnap; }
  setProposals(polylines) {  // the model's lanes, shown dashed until accepted
    this.proposals = {};
    for (const [k, pts] of Object.entries(polylines || {})) this.proposals[k] = pts.map(p => this.fromMetres(p));
    this.draw();
  }
  acceptProposal(k) {
    const pts = this.proposals[k];
    if (!pts || !pts.length) return false;
    this.push(); this.lanes[k] = pts.map(p => p.slice()); this.noLine.delete(+k);
    this.changed(`lane ${k}: model's lane accepted (${pts.length} points)`);
    return true;
  }
  acceptAll() {
    const ks = Object.keys(this.proposals).filter(k => this.proposals[k].length);
    if (!ks.length) return false;
    this.push();
    this.lanes = {}; this.noLine = new Set();
    for (const k of ks) this.lanes[k] = this.proposals[k].map(p => p.slice());
    this.mode = (this.lanes[this.lane] || []).length ? "continue" : "new";
    this.changed(`model's lanes accepted: ${ks.join(", ")}`);
    return true;
  }
  renumber(to) {  // the selected lane gets id `to`; a lane already there takes the selected lane's id (a swap)
    const from = this.lane;
    if (to === from || !(this.lanes[from] || []).length) return false;
    this.push();
    const a = this.lanes[from] || [], b = this.lanes[to] || [], aOff = this.noLine.has(from), bOff = this.noLine.has(to);
    this.lanes[to] = a; this.lanes[from] = b;
    this.noLine.delete(from); this.noLine.delete(to); if (aOff) this.noLine.add(to); if (bOff) this.noLine.add(from);
    this.lane = to; this.mode = "continue";
    this.changed(b.length ? `lanes ${from} and ${to} swapped` : `lane ${from} renumbered ${to}`);
    return true;
  }
  nudge(dc) {  // the selected lane moves sideways by dc image pixels (4 cm each; a label cell is 4 pixels wide)
    const k = this.lane, pts = this.lanes[k] || [];
    if (!pts.length) return false;
    this.push(); this.lanes[k] = pts.map(([c, r]) => [Math.min(Math.max(c + dc, 0), this.cols - 0.01), r]);
    this.changed(`lane ${k}: moved ${Math.abs(dc * this.pixel * 100).toFixed(0)} cm ${dc < 0 ? "left" : "right"}`);
    return true;
  }
  shiftIds(delta) {  // every lane's id moves by delta (a model that numbered all lanes one off); refused past 0..5
    const ks = Object.keys(this.lanes).filter(k => this.lanes[k].length).map(Number);
    if (!ks.length || ks.some(k => k + delta < 0 || k + delta >= this.colours.length)) return false;
    this.push();
    const lanes = {}, noLine = new Set();
    for (const k of ks) { lanes[k + delta] = this.lanes[k]; if (this.noLine.has(k)) noLine.add(k + delta); }
    this.lanes = lanes; this.noLine = noLine; this.lane = Math.min(Math.max(this.lane + delta, 0), this.colours.length - 1);
    this.mode = (this.lanes[this.lane] || []).length ? "continue" : "new";
    this.changed(`lane ids ${delta > 0 ? "+" : ""}${delta}: lanes ${ks.map(k => k + delta).join(", ")}`);
    return true;
  }
  markSaved() {  // what is on screen was just saved: it is the new reference for "unchanged" and "dirty"
    this.loaded = JSON.parse(JSON.stringify(Object.fromEntries(Object.entries(this.lanes).filter(([, p]) => p.length))));
    this.loadedNoLine = new Set(this.noLine); this.draw();
  }
  lanesMetres() {  // the lanes that go into the label ("no line" lanes left out)
    const out = {};
    for (const [k, pts] of Object.entries(this.lanes)) if (pts.length && !this.noLine.has(+k)) out[k] = pts.map(p => this.toMetres(p));
    return out;
  }
  unchangedLanes() {  // lanes still exactly as loaded: the server keeps their cells
    return Object.keys(this.loaded).map(Number).filter(k =>
      !this.noLine.has(k) && (this.lanes[k] || []).length && sameJSON(this.lanes[k], this.loaded[k]));
  }
  isDirty() {
    const cur = Object.fromEntries(Object.entries(this.lanes).filter(([, p]) => p.length));
    return !sameJSON(cur, this.loaded) || !sameJSON([...this.noLine].sort(), [...this.loadedNoLine].sort());
  }
  snapshot() { return JSON.stringify({ lanes: this.lanes, noLine: [...this.noLine] }); }
  restore(snap) { const s = JSON.parse(snap); this.lanes = s.lanes; this.noLine = new Set(s.noLine); }
  push() { this.undoStack.push(this.snapshot()); this.redoStack = []; }
  changed(what) { this.draw(); this.onChange(what); }
  undo() { if (!this.undoStack.length) return; this.redoStack.push(this.snapshot()); this.restoreKeepingMode(this.undoStack.pop()); this.changed("undo"); }
  redo() { if (!this.redoStack.length) return; this.undoStack.push(this.snapshot()); this.restoreKeepingMode(this.redoStack.pop()); this.changed("redo"); }
  restoreKeepingMode(snap) {  // an undo that brings the selected lane's points back continues it (after Delete lane,
    // "new" mode stayed on and the next click replaced the restored lane with one point)
    const had = (this.lanes[this.lane] || []).length;
    this.restore(snap);
    if (!had && (this.lanes[this.lane] || []).length) this.mode = "continue";
  }
  selectLane(k) { this.lane = k; this.mode = (this.lanes[k] || []).length ? "continue" : "new"; this.draw(); }
  setMode(mode) { this.mode = mode; this.draw(); }
  setNoLine(k, on) {
    if (this.noLine.has(k) === on) return;
    this.push(); if (on) this.noLine.add(k); else this.noLine.delete(k);
    this.changed(`lane ${k}: ${on ? "marked 'no line'" : "'no line' unticked"}`);
  }
  clearLane() {  // "Delete lane": its points go; the next click starts it afresh
    if (!(this.lanes[this.lane] || []).length) return;
    this.push(); this.lanes[this.lane] = []; this.mode = "new"; this.changed(`lane ${this.lane}: deleted`);
  }
  simplifyLane(tolerance) {  // Ramer-Douglas-Peucker in image pixels (1 px = 4 cm), undoable
    const pts = this.lanes[this.lane] || [];
    if (pts.length < 3) return;
    const keep = new Array(pts.length).fill(false); keep[0] = keep[pts.length - 1] = true;
    const stack = [[0, pts.length - 1]];
    while (stack.length) {
      const [a, b] = stack.pop(), [ax, ay] = pts[a], [bx, by] = pts[b], len = Math.hypot(bx - ax, by - ay) || 1e-9;
      let worst = -1, dmax = tolerance;
      for (let i = a + 1; i < b; i++) {
        const d = Math.abs((bx - ax) * (ay - pts[i][1]) - (ax - pts[i][0]) * (by - ay)) / len;
        if (d > dmax) { dmax = d; worst = i; }
      }
      if (worst >= 0) { keep[worst] = true; stack.push([a, worst], [worst, b]); }
    }
    const out = pts.filter((_, i) => keep[i]);
    if (out.length === pts.length) return;
    this.push(); this.lanes[this.lane] = out; this.changed(`lane ${this.lane}: simplified to ${out.length} points`);
  }
  attachEnd(p) {  // where a click joins the selected lane in continue mode: "start" or "end" (the nearer one)
    const pts = this.lanes[this.lane] || [];
    if (pts.length < 2) return "end";
    const d = q => Math.hypot(q[0] - p[0], q[1] - p[1]);
    return d(pts[0]) < d(pts[pts.length - 1]) ? "start" : "end";
  }
  addPoint(p) {
    const k = this.lane, wasNoLine = this.noLine.has(k);
    this.push();
    if (wasNoLine) this.noLine.delete(k);  // drawing on a "no line" lane means it has a line
    if (this.mode === "new" || !(this.lanes[k] || []).length) { this.lanes[k] = [p]; this.mode = "continue"; }
    else if (this.attachEnd(p) === "start") this.lanes[k].unshift(p);
    else this.lanes[k].push(p);
    this.changed(`lane ${k}: point added (${this.lanes[k].length} points)${wasNoLine ? ", 'no line' unticked" : ""}`);
  }
  hit(sx, sy) {  // the selected lane's nearest point within 7 screen px (other lanes' points are not grabbed)
    let best = null, bestD = 49;
    const k = String(this.lane);
    (this.lanes[k] || []).forEach((p, i) => {
      const [x, y] = this.toScreen(p), d = (x - sx) ** 2 + (y - sy) ** 2;
      if (d < bestD) { bestD = d; best = { k, i }; }
    });
    return best;
  }
  nearSegment(sx, sy) {  // index i of the selected lane's segment (i, i + 1) within 5 screen px, else -1
    const pts = (this.lanes[this.lane] || []).map(p => this.toScreen(p));
    for (let i = 0; i + 1 < pts.length; i++) {
      const [ax, ay] = pts[i], [bx, by] = pts[i + 1], dx = bx - ax, dy = by - ay, len2 = dx * dx + dy * dy;
      if (len2 < 1) continue;
      const t = ((sx - ax) * dx + (sy - ay) * dy) / len2;
      if (t <= 0.05 || t >= 0.95) continue;
      if (Math.hypot(ax + t * dx - sx, ay + t * dy - sy) < 5) return i;
    }
    return -1;
  }
  // -- view -----------------------------------------------------------------------------------------------
  fit() {
    const w = this.canvas.clientWidth || this.canvas.width, h = this.canvas.clientHeight || this.canvas.height;
    const s = Math.min(w / this.cols, h / this.rows);
    this.view = { s, ox: (w - this.cols * s) / 2, oy: (h - this.rows * s) / 2 };
    this.fitted = true; this.fitView = { ...this.view }; this.draw(); this.onView();
  }
  zoomBy(f, sx, sy) {
    const w = this.canvas.clientWidth || this.canvas.width, h = this.canvas.clientHeight || this.canvas.height;
    if (sx === undefined) { sx = w / 2; sy = h / 2; }
    const [c, r] = this.toImage(sx, sy), s = Math.min(40, Math.max(0.2, this.view.s * f));
    this.view = { s, ox: sx - c * s, oy: sy - r * s }; this.draw(); this.onView();
  }
  bindMouse() {
    const cv = this.canvas;
    cv.addEventListener("contextmenu", e => {
      e.preventDefault();
      const h = this.hit(...this.eventPos(e));
      if (h) { this.push(); this.lanes[h.k].splice(h.i, 1); this.changed(`lane ${h.k}: point deleted`); }
    });
    cv.addEventListener("mousedown", e => {
      const [sx, sy] = this.eventPos(e);
      if (e.button === 1 || (e.button === 0 && e.shiftKey)) { this.drag = { pan: true, last: [sx, sy] }; e.preventDefault(); return; }
      if (e.button !== 0) return;
      const h = this.hit(sx, sy);
      if (h && this.mode !== "new") { this.drag = { k: h.k, i: h.i, before: this.snapshot(), moved: false }; return; }
      const [c, r] = this.toImage(sx, sy);
      if (c < 0 || r < 0 || c > this.cols || r > this.rows) return;
      const p = this.clickPoint(Math.min(c, this.cols - 0.01), Math.min(r, this.rows - 0.01));
      const seg = this.mode === "new" ? -1 : this.nearSegment(sx, sy);
      if (seg >= 0) { this.push(); this.lanes[this.lane].splice(seg + 1, 0, p); this.changed(`lane ${this.lane}: point inserted`); }
      else this.addPoint(p);
    });
    window.addEventListener("mousemove", e => {
      if (!this.drag) {  // the rubber band: where the next click would join the lane
        if (e.target === cv) { this.hover = this.toImage(...this.eventPos(e)); this.draw(); }
        else if (this.hover) { this.hover = null; this.draw(); }
        return;
      }
      const [sx, sy] = this.eventPos(e);
      if (this.drag.pan) {
        this.view.ox += sx - this.drag.last[0]; this.view.oy += sy - this.drag.last[1]; this.drag.last = [sx, sy]; this.draw(); return;
      }
      const [c, r] = this.toImage(sx, sy);
      this.lanes[this.drag.k][this.drag.i] = this.clickPoint(Math.min(Math.max(c, 0), this.cols - 0.01), Math.min(Math.max(r, 0), this.rows - 0.01));
      this.drag.moved = true; this.draw();
    });
    window.addEventListener("mouseup", () => {
      const d = this.drag; this.drag = null;
      if (d && d.pan) this.onView();
      if (d && !d.pan && d.moved) { this.undoStack.push(d.before); this.redoStack = []; this.changed(`lane ${d.k}: point moved`); }
    });
    cv.addEventListener("mouseleave", () => { this.hover = null; this.draw(); });
    cv.addEventListener("wheel", e => { e.preventDefault(); this.zoomBy(Math.exp(-e.deltaY * 0.0015), ...this.eventPos(e)); }, { passive: false });
  }
  // -- drawing --------------------------------------------------------------------------------------------
  draw() {
    if (!this.canvas.getClientRects().length) return;  // the Label tab is hidden: showing it draws (renderLabelView)
    const cv = this.canvas, w = cv.clientWidth || cv.width, h = cv.clientHeight || cv.height;
    if (cv.width !== w || cv.height !== h) { cv.width = w; cv.height = h; }
    const g = cv.getContext("2d"), { s, ox, oy } = this.view;
    g.fillStyle = "#000"; g.fillRect(0, 0, w, h);
    g.imageSmoothingEnabled = false;
    if (this.image) g.drawImage(this.image, ox, oy, this.cols * s, this.rows * s);
    g.strokeStyle = "#444"; g.strokeRect(ox, oy, this.cols * s, this.rows * s);
    if (s >= 3) {  // label cells (8 x 4 pixels) when zoomed in
      g.strokeStyle = "rgba(255,255,255,0.12)"; g.beginPath();
      for (let c = 0; c <= this.cols; c += 4) { g.moveTo(ox + c * s, oy); g.lineTo(ox + c * s, oy + this.rows * s); }
      for (let r = 0; r <= this.rows; r += 8) { g.moveTo(ox, oy + r * s); g.lineTo(ox + this.cols * s, oy + r * s); }
      g.stroke();
    }
    for (const [k, pts] of Object.entries(this.lineAlpha ? this.lanes : {})) {
      const col = `rgb(${this.colours[k].join(",")})`, sel = String(k) === String(this.lane), off = this.noLine.has(+k);
      g.globalAlpha = (off ? 0.35 : 1) * this.lineAlpha; g.setLineDash(off ? [4, 4] : []);
      g.strokeStyle = col; g.lineWidth = sel ? 2 : 1.5; g.beginPath();
      pts.forEach((p, i) => { const [x, y] = this.toScreen(p); if (i) g.lineTo(x, y); else g.moveTo(x, y); });
      g.stroke(); g.setLineDash([]);
      for (const p of pts) {
        const [x, y] = this.toScreen(p);
        g.beginPath(); g.arc(x, y, sel ? 4.5 : 3.5, 0, 2 * Math.PI); g.fillStyle = col; g.fill();
        if (sel) { g.strokeStyle = "#fff"; g.lineWidth = 1; g.stroke(); }
      }
      g.globalAlpha = 1;
    }
    this.drawProposals(g);
    this.drawRubberBand(g);
    g.lineWidth = 1;
  }
  drawProposals(g) {  // the model's lanes not yet accepted: dashed, hollow points
    g.globalAlpha = this.lineAlpha;
    for (const [k, pts] of Object.entries(this.lineAlpha ? this.proposals : {})) {
      if (!pts.length || sameJSON(pts, this.lanes[k])) continue;
      const col = `rgb(${this.colours[k].join(",")})`;
      g.strokeStyle = col; g.lineWidth = 1.5; g.setLineDash([6, 5]); g.beginPath();
      pts.forEach((p, i) => { const [x, y] = this.toScreen(p); if (i) g.lineTo(x, y); else g.moveTo(x, y); });
      g.stroke(); g.setLineDash([]);
      for (const p of pts) { const [x, y] = this.toScreen(p); g.beginPath(); g.arc(x, y, 3.5, 0, 2 * Math.PI); g.stroke(); }
    }
    g.globalAlpha = 1;
  }
  drawRubberBand(g) {
    const pts = this.lanes[this.lane] || [];
    if (!this.hover || this.drag || this.mode === "new" || !pts.length) return;
    const from = this.attachEnd(this.hover) === "start" ? pts[0] : pts[pts.length - 1];
    const [ax, ay] = this.toScreen(from), [bx, by] = this.toScreen(this.hover);
    g.strokeStyle = `rgba(${this.colours[this.lane].join(",")},0.7)`; g.setLineDash([5, 4]); g.lineWidth = 1;
    g.beginPath(); g.moveTo(ax, ay); g.lineTo(bx, by); g.stroke(); g.setLineDash([]);
  }
}

export function drawLabelPreview(cv, flat, grid, colours) {  // flat: 144 * 150 label values
  const g = cv.getContext("2d"), W = grid.label_cols, H = grid.rows;
  const img = g.createImageData(W, H);
  for (let r = 0; r < H; r++) for (let c = 0; c < W; c++) {
    const v = flat ? flat[r * W + c] : 255, o = (r * W + c) * 4;
    let px = [0, 0, 0];
    if (c < grid.cols) { if (v < colours.length) px = colours[v]; }
    else px = v === 255 ? colours[c - grid.cols] : [40, 40, 40];
    img.data[o] = px[0]; img.data[o + 1] = px[1]; img.data[o + 2] = px[2]; img.data[o + 3] = 255;
  }
  g.putImageData(img, 0, 0);
}
