// Weights files as `toonface animate --weights` reads them (apps/animate.py, read_weights):
// CSV: a header of names (ARKit names, visemes, headYaw/headPitch/headRoll in degrees, optional
// `time` in seconds or `frame`), one row per frame, `#` lines and blank lines skipped;
// JSON: a list of {name: weight} objects or {"fps": 30, "frames": [...]}, frames may carry "time".
// Returns {names, frames: [{name: value}], fps}; throws an Error naming the row on bad input.
export const HEAD_COLUMNS = ["headYaw", "headPitch", "headRoll"];
const TIME_COLUMNS = new Set(["time", "frame"]);
const IGNORED = new Set(["_neutral"]);
const DEFAULT_FPS = 30;

function num(text, where) {
  const v = typeof text === "number" ? text : Number(String(text).trim());
  if (String(text).trim() === "" || !Number.isFinite(v)) throw new Error(`${where}: ${JSON.stringify(text)} is not a number`);
  return v;
}

function fpsFromTimes(times) {
  if (times.length < 2) return null;
  const fps = (times.length - 1) / (times[times.length - 1] - times[0]);
  if (!(fps > 0 && fps <= 1000)) throw new Error(`the 'time' column gives ${fps} frames per second`);
  return fps;
}

function splitCSV(line) {
  const out = [];
  let cell = "", quoted = false;
  for (let i = 0; i < line.length; i++) {
    const c = line[i];
    if (quoted) {
      if (c === '"' && line[i + 1] === '"') { cell += '"'; i++; }
      else if (c === '"') quoted = false;
      else cell += c;
    } else if (c === '"') quoted = true;
    else if (c === ",") { out.push(cell); cell = ""; }
    else cell += c;
  }
  out.push(cell);
  return out.map((s) => s.trim());
}

function parseCSV(text) {
  const lines = text.split(/\r?\n/).map((l, i) => [i + 1, l]).filter(([, l]) => l.trim() && !l.trim().startsWith("#"));
  if (!lines.length) throw new Error("empty (expected a header row of names, then one row per frame)");
  const header = splitCSV(lines[0][1]);
  if (header.some((h) => !h)) throw new Error(`line ${lines[0][0]}: an empty column name`);
  if (new Set(header).size !== header.length) throw new Error(`line ${lines[0][0]}: a column name appears twice`);
  if (lines.length < 2) throw new Error("a header but no frames");
  const frames = [], times = [];
  for (const [n, line] of lines.slice(1)) {
    const row = splitCSV(line);
    if (row.length !== header.length) throw new Error(`line ${n}: ${row.length} values for ${header.length} columns`);
    const frame = {};
    header.forEach((h, c) => {
      const v = num(row[c], `line ${n}, column ${h}`);
      if (h === "time") times.push(v);
      else if (!TIME_COLUMNS.has(h) && !IGNORED.has(h)) frame[h] = v;
    });
    frames.push(frame);
  }
  const names = header.filter((h) => !TIME_COLUMNS.has(h) && !IGNORED.has(h));
  return { names, frames, fps: fpsFromTimes(times) };
}

function parseJSON(text) {
  let data;
  try { data = JSON.parse(text); } catch (e) { throw new Error(`not valid JSON (${e.message})`); }
  let fps = null, frames = data;
  if (data && !Array.isArray(data) && typeof data === "object") {
    if (!("frames" in data)) throw new Error('a JSON object needs a "frames" list (and optionally "fps")');
    if (data.fps != null) fps = num(data.fps, '"fps"');
    frames = data.frames;
  }
  if (!Array.isArray(frames) || !frames.length) throw new Error("expected a non-empty list of frames ({name: weight} objects)");
  const names = [], times = [];
  const out = frames.map((f, i) => {
    if (!f || typeof f !== "object" || Array.isArray(f)) throw new Error(`frame ${i}: expected an object {name: weight}`);
    const frame = {};
    for (const [k, v] of Object.entries(f)) {
      if (k === "time") { times.push(num(v, `frame ${i}, "time"`)); continue; }
      if (TIME_COLUMNS.has(k) || IGNORED.has(k)) continue;
      frame[k] = num(v, `frame ${i}, ${JSON.stringify(k)}`);
      if (!names.includes(k)) names.push(k);
    }
    return frame;
  });
  if (times.length && times.length !== frames.length) throw new Error(`"time" is given for ${times.length} of ${frames.length} frames (all or none)`);
  return { names, frames: out, fps: fps ?? fpsFromTimes(times) };
}

export function parseWeights(text, filename = "") {
  text = text.replace(/^\uFEFF/, "");
  const first = text.trimStart()[0];
  const parsed = filename.toLowerCase().endsWith(".json") || first === "[" || first === "{" ? parseJSON(text) : parseCSV(text);
  parsed.fps = parsed.fps || DEFAULT_FPS;
  return parsed;
}
