// The page's place in the URL (#frame=TS&tab=label&bev=s,ox,oy&cam=s,ox,oy): a reload, a bookmark or a link
// opens the same frame, tab and zoom of the BEV editor and the camera pane (a reload used to return to frame 0
// and the View tab). Written with history.replaceState (no history entry per step), soon after a change.
import { S } from "./store.js";

const TABS = ["view", "calib", "cond", "label", "desc", "explain"];
const zoomOf = text => {
  const v = (text || "").split(",").map(Number);
  return v.length === 3 && v.every(Number.isFinite) && v[0] > 0 ? { s: v[0], ox: v[1], oy: v[2] } : null;
};
const zoomText = v => [v.s, v.ox, v.oy].map(x => +x.toFixed(4)).join(",");

export function readUrlState() {
  const q = new URLSearchParams(location.hash.slice(1)), frame = q.get("frame") || "";
  return {
    frame: /^\d{1,30}$/.test(frame) ? frame : null, tab: TABS.includes(q.get("tab")) ? q.get("tab") : null,
    bev: zoomOf(q.get("bev")), cam: zoomOf(q.get("cam")),
  };
}
let timer = null;
export function writeUrlState(editor, pane) {
  clearTimeout(timer);
  timer = setTimeout(() => {
    if (!S.info) return;
    const q = new URLSearchParams();
    if (S.frame) q.set("frame", S.frame.ts);
    q.set("tab", S.view);
    if (editor.fittedOnce) q.set("bev", zoomText(editor.view));
    if (pane.fitted) q.set("cam", zoomText(pane.view));
    const hash = `#${q.toString().replace(/%2C/g, ",")}`;
    if (location.hash !== hash) history.replaceState(null, "", hash);
  }, 100);
}
// After the first frame is shown: the tab and the zooms of the URL.
export function applyUrlView(want, editor, pane, setView) {
  const tab = want.tab && document.querySelector(`#tabs button[data-view=${want.tab}]`);
  if (tab && !tab.disabled) setView(want.tab);
  if (want.bev) { editor.view = want.bev; editor.fitted = true; editor.fittedOnce = true; editor.draw(); }
  if (want.cam) { pane.view = want.cam; pane.fitted = true; pane.draw(); }
}
