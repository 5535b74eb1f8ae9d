// The test split from the page (Conditions tab): a labelled train frame, or every labelled train frame of its
// sequence, goes into the test split with its conditions (the sequence's time and road words, then the shape and
// occlusion chosen here, the label's lane count), as `klane split` does it; a test frame can go back to train.
import { refreshFrames } from "./app.js";
import { S, view } from "./store.js";
import { $, api, html, saveMsg, send, setHtml } from "./util.js";

let shownTs = null;

function boxHtml() {
  const f = S.frame, c = S.info.conditions;
  if (f.split === "unlabelled") return html`<h3>Test split</h3><p class="note">This frame has no label yet: label it first, then it can go into the test split.</p>`;
  if (f.split === "test") {
    return html`<h3>Test split</h3><p class="note">A test frame (its label in test/).</p>
      <div class="buttons"><button id="split-train">Move back to train</button></div><div id="split-msg" class="msg"></div>`;
  }
  const shape = c.shape.map(w => html`<label><input type="checkbox" value="${w}" id="split-${w}"> ${w}</label>`);
  const occ = c.occ.map(w => html`<label><input type="radio" name="split-occ" value="${w}" id="split-${w}"> ${w}</label>`);
  return html`<h3>Put into the test split</h3>
    <p class="note">A train frame: the benchmark evaluates test frames only. Its line gets ${f.seq}'s time and road words, these words and the label's lane count; the label moves to test/ (as <code>klane split</code> does).</p>
    <fieldset><legend>shape</legend>${shape}</fieldset><fieldset><legend>occlusion (one)</legend>${occ}</fieldset>
    <label><input type="checkbox" id="split-seq"> every labelled train frame of ${f.seq}</label>
    <div class="buttons"><button id="split-test" class="primary">Put into the test split</button></div><div id="split-msg" class="msg"></div>`;
}
function draw() {
  const ts = S.frame && S.frame.ts, key = ts && `${ts}:${S.frame.split}`;
  if (key === shownTs) return;
  shownTs = key;
  const box = $("split-box");
  if (!ts) { box.replaceChildren(); return; }
  setHtml(box, boxHtml());
  if ($("split-test")) $("split-test").onclick = () => putIntoTest();
  if ($("split-train")) $("split-train").onclick = () => move([S.frame.ts], "train", []);
}
async function sequenceFrames(seq) {  // every labelled train frame of the sequence (the list's pages)
  const out = [];
  for (let offset = 0; ; offset += 1000) {
    const page = await api(`/api/frames?split=train&seq=${encodeURIComponent(seq)}&offset=${offset}&limit=1000`);
    out.push(...page.frames.map(fr => fr.ts));
    if (out.length >= page.total || !page.frames.length) return out;
  }
}
export async function putIntoTest() {
  const words = [...$("split-box").querySelectorAll("input:checked")].map(i => i.value).filter(w => w !== "on");
  const frames = $("split-seq").checked ? await sequenceFrames(S.frame.seq) : [S.frame.ts];
  return move(frames, "test", words);
}
async function move(frames, to, conditions) {
  try {
    const res = await send("POST", "/api/split", { frames, to, conditions });
    shownTs = null;
    await refreshFrames();
    saveMsg("split-msg", `${res.message}; wrote ${res.written.join(", ") || "nothing"}`, "ok");
  } catch (e) { saveMsg("split-msg", `not moved: ${e.message}`, "error"); }
}
export function bindTestSplit() {
  const box = document.createElement("div");
  box.id = "split-box";
  $("cond-note").after(box);
  view("testsplit", draw);
}
