// The calibration as one line: the 10 values `klane import-bag --calib` takes (fx,fy,px,py,roll,pitch,yaw,x,y,z,
// as in calib_seq.txt), typed or pasted into the line field or pasted into any field of the form, instead of ten
// fields typed one by one. The values go into the form (not saved until Save), checked as the server checks them.
import { buildCalibForm } from "./forms.js";
import { S } from "./store.js";
import { $ } from "./util.js";

// text -> {values} or {error}: commas, spaces or new lines between the values, a trailing comma allowed
export function parseCalibLine(text) {
  const fields = S.info.calib_fields, ranges = S.info.calib_ranges;
  const tokens = String(text).split(/[\s,]+/).filter(Boolean);
  if (tokens.length !== fields.length) return { error: `expected ${fields.length} values (${fields.join(",")}), found ${tokens.length}` };
  const values = {};
  for (let i = 0; i < tokens.length; i++) {
    const k = fields[i], x = Number(tokens[i]), r = ranges[k];
    if (!/^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$/.test(tokens[i]) || !Number.isFinite(x)) return { error: `value ${i + 1} (${k}) is ${JSON.stringify(tokens[i])}, expected a number` };
    if ((k === "fx" || k === "fy") && x <= 0) return { error: `${k} = ${x} must be positive (pixels)` };
    if (x < r.min || x > r.max) return { error: `${k} = ${x} ${r.unit} out of range; expected ${r.min} .. ${r.max} ${r.unit}` };
    values[k] = x;
  }
  return { values };
}
function msg(text, kind) { const el = $("calib-msg"); el.textContent = text; el.className = `msg ${kind}`; }
export function takeCalibLine(text) {  // -> whether the form took the values
  if (!S.frame) return false;
  const res = parseCalibLine(text);
  if (res.error) { msg(`calibration line not taken: ${res.error}`, "error"); return false; }
  S.calibEdit = Object.assign({}, res.values); buildCalibForm();
  msg("the 10 values are in the form: check the picture, then Save", "ok");
  return true;
}
export function bindCalibLine() {
  const line = $("calib-line");
  line.addEventListener("keydown", e => { if (e.key === "Enter") { e.preventDefault(); if (takeCalibLine(line.value)) line.value = ""; } });
  line.addEventListener("change", () => { if (line.value.trim() && takeCalibLine(line.value)) line.value = ""; });
  $("calib-form").addEventListener("paste", e => {  // a whole line pasted into one number field fills them all
    const text = (e.clipboardData && e.clipboardData.getData("text")) || "";
    if (text.split(/[\s,]+/).filter(Boolean).length < 2) return;  // one number: the field takes it
    e.preventDefault(); takeCalibLine(text);
  });
}
