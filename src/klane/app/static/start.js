// Starting points for labelling (GET /api/frames/{ts}/start): a frame without a label opens with the lanes of the
// nearest labelled frame of its sequence (the previous one by default, or the next one, the model's lanes or
// nothing, as the "start from" choice says), and the active model's lanes are shown as proposals that one key
// accepts. A starting point is not saved work: the toolbar says where it came from until the labeller saves, and
// leaving the frame untouched loses nothing (it is made again next time). Also: the two-tab conflict of a save.
import { editor, saveLabel, syncLaneTools } from "./app.js";
import { motionNote } from "./motion.js";
import { changed, S } from "./store.js";
import { $, api, saveMsg, status } from "./util.js";

const START_KEY = "klane.startFrom";
const START_WHAT = { previous: "previous labelled frame", next: "next labelled frame", model: "model" };

function buildStartChoice() {
  const sel = $("l-start-from");
  sel.value = localStorage.getItem(START_KEY) || "previous";
  if (!sel.value) sel.value = "previous";
  sel.onchange = () => { localStorage.setItem(START_KEY, sel.value); sel.blur(); };
}
// The model's proposals hint stays beside any start message (on a sequence's first frame the start message hid it).
let proposalHint = "", startText = "", startKind = "";
export function startMsg(text, kind) {
  startText = text; startKind = kind || "";
  const el = $("label-start-msg"), all = [proposalHint, text].filter(Boolean).join(" · ");
  el.textContent = all; el.title = all; el.className = `msg ${startKind}`;
}

// The lanes of `source` ("previous", "next" or "model") in place of the editor's (undoable). Returns whether any
// starting point was applied.
export async function startFrom(source, token) {
  const ts = S.frame.ts;
  if (source === "model" && !S.info.models.active) { startMsg("no model active: choose one in the model list", "error"); return false; }
  try {
    const res = await api(`/api/frames/${ts}/start?source=${source}`);
    if (token !== S.token) return false;
    const n = Object.keys(res.polylines).length;
    if (source !== "model" && !res.from_ts) { startMsg(`no ${START_WHAT[source]} in ${S.frame.seq}`); return false; }
    const what = source === "model" ? `${res.model}'s lanes` : `lanes of ${res.from_ts} (${START_WHAT[source]})`;
    editor.setStart(res.polylines, what);
    if (source === "model") editor.setProposals(res.polylines);
    const moved = motionNote(res);
    startMsg(`starting point: ${what}, ${n} lane(s)${moved.text}, not saved yet (s: save, z: undo)`, moved.warn ? "error" : "start");
    return true;
  } catch (e) {
    if (token === S.token) startMsg(`starting point (${source}): ${e.message}`, "error");
    return false;
  }
}

// A frame just loaded: without a label, start it as the "start from" choice says (previous falls back to next).
export async function autoStart(token) {
  proposalHint = ""; startMsg("");
  const choice = $("l-start-from").value;
  if (!S.frame.seq || S.label.exists || choice === "none") return;
  if (choice === "model") { S.startPending = token; if (S.pred) loadProposals(S.frame.ts, token); return; }
  if (await startFrom(choice, token) || token !== S.token) return;
  const other = choice === "previous" ? "next" : "previous";
  if (!await startFrom(other, token) && token === S.token) startMsg(`no labelled frame in ${S.frame.seq} yet: draw the lanes`);
}

// The model's lanes as proposals (after its prediction arrived: the server has it cached).
export async function loadProposals(ts, token) {
  if (!S.info.models.active || !S.frame || S.frame.ts !== ts) return;
  try {
    const res = await api(`/api/frames/${ts}/start?source=model`);
    if (token !== S.token || !S.info.models.active || res.model !== S.info.models.name) return;  // model changed since
    if (S.startPending === token && !editor.isDirty()) {
      S.startPending = null;
      editor.setStart(res.polylines, `${res.model}'s lanes`);
      startMsg(`starting point: ${res.model}'s lanes, ${Object.keys(res.polylines).length} lane(s), not saved yet`, "start");
    }
    editor.setProposals(res.polylines); S.proposalsTs = ts; changed();  // the camera pane draws them too
    proposalHint = `${res.model}: ${Object.keys(res.polylines).length} lane(s) proposed (a / A: accept lane / all)`;
    startMsg(startText, startKind);
  } catch (e) { if (token === S.token) startMsg(`model's lanes: ${e.message}`, "error"); }
}
// The model was unloaded or another chosen: its proposals go (the new model's come with its prediction).
export function clearProposals() {
  editor.setProposals({}); S.proposalsTs = null; changed();
  proposalHint = ""; startMsg(startText, startKind);
}
export function acceptLane() {
  if (!editor.acceptProposal(editor.lane)) { status(`the model proposes no lane ${editor.lane}`, "error"); return; }
  syncLaneTools();
}
export function acceptAll() {
  if (!editor.acceptAll()) { status("the model proposes no lane", "error"); return; }
  syncLaneTools();
}
export function renumberLane(to) {
  if (!editor.renumber(to)) status(`lane ${editor.lane} has no points to renumber`, "error");
  syncLaneTools();
}
export function shiftLaneIds(delta) {
  if (!editor.shiftIds(delta)) status(`lane ids cannot move ${delta > 0 ? "right" : "left"}: a lane would leave 0-5`, "error");
  syncLaneTools();
}

// -- a save refused because the label changed since it was loaded (another tab or tool saved it) ---------------
export function showConflict(message) {
  $("label-conflict-text").textContent = message;
  $("label-conflict").hidden = false;
}
export function hideConflict() { $("label-conflict").hidden = true; }
async function loadTheirs() {  // the saved label in place of mine; z gives mine back
  const ts = S.frame.ts, label = await api(`/api/frames/${ts}/label`);
  if (!S.frame || S.frame.ts !== ts) return;
  S.label = label;
  editor.replaceLanes(label.polylines, `loaded the label saved meanwhile (z: back to yours)`);
  editor.loaded = JSON.parse(JSON.stringify(editor.lanes));  // the saved label is the reference now
  editor.loadedNoLine = new Set(editor.noLine); editor.startSnap = null; startMsg("");
  hideConflict(); syncLaneTools(); changed();
  saveMsg("label-msg", `showing the label saved meanwhile (${label.exists ? Object.keys(label.polylines).length + " lanes" : "deleted"}); z: your lanes`, "ok");
}
async function saveMineOver() {  // my lanes over the label saved meanwhile
  hideConflict(); $("label-msg").textContent = "saving ...";
  const ts = S.frame.ts, label = await api(`/api/frames/${ts}/label`);
  if (!S.frame || S.frame.ts !== ts) return;
  S.label = Object.assign({}, S.label, { version: label.version });
  hideConflict();
  await saveLabel({ overwrite: true });
}
export function bindStart() {
  buildStartChoice();
  $("l-prev-start").onclick = () => startFrom("previous", S.token).then(syncLaneTools);
  $("l-next-start").onclick = () => startFrom("next", S.token).then(syncLaneTools);
  $("l-accept").onclick = acceptLane; $("l-accept-all").onclick = acceptAll;
  $("l-ids-left").onclick = () => shiftLaneIds(-1); $("l-ids-right").onclick = () => shiftLaneIds(1);
  $("l-renumber").onchange = e => { if (e.target.value !== "") renumberLane(+e.target.value); e.target.value = ""; e.target.blur(); };
  $("l-theirs").onclick = loadTheirs; $("l-mine").onclick = saveMineOver;
}
