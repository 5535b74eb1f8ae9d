// Drawing: the BEV with label / prediction overlays, the camera with projected lanes and lidar points, legends.
// Every colour comes from /api/info (klane.constants' lane colours, the app palette).
import { S } from "./store.js";
import { $, bevStyle, densify, html, projectPoints, rampColour, rgb, rotation, setHtml } from "./util.js";

const MAX_CAMERA_POINTS = 40000;
const RAMP_BUCKETS = 16;

export function bevOptions() {
  return {
    label: $("t-label").checked, labelAlpha: $("o-label-alpha").value / 100, outline: $("o-label-style").value === "outline",
    conf: $("t-conf").checked, confAlpha: $("o-conf-alpha").value / 100, cls: $("t-cls").checked,
  };
}

// opts: {label, labelAlpha, outline, conf, confAlpha, cls, query, cells (flat 144 x 150 label to draw instead)}
export function drawBev(cv, opts) {
  const g = cv.getContext("2d"), grid = S.info.grid, colours = S.info.lane_colours;
  const cw = cv.width / grid.cols, ch = cv.height / grid.rows;  // 4 x 8 pixels a cell at full size
  g.imageSmoothingEnabled = false;
  g.globalAlpha = 1;
  g.fillStyle = "#000"; g.fillRect(0, 0, cv.width, cv.height);
  if (S.bevImg) g.drawImage(S.bevImg, 0, 0, cv.width, cv.height);
  const cells = opts.cells || (S.label && S.label.label);
  if (opts.label && cells) {  // the label: filled cells (opacity) or outlines
    g.globalAlpha = opts.labelAlpha === undefined ? 1 : opts.labelAlpha;
    for (let r = 0; r < grid.rows; r++) for (let c = 0; c < grid.cols; c++) {
      const v = cells[r * grid.label_cols + c];
      if (v >= colours.length) continue;
      if (opts.outline) { g.strokeStyle = rgb(colours[v]); g.lineWidth = 1; g.strokeRect(c * cw + 0.5, r * ch + 0.5, cw - 1, ch - 1); }
      else { g.fillStyle = rgb(colours[v]); g.fillRect(c * cw, r * ch, cw, ch); }
    }
    g.globalAlpha = 1;
  }
  if (opts.cls && S.pred) {  // predicted lanes: a dot in the cell's middle, ringed in white and black so that it
    // shows on a label cell of its own colour (a plain dot vanished under a full-opacity label)
    const r = Math.max(1.5, cw * 0.5);
    for (let i = 0; i < S.pred.lanes.length; i++) {
      const v = S.pred.lanes[i];
      if (v >= colours.length) continue;
      const x = (i % grid.cols + 0.5) * cw, y = (Math.floor(i / grid.cols) + 0.5) * ch;
      g.beginPath(); g.arc(x, y, r + 1, 0, 2 * Math.PI); g.fillStyle = "#000"; g.fill();
      g.beginPath(); g.arc(x, y, r, 0, 2 * Math.PI); g.fillStyle = "#fff"; g.fill();
      g.beginPath(); g.arc(x, y, Math.max(0.8, r - 1), 0, 2 * Math.PI); g.fillStyle = rgb(colours[v]); g.fill();
    }
  }
  if (opts.conf && S.pred) {  // the confidence heatmap on top, its opacity following the probability
    const heat = S.info.palette.heatmap, a = opts.confAlpha === undefined ? 0.85 : opts.confAlpha;
    for (let i = 0; i < S.pred.conf.length; i++) {
      const p = S.pred.conf[i] / 255;
      if (p < 0.05) continue;
      g.fillStyle = rgb(heat, (a * (0.2 + 0.8 * p)).toFixed(3));
      g.fillRect((i % grid.cols) * cw, Math.floor(i / grid.cols) * ch, cw, ch);
    }
  }
  if (opts.query) {
    const [r, c] = opts.query; g.strokeStyle = rgb(S.info.palette.query); g.lineWidth = 2;
    g.strokeRect(c * cw - 6, r * ch - 12, cw + 12, ch + 24);
  }
}

export function laneSets(label, pred) {  // [{colour, points (metres), pred}]; label: polylines or true (the loaded label)
  const out = [], colours = S.info.lane_colours;
  const polylines = label === true ? (S.label && S.label.polylines) : label;
  if (polylines) for (const [k, pts] of Object.entries(polylines)) out.push({ colour: colours[k], points: pts, pred: false });
  if (pred && S.pred) for (const [k, pts] of Object.entries(S.pred.polylines)) out.push({ colour: colours[k], points: pts, pred: true });
  return out;
}

// Lidar points (S.points: float32 x, y, z, intensity) projected on the camera, coloured by intensity; returns the
// number drawn. Bucketed by colour so the canvas changes fill style a few times only.
function drawCameraPoints(g, calib, size) {
  const pts = S.points;
  if (!pts || !pts.length) return 0;
  const n = pts.length / 4, step = Math.max(1, Math.ceil(n / MAX_CAMERA_POINTS)), R = rotation(calib);
  const t = [calib.x, calib.y, calib.z], W = g.canvas.width, H = g.canvas.height, ramp = S.info.palette.lidar_ramp;
  const buckets = Array.from({ length: RAMP_BUCKETS }, () => []);
  for (let i = 0; i < n; i += step) {
    const x = pts[4 * i], y = pts[4 * i + 1], z = pts[4 * i + 2];
    const cx = R[0][0] * x + R[0][1] * y + R[0][2] * z + t[0];
    if (cx <= 0.5) continue;
    const cy = R[1][0] * x + R[1][1] * y + R[1][2] * z + t[1], cz = R[2][0] * x + R[2][1] * y + R[2][2] * z + t[2];
    const u = calib.px - calib.fx * cy / cx, v = calib.py - calib.fy * cz / cx;
    if (u < 0 || v < 0 || u >= W || v >= H) continue;
    const b = Math.min(RAMP_BUCKETS - 1, Math.floor(Math.sqrt(Math.min(pts[4 * i + 3] / S.info.grid.intensity_max, 1)) * RAMP_BUCKETS));
    buckets[b].push(u, v);
  }
  let count = 0;
  buckets.forEach((uv, b) => {
    g.fillStyle = rgb(rampColour(ramp, b / (RAMP_BUCKETS - 1)));
    for (let k = 0; k < uv.length; k += 2) g.fillRect(uv[k] - size / 2, uv[k + 1] - size / 2, size, size);
    count += uv.length / 2;
  });
  return count;
}

// The camera image with lanes (and optionally lidar points) projected through `calib`. Sets S.cameraPoints.
export function drawCamera(cv, calib, lanes, style, withPoints) {
  const g = cv.getContext("2d"), z = S.info.grid.road_z_m;
  if (S.camImg && (cv.width !== S.camImg.naturalWidth || cv.height !== S.camImg.naturalHeight)) {
    cv.width = S.camImg.naturalWidth; cv.height = S.camImg.naturalHeight;
  }
  g.fillStyle = "#202124"; g.fillRect(0, 0, cv.width, cv.height);
  if (S.camImg) g.drawImage(S.camImg, 0, 0);
  else {
    g.fillStyle = "#999"; g.font = `${Math.round(cv.width / 40)}px sans-serif`;
    g.fillText(S.camPending ? "loading the camera image ..." : "no camera image for this frame", 20, cv.height / 12);
  }
  S.cameraPoints = 0;
  if (!calib) return;
  const lw = Math.max(2, cv.width / 320);
  if (withPoints) S.cameraPoints = drawCameraPoints(g, calib, Math.max(2, cv.width / 480));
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

// -- legends: what each colour and style means, built from /api/info -------------------------------------------
function legendGroup(title, items) {
  return html`<span class="group"><b>${title}</b>${items}</span>`;
}
function legendHtml(kinds) {
  const p = S.info.palette, parts = [];
  const gradient = stops => `linear-gradient(to right, ${stops.map(c => rgb(c)).join(", ")})`;
  for (const kind of kinds) {
    if (kind === "lanes") parts.push(legendGroup("lanes", S.info.lane_colours.map((c, k) =>
      html`<span class="legend-lane"><span class="sw" style="background:${rgb(c)}"></span>${k}</span>`)));
    if (kind === "styles") parts.push(legendGroup("", [
      html`<span><span class="style-line"></span> label (BEV: cells)</span>`,
      html`<span><span class="style-line dashed"></span> prediction (BEV: dots)</span>`]));
    if (kind === "labelline") parts.push(legendGroup("", [html`<span><span class="style-line"></span> label</span>`]));
    if (kind === "bands") {
      const style = p.bev_styles[bevStyle()];
      parts.push(legendGroup(`BEV (${style.title})`, style.bands.map(b =>
        html`<span class="legend-band"><span class="sw" style="background:${gradient([b.from, b.to])}"></span>${b.label}</span>`)));
    }
    if (kind === "heatmap") parts.push(legendGroup("confidence", [
      html`<span class="ramp" style="background:${gradient([[0, 0, 0], p.heatmap])}"></span> 0 &rarr; 1`]));
    if (kind === "lidar") parts.push(legendGroup("lidar points", [
      html`<span class="ramp" style="background:${gradient(p.lidar_ramp)}"></span> intensity low &rarr; high`]));
    if (kind === "drawing") parts.push(legendGroup("", [
      html`<span><span class="style-line"></span> drawn lane (white ring: selected)</span>`,
      html`<span class="legend-proposal"><span class="style-line dashed"></span> model's proposal, hollow points (a / A: accept)</span>`,
      html`<span>checker: label cells over the BEV</span>`]));
    if (kind === "query") parts.push(legendGroup("", [
      html`<span><span class="sw" style="border:2px solid ${rgb(p.query)};background:none"></span> query patch</span>`]));
  }
  return html`${parts}`;
}
export function buildLegends() {
  document.querySelectorAll(".legend").forEach(el => { setHtml(el, legendHtml(el.dataset.items.split(" "))); });
}
