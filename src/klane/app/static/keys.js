// The keyboard: one table of shortcuts that both the key handler and the overlay ("?") read, so the overlay
// cannot drift from what the keys do. A labeller can work a whole frame with the keys, the mouse only placing
// points. Shortcuts keep working after a click on a checkbox, a button or a closed dropdown (focus there used to
// swallow every key); only text fields take the keys, and a focused dropdown or slider keeps its arrow keys.
import { cameraShortcuts } from "./camera.js";
import { cameraPane, editor, gotoPos, loadMore, next, prev, saveLabel, selectLane, setMode, setView, syncLaneTools } from "./app.js";
import { saveCalib, saveCond, saveDescriptions } from "./forms.js";
import { nextToReview, setState as setReview, togglePass } from "./review.js";
import { nudgeAll, toggleAccumulated } from "./motion.js";
import { acceptAll, acceptLane, renumberLane, shiftLaneIds, startFrom } from "./start.js";
import { S } from "./store.js";
import { $, html, setHtml, status } from "./util.js";

const TAB_ORDER = ["view", "calib", "cond", "label", "desc", "explain"];
const digit = e => (/^Digit[0-5]$/.test(e.code) ? +e.code.slice(5) : null);
const plain = e => !e.ctrlKey && !e.metaKey && !e.altKey;

// {keys, what, view ("" = any), when(e) -> bool, run(e)}
const SHORTCUTS = [
  { keys: "0 … 5", what: "select lane 0-5", view: "label", when: e => plain(e) && !e.shiftKey && digit(e) !== null, run: e => selectLane(digit(e)) },
  { keys: "Shift + 0 … 5", what: "renumber the selected lane (swaps with a lane already there)", view: "label", when: e => plain(e) && e.shiftKey && digit(e) !== null, run: e => renumberLane(digit(e)) },
  { keys: "[ / ]", what: "every lane id one left / right", view: "label", when: e => plain(e) && (e.key === "[" || e.key === "]"), run: e => shiftLaneIds(e.key === "[" ? -1 : 1) },
  { keys: "Shift + , / .", what: "move all lanes one label cell (16 cm) left / right; Alt + , / .: the selected lane 4 cm", view: "label", when: e => !e.ctrlKey && !e.metaKey && (e.shiftKey || e.altKey) && ["Comma", "Period"].includes(e.code), run: e => moveKey(e) },
  { keys: ", / .", what: "move the selected lane one label cell (16 cm) left / right; < / >: 4 cm", view: "label", when: e => plain(e) && [",", ".", "<", ">"].includes(e.key), run: e => nudgeLane(e.key) },
  { keys: "n / c", what: "new lane / continue mode", view: "label", when: e => plain(e) && (e.key === "n" || e.key === "c"), run: e => setMode(e.key === "n" ? "new" : "continue") },
  { keys: "x", what: "toggle 'no line' of the selected lane", view: "label", when: e => plain(e) && e.key === "x", run: () => { editor.setNoLine(editor.lane, !editor.noLine.has(editor.lane)); syncLaneTools(); } },
  { keys: "Delete / Backspace", what: "delete the selected lane (z brings it back)", view: "label", when: e => plain(e) && (e.key === "Delete" || e.key === "Backspace"), run: () => editor.clearLane() },
  { keys: "a / A", what: "accept the model's lane / all its lanes", view: "label", when: e => plain(e) && (e.key === "a" || e.key === "A"), run: e => (e.key === "A" ? acceptAll() : acceptLane()) },
  { keys: "p / P", what: "start from the previous / next labelled frame", view: "label", when: e => plain(e) && (e.key === "p" || e.key === "P"), run: e => startFrom(e.key === "p" ? "previous" : "next", S.token).then(syncLaneTools) },
  { keys: "z / y", what: "undo / redo (Shift + z: redo)", view: "label", when: e => plain(e) && ["z", "Z", "y"].includes(e.key), run: e => (e.key === "z" ? editor.undo() : editor.redo()) },
  { keys: "b", what: "accumulated BEV: the neighbouring frames registered by ego motion, on / off", view: "label", when: e => plain(e) && e.key === "b", run: () => toggleAccumulated() },
  { keys: "f", what: "fit the BEV to the pane", view: "label", when: e => plain(e) && e.key === "f", run: () => editor.fit() },
  ...cameraShortcuts(() => cameraPane, plain),
  { keys: "s / Ctrl + s", what: "save (label, calibration or conditions, as the tab shows)", view: "", when: e => !e.altKey && (e.key === "s" || e.key === "S") && (plain(e) || e.ctrlKey || e.metaKey), run: () => saveShownTab() },
  { keys: "→ ↓ j PgDn", what: "next frame", view: "", when: e => plain(e) && ["ArrowRight", "ArrowDown", "j", "PageDown"].includes(e.key), run: () => next() },
  { keys: "← ↑ k PgUp", what: "previous frame", view: "", when: e => plain(e) && ["ArrowLeft", "ArrowUp", "k", "PageUp"].includes(e.key), run: () => prev() },
  { keys: "u", what: "next frame without a label (in the list's filter)", view: "", when: e => plain(e) && e.key === "u", run: () => nextUnlabelled() },
  { keys: "r / e", what: "review: the label is right / needs a fix (in the reviewer pass: then the next labelled frame)", view: "", when: e => plain(e) && (e.key === "r" || e.key === "e"), run: e => setReview(e.key === "r" ? "reviewed" : "needs-fix") },
  { keys: "w / W", what: "the next labelled frame waiting for a review / the reviewer pass on or off", view: "", when: e => plain(e) && (e.key === "w" || e.key === "W"), run: e => (e.key === "w" ? nextToReview() : togglePass()) },
  { keys: "Alt + 1 … 6", what: "tabs: View, Calibrate, Conditions, Label, Descriptions, Explain", view: "", when: e => e.altKey && /^Digit[1-6]$/.test(e.code), run: e => switchTab(TAB_ORDER[+e.code.slice(5) - 1]) },
  { keys: "Tab, Enter / Space", what: "move to a control (condition chips, checkboxes, buttons) and press it", view: "", when: () => false, run: () => {} },
  { keys: "?", what: "this list (Esc closes it)", view: "", when: e => e.key === "?", run: () => toggleKeysHelp() },
];

async function nextUnlabelled() {
  for (let i = S.pos + 1; ; i++) {
    while (i >= S.list.length && S.list.length < S.total) await loadMore();
    if (i >= S.list.length) { status("no frame without a label after this one (in the list's filter)"); return; }
    if (S.list[i].split === "unlabelled") { gotoPos(i); return; }
  }
}
function nudgeLane(key) {
  const px = { ",": -4, ".": 4, "<": -1, ">": 1 }[key];  // image pixels of 4 cm
  if (!editor.nudge(px)) status(`lane ${editor.lane} has no points to move`, "error");
}
function moveKey(e) {  // Shift: every lane one cell; Alt: the selected lane 4 cm (where < and > need Shift)
  const sign = e.code === "Comma" ? -1 : 1;
  if (e.altKey && !e.shiftKey) nudgeLane(sign < 0 ? "<" : ">");
  else if (!nudgeAll(4 * sign)) status("no lanes to move", "error");
}
function switchTab(v) {
  const tab = document.querySelector(`#tabs button[data-view=${v}]`);
  if (tab && !tab.disabled) setView(v);
}
function saveShownTab() {
  if (S.view === "label" && !$("l-save").disabled) saveLabel();
  else if (S.view === "calib" && !$("calib-save").disabled) saveCalib();
  else if (S.view === "cond" && !$("cond-save").disabled) saveCond();
  else if (S.view === "desc" && !$("desc-save").disabled) saveDescriptions();
  else status("nothing to save here");
}
function keysHelpHtml() {
  const rows = SHORTCUTS.map(s => html`<tr><td><kbd>${s.keys}</kbd></td><td>${s.what}${s.view ? html` <span class="note">(Label tab)</span>` : ""}</td></tr>`);
  return html`<h3>Keyboard</h3><table>${rows}</table><p class="note">Mouse, Label tab: click adds a point to the selected lane,
    drag moves one of its points, right-click deletes one, wheel zooms, shift-drag pans; on the camera a click adds a
    point where that pixel's ray meets the road, drag pans, wheel zooms.</p>`;
}
function toggleKeysHelp(show) {
  const el = $("keys-help");
  el.hidden = show === undefined ? !el.hidden : !show;
  if (!el.hidden) setHtml(el, keysHelpHtml());
}
// Where a key belongs to the control that has the focus rather than to a shortcut.
function keyForControl(e) {
  const t = e.target, tag = (t.tagName || "").toLowerCase();
  if ((e.ctrlKey || e.metaKey) && (e.key === "s" || e.key === "S")) return false;  // Ctrl + s saves from a text field too
  if (tag === "textarea" || t.isContentEditable) return true;
  if (tag === "input") {
    const type = (t.type || "text").toLowerCase();
    if (type === "range") return e.key.startsWith("Arrow") || e.key.startsWith("Page");
    if (["checkbox", "radio", "button", "submit", "reset", "color", "file"].includes(type)) return e.key === " " || e.key === "Enter";
    return !e.altKey;  // text, number: typing
  }
  if (tag === "select") return e.key.startsWith("Arrow") || e.key === " " || e.key === "Enter";
  if (tag === "button" || tag === "summary") return e.key === " " || e.key === "Enter";
  return false;
}
export function bindKeys() {
  document.addEventListener("keydown", e => {
    if (e.key === "Escape" && !$("keys-help").hidden) { toggleKeysHelp(false); return; }
    if (keyForControl(e)) return;
    for (const s of SHORTCUTS) {
      if ((s.view && s.view !== S.view) || !s.when(e)) continue;
      e.preventDefault(); s.run(e); return;
    }
  });
  // A dropdown gives the focus back once a value is chosen (its arrow keys would take the frame keys).
  document.querySelectorAll("select").forEach(sel => sel.addEventListener("change", () => sel.blur()));
  $("keys-help").addEventListener("click", () => toggleKeysHelp(false));
  TAB_ORDER.forEach((v, i) => {
    const b = document.querySelector(`#tabs button[data-view=${v}]`);
    if (b) b.dataset.key = `Alt+${i + 1}`;
  });
}
