// Review and QA: each frame's review state (unlabelled, labelled, reviewed, needs fix; kept by the server beside
// the labeller's vertices, tied to the label's version), the per-sequence progress above the frame list, a mark
// on every frame of the list, and the reviewer pass: the View tab with the label over the BEV and the camera,
// stepping through the labelled frames that wait for a review (r: reviewed, e: needs fix, w: the next one).
import { gotoPos, loadMore, setView } from "./app.js";
import { changed, S, view } from "./store.js";
import { $, api, html, logAction, send, setHtml, status } from "./util.js";

const NAMES = { unlabelled: "unlabelled", labelled: "labelled", reviewed: "reviewed", "needs-fix": "needs fix" };
const MARKS = { unlabelled: "", labelled: "○", reviewed: "✓", "needs-fix": "!" };
export const R = { kept: {}, sequences: {}, frame: null, pass: false, shownTs: null, shownVersion: null };

// A frame's state as far as the page knows it: the server's reviewed / needs-fix entries, else the list's split.
export function stateOf(fr) {
  if (!fr) return "unlabelled";
  if (R.frame && R.frame.ts === fr.ts) return R.frame.state;
  return R.kept[fr.ts] || (fr.split === "unlabelled" ? "unlabelled" : "labelled");
}
function markItem(li) {
  const fr = S.list[+li.dataset.pos];
  if (!fr) return;
  const st = stateOf(fr);
  li.dataset.review = st;
  let m = li.querySelector(".rv");
  if (!m) { m = document.createElement("span"); m.className = "rv"; li.appendChild(m); }
  m.textContent = MARKS[st]; m.title = NAMES[st];
}
function markList() { for (const li of $("frame-list").children) markItem(li); }

function progressHtml() {
  const rows = Object.entries(R.sequences).map(([seq, c]) => {
    const done = c.reviewed, labelled = c.total - c.unlabelled;
    const w = n => (c.total ? (100 * n / c.total).toFixed(1) : 0);
    return html`<div class="rv-seq" data-seq="${seq}" title="${seq}: ${c.total} frames, ${labelled} labelled (${c.labelled} waiting for a review), ${done} reviewed, ${c["needs-fix"]} need a fix">
      <span class="rv-name">${seq}</span>
      <span class="rv-bar"><span class="rv-reviewed" style="width:${w(done)}%"></span><span class="rv-fix" style="width:${w(c["needs-fix"])}%"></span><span class="rv-labelled" style="width:${w(c.labelled)}%"></span></span>
      <span class="rv-count">${labelled}/${c.total} labelled · ${done} reviewed${c["needs-fix"] ? html` · <b class="rv-needs">${c["needs-fix"]} need a fix</b>` : ""}</span></div>`;
  });
  return html`${rows}`;
}
export async function refreshProgress() {
  try {
    const body = await api("/api/review");
    R.kept = body.frames; R.sequences = body.sequences;
    setHtml($("review-progress"), progressHtml());
    markList();
  } catch (e) { $("review-progress").textContent = `review states: ${e.message}`; }
}
async function refreshFrame() {
  const ts = S.frame && S.frame.ts;
  if (!ts) { R.frame = null; drawBar(); return; }
  try {
    const body = await api(`/api/frames/${ts}/review`);
    if (S.frame && S.frame.ts === ts) { R.frame = body; drawBar(); markList(); }
  } catch (e) { status(`review state of ${ts}: ${e.message}`, "error"); }
}
function drawBar() {
  const st = R.frame ? R.frame.state : "unlabelled", labelled = st !== "unlabelled";
  const el = $("review-state");
  el.textContent = `review: ${NAMES[st]}`; el.dataset.state = st;
  $("rv-ok").disabled = !labelled; $("rv-fix").disabled = !labelled; $("rv-clear").disabled = !labelled || st === "labelled";
  $("rv-pass").classList.toggle("on", R.pass);
  $("rv-pass").setAttribute("aria-pressed", String(R.pass));
}
// Called on every redraw of the page: a new frame, or a new version of its label (a save), asks the server again.
function onChange() {
  const ts = S.frame && S.frame.ts, version = S.frame && S.frame.versions && S.frame.versions.label;
  if (ts === R.shownTs && version === R.shownVersion) return;
  const saved = ts === R.shownTs;  // same frame, new label version: a save made it "labelled" again
  R.shownTs = ts; R.shownVersion = version; R.frame = null;
  drawBar(); refreshFrame();
  if (saved) refreshProgress();
}

export async function setState(state) {
  if (!S.frame || !R.frame) return;
  const ts = S.frame.ts;
  if (R.frame.state === "unlabelled") { status(`frame ${ts} has no label yet: nothing to review`, "error"); return; }
  try {
    await send("PUT", `/api/frames/${ts}/review`, { state, base_version: S.frame.versions.label });
    R.frame = { ts, state, version: S.frame.versions.label };
    logAction(`review: ${ts} ${NAMES[state]}`, "ok"); status(`${ts}: ${NAMES[state]}`, "ok");
    drawBar(); await refreshProgress();
    if (R.pass && state !== "labelled") await nextToReview();
  } catch (e) {
    status(`review of ${ts} not saved: ${e.message}`, "error"); logAction(`review of ${ts}: ${e.message}`, "error");
  }
}
// The next frame of the list (its filter) with a label that waits for a review, after the current one.
export async function nextToReview() {
  for (let i = S.pos + 1; ; i++) {
    while (i >= S.list.length && S.list.length < S.total) await loadMore();
    if (i >= S.list.length) { status("reviewer pass: no labelled frame waits for a review after this one (in the list's filter)"); return false; }
    if (stateOf(S.list[i]) === "labelled") { await gotoPos(i); return true; }
  }
}
// The next frame that a reviewer sent back (after the current one, then from the list's start).
export async function nextToFix() {
  while (S.list.length < S.total) await loadMore();
  const n = S.list.length;
  for (let step = 1; step <= n; step++) {
    const i = (S.pos + step) % n;
    if (i !== S.pos && stateOf(S.list[i]) === "needs-fix") { await gotoPos(i); return true; }
  }
  status("no other frame needs a fix (in the list's filter)");
  return false;
}
export function togglePass() {
  R.pass = !R.pass;
  if (R.pass) {
    setView("view");
    $("t-label").checked = true; changed();  // the label over the BEV and the camera
    status("reviewer pass: r reviewed, e needs fix (each goes on to the next labelled frame), w skip to the next");
    if (!S.frame || stateOf(S.list[S.pos]) !== "labelled") nextToReview();
  } else status("reviewer pass ended");
  drawBar();
}

export function bindReview() {
  const box = document.createElement("div");
  box.id = "review-progress"; box.setAttribute("aria-label", "review progress per sequence");
  $("frame-list").before(box);
  const bar = document.createElement("div");
  bar.className = "toolbar"; bar.id = "review-bar";
  setHtml(bar, html`<span id="review-state" class="rv-badge"></span>
    <button id="rv-ok" title="r: this label is right">Reviewed</button><button id="rv-fix" title="e: send this label back to the labeller">Needs fix</button><button id="rv-clear" title="back to labelled (not reviewed)">Not reviewed</button>
    <span class="sep"></span><button id="rv-pass" title="step through the labelled frames that wait for a review (w: the next one)">Reviewer pass</button><button id="rv-next" title="w">Next to review</button><button id="rv-next-fix" title="the next frame a reviewer sent back">Next needing a fix</button>`);
  const legend = document.querySelector("#view-view .legend");
  legend.before(bar);
  $("rv-ok").onclick = () => setState("reviewed"); $("rv-fix").onclick = () => setState("needs-fix");
  $("rv-clear").onclick = () => setState("labelled"); $("rv-pass").onclick = togglePass; $("rv-next").onclick = nextToReview;
  $("rv-next-fix").onclick = nextToFix;
  new MutationObserver(muts => { for (const m of muts) m.addedNodes.forEach(n => { if (n.nodeType === 1 && n.tagName === "LI") markItem(n); }); })
    .observe($("frame-list"), { childList: true });
  view("review", onChange);
  drawBar(); refreshProgress();
}
