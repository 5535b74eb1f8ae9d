// The page's state and the views that show it. This module owns the state (S); a view registers once (view);
// code that changed the state says so (changed) and every view redraws from it, instead of each caller having
// to remember which ones to call. Inside batch(fn) the views redraw once, after fn: a frame load that changes
// many things draws once, and never from a half-updated state.
export const S = {
  info: null, list: [], total: 0, pos: -1, loadingList: null, filter: { split: "", seq: "", words: new Set() },
  view: "view", frame: null, label: null, pred: null, predError: null, cond: null, calibEdit: null, bevImg: null,
  camImg: null, points: null, pointsTs: null, token: 0, explainQuery: null, desc: null, cameraPoints: 0,
  startPending: null,
};

const views = new Map();  // name -> draw(), in registration order
let depth = 0, pending = false;

export function view(name, draw) { views.set(name, draw); }
export function changed() {
  if (depth) { pending = true; return; }
  for (const draw of views.values()) draw();
}
export function batch(fn) {
  depth++;
  try { return fn(); } finally {
    depth--;
    if (!depth && pending) { pending = false; changed(); }
  }
}
