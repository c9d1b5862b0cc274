// SODA Lab map editor: draw walls, place start poses and targets, probe the laser, save.
// Plain JavaScript and a 2-D canvas, no build step, no CDN. The map is a grid of cells
// (0 free, 1 wall, 2 unknown; row 0 at the bottom, as GET /api/maps/{name} gives it); the
// view shows it from above with x to the right and y up, in metres. The server checks and
// stores it (server/api/editor.py): POST /api/maps/validate, PUT /api/maps/{name},
// POST /api/maps/scan (the simulator's own laser), POST /api/maps/parse (imports).
import { api } from "./api.js";
import { drawLaserFan, gridImage } from "./mapview.js";

(() => {
  const $ = (sel) => document.querySelector(sel);
  const FREE = 0, WALL = 1, UNKNOWN = 2;
  const COLORS = { [FREE]: [255, 255, 255], [WALL]: [29, 35, 48], [UNKNOWN]: [185, 191, 202] };
  const MAX_SIDE_CELLS = 4000, MAX_SIDE_M = 200;
  const UNDO_BYTES = 256 * 1024 * 1024; // undo history kept within this many bytes of diffs
  const STALE_META = ["source", "load_options", "import_notes", "path_estimates", "name", "description",
    "starts", "targets", "tasks", "robot_radius_m", "goal_radius_m", "motor"];
  const r2 = (v) => Math.round(v * 100) / 100;

  const TOOL_HINTS = {
    line: "<b>Line</b>: press where a wall starts, drag to where it ends, release. Thickness is in cells.",
    rect: "<b>Rectangle</b>: drag from one corner to the opposite one. Untick <i>filled</i> for the outline of a room.",
    brush: "<b>Brush</b>: hold the mouse button and paint freehand.",
    erase: "<b>Eraser</b>: hold the mouse button and paint free floor over walls.",
    start: "<b>Start pose</b>: click where the robot starts and drag to aim it (release to place). Drag an existing start to move it, Shift-drag to turn it.",
    target: "<b>Target</b>: click where a navigate run should go. Drag an existing target to move it.",
    probe: "<b>Probe</b>: click anywhere (drag to aim) to see the robot's disc and what its laser reads there.",
    pan: "<b>Pan</b>: drag to move the view; scroll to zoom.",
  };

  // -- the state (window.editorState exposes it to tests and the console) --------------------
  const S = {
    name: "my-room", description: "", rows: 0, cols: 0, res: 0.05, origin: [0, 0], cells: new Uint8Array(0),
    starts: {}, targets: {}, tasks: [], robotRadius: 0.2, goalRadius: 0.5, motor: null, meta: {},
    source: null, // {name, builtin} of the map this draft came from, or null
    savedAs: null, // the user map name this draft is saved as (null: not saved yet)
    dirty: false, tool: "line", paint: WALL, size: 2, filled: true,
    undo: [], redo: [], probe: null, problems: [], view: null, seq: 0, validating: false,
  };
  let img = null; // offscreen canvas: one pixel per cell, top row first (mapview.gridImage)
  let grid = null;
  let rleCache = null;

  // -- cells ---------------------------------------------------------------------------------
  function setGrid(rows, cols, res, origin, cells) {
    S.rows = rows;
    S.cols = cols;
    S.res = res;
    S.origin = [origin[0], origin[1]];
    S.cells = cells;
    grid = gridImage(rows, cols, (v) => COLORS[v] || COLORS[UNKNOWN]);
    img = grid.img;
    paintImage(0, 0, rows - 1, cols - 1);
    rleCache = null;
  }

  function paintImage(r0, c0, r1, c1) {
    grid.paint(S.cells, r0, c0, r1, c1);
  }

  function decodeRle(grid) {
    const cells = new Uint8Array(grid.rows * grid.cols);
    let k = 0;
    for (let i = 0; i < grid.rle.length; i += 2) {
      cells.fill(grid.rle[i], k, k + grid.rle[i + 1]);
      k += grid.rle[i + 1];
    }
    return cells;
  }

  function encodeRle() {
    if (rleCache) return rleCache;
    const out = [];
    const c = S.cells;
    let v = c[0], n = 0;
    for (let i = 0; i < c.length; i++) {
      if (c[i] === v) n++;
      else {
        out.push(v, n);
        v = c[i];
        n = 1;
      }
    }
    out.push(v, n);
    rleCache = { encoding: "rle", rows: S.rows, cols: S.cols, rle: out };
    return rleCache;
  }

  const cellOf = (x, y) => [Math.floor((y - S.origin[1]) / S.res), Math.floor((x - S.origin[0]) / S.res)];
  const inside = (r, c) => r >= 0 && r < S.rows && c >= 0 && c < S.cols;
  function valueAt(x, y) {
    const [r, c] = cellOf(x, y);
    return inside(r, c) ? S.cells[r * S.cols + c] : null;
  }

  // The simulator's test (soda.sim.robot.disc_overlaps): does a disc overlap a non-free cell
  // or the outside? Touching is allowed.
  function discOverlaps(x, y, radius) {
    const [ox, oy] = S.origin, res = S.res, rr = radius * radius;
    const c0 = Math.floor((x - radius - ox) / res), c1 = Math.floor((x + radius - ox) / res);
    const r0 = Math.floor((y - radius - oy) / res), r1 = Math.floor((y + radius - oy) / res);
    for (let i = r0; i <= r1; i++) {
      const cy0 = oy + i * res;
      const dy = Math.max(cy0 - y, 0, y - (cy0 + res));
      if (dy * dy >= rr) continue;
      for (let j = c0; j <= c1; j++) {
        if (inside(i, j) && S.cells[i * S.cols + j] === FREE) continue;
        const cx0 = ox + j * res;
        const dx = Math.max(cx0 - x, 0, x - (cx0 + res));
        if (dx * dx + dy * dy < rr) return true;
      }
    }
    return false;
  }

  // Why a point is no place for the robot (same words as soda/sim/map_checks.py), or "".
  function placeProblem(kind, name, x, y) {
    const at = `${kind} '${name}' at (${x.toFixed(2)}, ${y.toFixed(2)})`;
    const v = valueAt(x, y);
    if (v === null) return `${at} is outside the map`;
    if (v === WALL) return `${at} is inside a wall`;
    if (v === UNKNOWN) return `${at} is on unknown space: the robot may only stand on free space`;
    if (discOverlaps(x, y, S.robotRadius))
      return `${at} is too close to a wall: the robot's disc (radius ${S.robotRadius} m) would overlap it; move it at least ${S.robotRadius} m away`;
    return "";
  }

  // -- undo / redo: each entry holds the changed cells (diffs) and/or the places before/after --
  let edit = null; // the edit in progress: Map(index -> old value)

  function beginEdit() {
    edit = new Map();
  }

  function setCell(r, c, v) {
    if (!inside(r, c)) return;
    const i = r * S.cols + c;
    const old = S.cells[i];
    if (old === v) return;
    if (!edit.has(i)) edit.set(i, old);
    S.cells[i] = v;
  }

  function stamp(r, c, v, n) {
    const lo = -Math.floor((n - 1) / 2);
    for (let dr = lo; dr < lo + n; dr++) for (let dc = lo; dc < lo + n; dc++) setCell(r + dr, c + dc, v);
  }

  function strokeLine(a, b, v, n) {
    // Bresenham over cells, a square of n x n cells at each.
    let [r0, c0] = a;
    const [r1, c1] = b;
    const dc = Math.abs(c1 - c0), dr = -Math.abs(r1 - r0);
    const sc = c0 < c1 ? 1 : -1, sr = r0 < r1 ? 1 : -1;
    let err = dc + dr;
    for (;;) {
      stamp(r0, c0, v, n);
      if (r0 === r1 && c0 === c1) break;
      const e2 = 2 * err;
      if (e2 >= dr) {
        err += dr;
        c0 += sc;
      }
      if (e2 <= dc) {
        err += dc;
        r0 += sr;
      }
    }
  }

  function fillRect(a, b, v, n, filled) {
    const rlo = Math.min(a[0], b[0]), rhi = Math.max(a[0], b[0]);
    const clo = Math.min(a[1], b[1]), chi = Math.max(a[1], b[1]);
    for (let r = rlo; r <= rhi; r++)
      for (let c = clo; c <= chi; c++) {
        const edge = r < rlo + n || r > rhi - n || c < clo + n || c > chi - n;
        if (filled || edge) setCell(r, c, v);
      }
  }

  function endEdit(label) {
    const changed = edit;
    edit = null;
    if (!changed || !changed.size) return false;
    const idx = new Int32Array(changed.size), old = new Uint8Array(changed.size), neu = new Uint8Array(changed.size);
    let k = 0;
    let r0 = S.rows, c0 = S.cols, r1 = -1, c1 = -1;
    for (const [i, o] of changed) {
      idx[k] = i;
      old[k] = o;
      neu[k] = S.cells[i];
      k++;
      const r = Math.floor(i / S.cols), c = i % S.cols;
      r0 = Math.min(r0, r);
      r1 = Math.max(r1, r);
      c0 = Math.min(c0, c);
      c1 = Math.max(c1, c);
    }
    pushUndo({ label, cells: { idx, old, neu, box: [r0, c0, r1, c1] } });
    paintImage(r0, c0, r1, c1);
    changedDraft();
    return true;
  }

  const placesNow = () => JSON.stringify({ starts: S.starts, targets: S.targets, tasks: S.tasks });

  function changePlaces(label, fn) {
    const before = placesNow();
    fn();
    const after = placesNow();
    if (after === before) return;
    pushUndo({ label, places: { before, after } });
    changedDraft();
  }

  function pushUndo(entry) {
    S.undo.push(entry);
    S.redo = [];
    let bytes = 0;
    for (let i = S.undo.length - 1; i >= 0; i--) {
      bytes += S.undo[i].cells ? S.undo[i].cells.idx.length * 6 : 200;
      if (bytes > UNDO_BYTES) {
        S.undo.splice(0, i + 1);
        break;
      }
    }
    updateUndoButtons();
  }

  function applyEntry(entry, forward) {
    if (entry.cells) {
      const { idx, old, neu, box } = entry.cells;
      const vals = forward ? neu : old;
      for (let k = 0; k < idx.length; k++) S.cells[idx[k]] = vals[k];
      paintImage(box[0], box[1], box[2], box[3]);
    }
    if (entry.places) {
      const p = JSON.parse(forward ? entry.places.after : entry.places.before);
      S.starts = p.starts;
      S.targets = p.targets;
      S.tasks = p.tasks;
    }
  }

  function undo() {
    const e = S.undo.pop();
    if (!e) return;
    applyEntry(e, false);
    S.redo.push(e);
    say(`Undid: ${e.label}.`);
    changedDraft();
  }

  function redo() {
    const e = S.redo.pop();
    if (!e) return;
    applyEntry(e, true);
    S.undo.push(e);
    say(`Redid: ${e.label}.`);
    changedDraft();
  }

  function updateUndoButtons() {
    $("#undo-btn").disabled = !S.undo.length;
    $("#redo-btn").disabled = !S.redo.length;
    $("#undo-btn").title = S.undo.length ? `Undo ${S.undo[S.undo.length - 1].label} (Ctrl+Z)` : "Nothing to undo";
    $("#redo-btn").title = S.redo.length ? `Redo ${S.redo[S.redo.length - 1].label} (Ctrl+Y)` : "Nothing to redo";
  }

  // Anything changed: the cells' code, the lists, the checks, the probe, the links.
  function changedDraft() {
    rleCache = null;
    S.dirty = true;
    updateUndoButtons();
    renderPlaces();
    updateLinks();
    scheduleValidate();
    if (S.probe) scheduleProbe();
    draw();
  }

  // -- loading a draft -----------------------------------------------------------------------
  function loadDraft({ name, rows, cols, res, origin, cells, meta, source, savedAs, note }) {
    meta = meta || {};
    setGrid(rows, cols, res, origin, cells);
    S.name = name;
    S.description = String(meta.description || "");
    S.starts = {};
    for (const [k, v] of Object.entries(meta.starts || {})) if (Array.isArray(v) && v.length === 3) S.starts[k] = v.map(Number);
    S.targets = {};
    for (const [k, v] of Object.entries(meta.targets || {})) if (Array.isArray(v) && v.length >= 2) S.targets[k] = [+v[0], +v[1]];
    S.tasks = Array.isArray(meta.tasks) ? meta.tasks.filter((t) => Array.isArray(t) && t.length === 2).map((t) => [String(t[0]), String(t[1])]) : [];
    S.robotRadius = +meta.robot_radius_m > 0 ? +meta.robot_radius_m : 0.2;
    S.goalRadius = +meta.goal_radius_m > 0 ? +meta.goal_radius_m : 0.5;
    S.motor = meta.motor && typeof meta.motor === "object" ? meta.motor : null;
    S.meta = {};
    for (const [k, v] of Object.entries(meta)) if (!STALE_META.includes(k)) S.meta[k] = v;
    S.source = source || null;
    S.savedAs = savedAs || null;
    S.undo = [];
    S.redo = [];
    S.probe = null;
    S.problems = [];
    $("#probe-info").textContent = "";
    $("#f-name").value = name;
    $("#f-desc").value = S.description;
    $("#f-radius").value = S.robotRadius;
    $("#f-goal").value = S.goalRadius;
    $("#save-msg").textContent = "";
    $("#save-msg").className = "save-msg";
    $("#versions").textContent = "";
    S.dirty = !savedAs;
    fitView();
    updateUndoButtons();
    renderPlaces();
    updateLinks();
    updateSize();
    scheduleValidate(0);
    if (savedAs) loadVersions();
    say(note || "");
    draw();
  }

  function newRoom(name, width, height, res) {
    const cols = Math.round(width / res), rows = Math.round(height / res);
    const cells = new Uint8Array(rows * cols);
    const t = Math.max(1, Math.round(0.05 / res)); // a 5 cm border wall (at least a cell)
    for (let r = 0; r < rows; r++)
      for (let c = 0; c < cols; c++)
        if (r < t || c < t || r >= rows - t || c >= cols - t) cells[r * cols + c] = WALL;
    loadDraft({ name, rows, cols, res, origin: [0, 0], cells, meta: {},
      note: `New ${width} × ${height} m room: draw its walls, then place a start pose and a target.` });
  }

  async function openMap(name) {
    const m = await api("GET", `/api/maps/${encodeURIComponent(name)}`);
    const cells = decodeRle(m.grid);
    const builtin = !!m.builtin;
    let draftName = name;
    if (builtin) {
      const taken = new Set(state.mapNames);
      draftName = `${name}-copy`;
      for (let i = 2; taken.has(draftName); i++) draftName = `${name}-copy${i}`;
    }
    loadDraft({
      name: draftName, rows: m.grid.rows, cols: m.grid.cols, res: m.resolution, origin: m.origin, cells,
      meta: m.meta, source: { name, builtin }, savedAs: builtin ? null : name,
      note: builtin
        ? `Opened the built-in map '${name}' as a copy: your changes are saved as '${draftName}' (the built-in stays as it is).`
        : `Opened your map '${name}'.`,
    });
  }

  // -- the view: metres <-> canvas pixels (y up) ---------------------------------------------
  const canvas = () => $("#map-canvas");
  function fitView() {
    const cv = canvas();
    const w = cv.clientWidth || 800, h = cv.clientHeight || 500;
    const wm = S.cols * S.res, hm = S.rows * S.res;
    const pad = 34;
    const s = Math.max(1e-6, Math.min((w - 2 * pad) / wm, (h - 2 * pad) / hm));
    S.view = { s, tx: (w - wm * s) / 2 - S.origin[0] * s, ty: (h + hm * s) / 2 + S.origin[1] * s };
  }
  const toPx = (x, y) => [S.view.tx + x * S.view.s, S.view.ty - y * S.view.s];
  const toM = (px, py) => [(px - S.view.tx) / S.view.s, (S.view.ty - py) / S.view.s];

  function eventM(ev) {
    const rect = canvas().getBoundingClientRect();
    return toM(ev.clientX - rect.left, ev.clientY - rect.top);
  }

  // -- drawing -------------------------------------------------------------------------------
  function niceStep(pxPerM) {
    for (const s of [0.05, 0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 50, 100]) if (s * pxPerM >= 50) return s;
    return 200;
  }

  function draw() {
    const cv = canvas();
    if (!S.view || !img) return;
    const dpr = window.devicePixelRatio || 1;
    const w = cv.clientWidth, h = cv.clientHeight;
    if (cv.width !== Math.round(w * dpr) || cv.height !== Math.round(h * dpr)) {
      cv.width = Math.round(w * dpr);
      cv.height = Math.round(h * dpr);
    }
    const ctx = cv.getContext("2d");
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, w, h);
    const [ox, oy] = S.origin, wm = S.cols * S.res, hm = S.rows * S.res;
    const [x0, y0] = toPx(ox, oy + hm);
    ctx.imageSmoothingEnabled = false;
    ctx.drawImage(img, x0, y0, wm * S.view.s, hm * S.view.s);
    ctx.strokeStyle = "#9aa3b2";
    ctx.lineWidth = 1;
    ctx.strokeRect(x0 - 0.5, y0 - 0.5, wm * S.view.s + 1, hm * S.view.s + 1);
    drawMetres(ctx, w, h);
    for (const [name, t] of Object.entries(S.targets)) drawTarget(ctx, name, t);
    for (const [name, p] of Object.entries(S.starts)) drawStart(ctx, name, p, badPlace("starts", name));
    if (S.probe) drawProbe(ctx, S.probe);
    if (drag && drag.preview) drag.preview(ctx);
    if (hover && ["brush", "erase", "line", "rect"].includes(S.tool) && !drag) drawBrushCursor(ctx, hover);
  }

  function drawMetres(ctx, w, h) {
    const step = niceStep(S.view.s);
    const [ox, oy] = S.origin, wm = S.cols * S.res, hm = S.rows * S.res;
    ctx.save();
    ctx.strokeStyle = "rgba(30, 90, 200, 0.10)";
    ctx.fillStyle = "#5d6678";
    ctx.font = "11px system-ui, sans-serif";
    ctx.lineWidth = 1;
    const [, yb] = toPx(0, oy), [xl] = toPx(ox, 0);
    ctx.textAlign = "center";
    ctx.textBaseline = "top";
    for (let x = Math.ceil(ox / step) * step; x <= ox + wm + 1e-9; x += step) {
      const [px] = toPx(x, 0);
      const [, pt] = toPx(0, oy + hm);
      ctx.beginPath();
      ctx.moveTo(Math.round(px) + 0.5, pt);
      ctx.lineTo(Math.round(px) + 0.5, yb);
      ctx.stroke();
      if (yb + 16 < h) ctx.fillText(fmtM(x, step), px, yb + 4);
    }
    ctx.textAlign = "right";
    ctx.textBaseline = "middle";
    for (let y = Math.ceil(oy / step) * step; y <= oy + hm + 1e-9; y += step) {
      const [, py] = toPx(0, y);
      const [pr] = toPx(ox + wm, 0);
      ctx.beginPath();
      ctx.moveTo(xl, Math.round(py) + 0.5);
      ctx.lineTo(pr, Math.round(py) + 0.5);
      ctx.stroke();
      if (xl - 6 > 0) ctx.fillText(fmtM(y, step), xl - 5, py);
    }
    ctx.textAlign = "left";
    ctx.textBaseline = "top";
    ctx.fillText("metres · grid every " + step + " m", 8, 6);
    ctx.restore();
  }
  const fmtM = (v, step) => (step < 1 ? v.toFixed(step < 0.1 ? 2 : 1) : String(Math.round(v)));

  function label(ctx, text, px, py, color) {
    ctx.font = "600 12px system-ui, sans-serif";
    ctx.textAlign = "left";
    ctx.textBaseline = "middle";
    const wt = ctx.measureText(text).width;
    ctx.fillStyle = "rgba(255,255,255,0.85)";
    ctx.fillRect(px - 2, py - 8, wt + 4, 16);
    ctx.fillStyle = color;
    ctx.fillText(text, px, py);
  }

  function drawStart(ctx, name, p, bad) {
    const [px, py] = toPx(p[0], p[1]);
    const rpx = Math.max(4, S.robotRadius * S.view.s);
    const color = bad ? "#c0392b" : "#1e5ac8";
    ctx.save();
    ctx.fillStyle = bad ? "rgba(192,57,43,0.35)" : "rgba(30,90,200,0.30)";
    ctx.strokeStyle = color;
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.arc(px, py, rpx, 0, 2 * Math.PI);
    ctx.fill();
    ctx.stroke();
    const th = (p[2] * Math.PI) / 180;
    const len = Math.max(rpx * 1.8, 14);
    const ex = px + len * Math.cos(th), ey = py - len * Math.sin(th);
    ctx.beginPath();
    ctx.moveTo(px, py);
    ctx.lineTo(ex, ey);
    ctx.stroke();
    ctx.beginPath();
    ctx.moveTo(ex, ey);
    ctx.lineTo(ex - 7 * Math.cos(th - 0.45), ey + 7 * Math.sin(th - 0.45));
    ctx.lineTo(ex - 7 * Math.cos(th + 0.45), ey + 7 * Math.sin(th + 0.45));
    ctx.closePath();
    ctx.fillStyle = color;
    ctx.fill();
    ctx.restore();
    label(ctx, "▶ " + name, px + rpx + 4, py + rpx + 6, color);
  }

  function drawTarget(ctx, name, t) {
    const [px, py] = toPx(t[0], t[1]);
    const bad = badPlace("targets", name);
    const color = bad ? "#c0392b" : "#28a046";
    ctx.save();
    ctx.strokeStyle = color;
    ctx.setLineDash([5, 4]);
    ctx.lineWidth = 1.5;
    ctx.beginPath();
    ctx.arc(px, py, Math.max(6, S.goalRadius * S.view.s), 0, 2 * Math.PI);
    ctx.stroke();
    ctx.setLineDash([]);
    ctx.lineWidth = 2.5;
    ctx.beginPath();
    ctx.moveTo(px - 6, py - 6);
    ctx.lineTo(px + 6, py + 6);
    ctx.moveTo(px + 6, py - 6);
    ctx.lineTo(px - 6, py + 6);
    ctx.stroke();
    ctx.restore();
    label(ctx, "◎ " + name, px + 9, py - 12, color);
  }

  function drawProbe(ctx, p) {
    const [px, py] = toPx(p.pose[0], p.pose[1]);
    ctx.save();
    if (p.ranges) {
      drawLaserFan(ctx, toPx, p.pose[0], p.pose[1], p.ranges, p.angles, {
        every: 6,
        hits: true,
        maxRange: p.max_range,
        line: "rgba(235, 90, 60, 0.55)",
      });
    }
    const fits = p.fits !== false;
    const color = p.fits === undefined ? "#5d6678" : fits ? "#1f8a4c" : "#c0392b";
    ctx.fillStyle = fits ? "rgba(31,138,76,0.25)" : "rgba(192,57,43,0.35)";
    ctx.strokeStyle = color;
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.arc(px, py, Math.max(4, (p.robot_radius_m || S.robotRadius) * S.view.s), 0, 2 * Math.PI);
    ctx.fill();
    ctx.stroke();
    const th = (p.pose[2] * Math.PI) / 180, len = Math.max(S.robotRadius * S.view.s, 8);
    ctx.beginPath();
    ctx.moveTo(px, py);
    ctx.lineTo(px + len * Math.cos(th), py - len * Math.sin(th));
    ctx.stroke();
    ctx.restore();
    if (p.fits !== undefined) label(ctx, fits ? "fits" : "does not fit", px + 12, py + 14, color);
  }

  function drawBrushCursor(ctx, m) {
    const [r, c] = cellOf(m[0], m[1]);
    const n = S.size, lo = -Math.floor((n - 1) / 2);
    const [px, py] = toPx(S.origin[0] + (c + lo) * S.res, S.origin[1] + (r + lo + n) * S.res);
    ctx.save();
    ctx.strokeStyle = S.tool === "erase" || S.paint === FREE ? "#1e5ac8" : "#eb5a3c";
    ctx.lineWidth = 1;
    ctx.strokeRect(px, py, n * S.res * S.view.s, n * S.res * S.view.s);
    ctx.restore();
  }

  // A line or rectangle not yet drawn: its cells painted on a scratch copy would cost a grid
  // copy per mouse move; an outline in metres is enough to aim.
  function shapePreview(ctx, a, b, kind) {
    const color = S.paint === WALL ? "rgba(29,35,48,0.6)" : S.paint === FREE ? "rgba(30,90,200,0.35)" : "rgba(150,157,170,0.7)";
    const t = Math.max(1, S.size * S.res * S.view.s);
    const [ax, ay] = toPx(a[0], a[1]), [bx, by] = toPx(b[0], b[1]);
    ctx.save();
    if (kind === "line") {
      ctx.strokeStyle = color;
      ctx.lineWidth = t;
      ctx.lineCap = "square";
      ctx.beginPath();
      ctx.moveTo(ax, ay);
      ctx.lineTo(bx, by);
      ctx.stroke();
    } else if (S.filled) {
      ctx.fillStyle = color;
      ctx.fillRect(Math.min(ax, bx), Math.min(ay, by), Math.abs(bx - ax), Math.abs(by - ay));
    } else {
      ctx.strokeStyle = color;
      ctx.lineWidth = t;
      ctx.strokeRect(Math.min(ax, bx) + t / 2, Math.min(ay, by) + t / 2, Math.abs(bx - ax) - t, Math.abs(by - ay) - t);
    }
    const len = Math.hypot(b[0] - a[0], b[1] - a[1]);
    const text = kind === "line" ? `${len.toFixed(2)} m` : `${Math.abs(b[0] - a[0]).toFixed(2)} × ${Math.abs(b[1] - a[1]).toFixed(2)} m`;
    ctx.restore();
    label(ctx, text, bx + 10, by + 12, "#1d2330");
  }

  // -- mouse ---------------------------------------------------------------------------------
  let drag = null; // {kind, ...} while a button is held
  let hover = null;

  function onDown(ev) {
    if (!img) return;
    const m = eventM(ev);
    canvas().setPointerCapture(ev.pointerId);
    if (ev.button === 1 || ev.button === 2 || S.tool === "pan") {
      drag = { kind: "pan", px: ev.clientX, py: ev.clientY, tx: S.view.tx, ty: S.view.ty };
      canvas().classList.add("pan");
      return;
    }
    if (ev.button !== 0) return;
    const tool = S.tool;
    if (tool === "line" || tool === "rect") {
      drag = { kind: tool, a: m, b: m, preview: (ctx) => shapePreview(ctx, drag.a, drag.b, tool) };
    } else if (tool === "brush" || tool === "erase") {
      beginEdit();
      const v = tool === "erase" ? FREE : S.paint;
      const c = cellOf(m[0], m[1]);
      stamp(c[0], c[1], v, S.size);
      drag = { kind: "brush", last: c, v };
      paintLive();
    } else if (tool === "start" || tool === "target") {
      const kind = tool === "start" ? "starts" : "targets";
      const hit = nearest(kind, m);
      const name = hit || optionName();
      const old = S[kind][name];
      drag = {
        kind: tool, name, a: hit ? [old[0], old[1]] : m, moving: !!hit, heading: old && tool === "start" ? old[2] : 0,
        preview: (ctx) => {
          const p = drag.moving && drag.b ? drag.b : drag.a;
          if (tool === "start") drawStart(ctx, drag.name, [p[0], p[1], drag.heading], !!placeProblem("start", drag.name, p[0], p[1]));
          else drawTarget(ctx, drag.name, p);
        },
      };
    } else if (tool === "probe") {
      drag = { kind: "probe", a: m, heading: 0 };
      S.probe = { pose: [m[0], m[1], 0] };
      draw();
    }
  }

  function onMove(ev) {
    if (!img) return;
    const m = eventM(ev);
    hover = m;
    showCursor(m);
    if (!drag) {
      if (["brush", "erase", "line", "rect"].includes(S.tool)) draw();
      return;
    }
    if (drag.kind === "pan") {
      S.view.tx = drag.tx + (ev.clientX - drag.px);
      S.view.ty = drag.ty + (ev.clientY - drag.py);
    } else if (drag.kind === "line" || drag.kind === "rect") {
      drag.b = m;
    } else if (drag.kind === "brush") {
      const c = cellOf(m[0], m[1]);
      strokeLine(drag.last, c, drag.v, S.size);
      drag.last = c;
      paintLive();
    } else if (drag.kind === "start") {
      // A new start: drag to aim it. An existing one: drag to move it, Shift-drag to turn it.
      if (drag.moving && !ev.shiftKey) drag.b = m;
      else if (aimed(drag.b || drag.a, m)) drag.heading = headingTo(drag.b || drag.a, m);
    } else if (drag.kind === "probe") {
      if (aimed(drag.a, m)) drag.heading = headingTo(drag.a, m);
      S.probe = { pose: [drag.a[0], drag.a[1], drag.heading] };
    } else if (drag.kind === "target") {
      if (drag.moving) drag.b = m;
    }
    draw();
  }

  const headingTo = (a, m) => r2((Math.atan2(m[1] - a[1], m[0] - a[0]) * 180) / Math.PI);
  const aimed = (a, m) => Math.hypot(m[0] - a[0], m[1] - a[1]) * S.view.s > 6;

  function onUp(ev) {
    if (!drag) return;
    const d = drag;
    drag = null;
    canvas().classList.remove("pan");
    const m = eventM(ev);
    if (d.kind === "line" || d.kind === "rect") {
      beginEdit();
      const a = cellOf(d.a[0], d.a[1]), b = cellOf(m[0], m[1]);
      if (d.kind === "line") strokeLine(a, b, S.paint, S.size);
      else fillRect(a, b, S.paint, S.size, S.filled);
      const what = S.paint === WALL ? "wall" : S.paint === FREE ? "free space" : "unknown space";
      if (endEdit(`${d.kind === "line" ? "line" : "rectangle"} of ${what}`)) say("");
    } else if (d.kind === "brush") {
      endEdit(d.v === FREE && S.tool === "erase" ? "erasing" : "brush stroke");
    } else if (d.kind === "start") {
      const p = d.moving ? d.b || d.a : d.a;
      placeStart(d.name, r2(p[0]), r2(p[1]), d.heading, d.moving);
    } else if (d.kind === "target") {
      const p = d.moving ? d.b || d.a : d.a;
      placeTarget(d.name, r2(p[0]), r2(p[1]), d.moving);
    } else if (d.kind === "probe") {
      probe([r2(d.a[0]), r2(d.a[1]), d.heading]);
    }
    draw();
  }

  let liveTimer = 0;
  function paintLive() {
    // Repaint the strokes' cells at most once a frame while the brush moves.
    if (liveTimer) return;
    liveTimer = requestAnimationFrame(() => {
      liveTimer = 0;
      if (!edit || !edit.size) return;
      let r0 = S.rows, c0 = S.cols, r1 = -1, c1 = -1;
      for (const i of edit.keys()) {
        const r = Math.floor(i / S.cols), c = i % S.cols;
        if (r < r0) r0 = r;
        if (r > r1) r1 = r;
        if (c < c0) c0 = c;
        if (c > c1) c1 = c;
      }
      paintImage(r0, c0, r1, c1);
      draw();
    });
  }

  function onWheel(ev) {
    if (!img) return;
    ev.preventDefault();
    const rect = canvas().getBoundingClientRect();
    const px = ev.clientX - rect.left, py = ev.clientY - rect.top;
    const [mx, my] = toM(px, py);
    const k = Math.exp(-ev.deltaY * 0.0015);
    S.view.s = Math.min(2000, Math.max(0.5, S.view.s * k));
    S.view.tx = px - mx * S.view.s;
    S.view.ty = py + my * S.view.s;
    draw();
  }

  function nearest(kind, m) {
    let best = null, bd = Infinity;
    for (const [name, p] of Object.entries(S[kind])) {
      const d = Math.hypot(p[0] - m[0], p[1] - m[1]) * S.view.s;
      if (d < Math.max(10, S.robotRadius * S.view.s) && d < bd) {
        best = name;
        bd = d;
      }
    }
    return best;
  }

  function showCursor(m) {
    const v = valueAt(m[0], m[1]);
    const what = v === null ? "outside the map" : ["free", "wall", "unknown"][v];
    $("#cursor-pos").textContent = `x ${m[0].toFixed(2)} m, y ${m[1].toFixed(2)} m · ${what}`;
  }

  // -- starts, targets, tasks ----------------------------------------------------------------
  function nextName(prefix, taken) {
    for (let i = 1; ; i++) if (!(prefix + i in taken)) return prefix + i;
  }

  function optionName() {
    const el = $("#opt-name");
    const kind = S.tool === "start" ? "starts" : "targets";
    const v = el && el.value.trim();
    return v || nextName(S.tool === "start" ? "start" : "target", S[kind]);
  }

  const NAME_RE = /^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$/;

  function placeStart(name, x, y, heading, moving) {
    if (!NAME_RE.test(name)) return refuse(`The name '${name}' is not allowed: use letters, digits, '_' or '-'.`);
    const why = placeProblem("start", name, x, y);
    if (why) return refuse(`Refused: ${why}. Click on free (white) space at least ${S.robotRadius} m from any wall.`);
    const existed = name in S.starts;
    changePlaces(`${moving ? "moving" : "placing"} start '${name}'`, () => (S.starts[name] = [x, y, heading]));
    say(`${existed ? "Moved" : "Placed"} start '${name}' at (${x.toFixed(2)}, ${y.toFixed(2)}), heading ${heading.toFixed(0)}°.`, "ok");
    refreshOptionName();
  }

  function placeTarget(name, x, y, moving) {
    if (!NAME_RE.test(name)) return refuse(`The name '${name}' is not allowed: use letters, digits, '_' or '-'.`);
    const v = valueAt(x, y);
    const at = `target '${name}' at (${x.toFixed(2)}, ${y.toFixed(2)})`;
    let why = v === null ? `${at} is outside the map` : v === WALL ? `${at} is inside a wall` : v === UNKNOWN ? `${at} is on unknown space: put it on free space` : "";
    if (!why && discOverlaps(x, y, S.robotRadius - 1e-9)) why = `${at} is closer to a wall than the robot's radius (${S.robotRadius} m): the robot could never stand on it`;
    if (why) return refuse(`Refused: ${why}.`);
    const existed = name in S.targets;
    changePlaces(`${moving ? "moving" : "placing"} target '${name}'`, () => (S.targets[name] = [x, y]));
    say(`${existed ? "Moved" : "Placed"} target '${name}' at (${x.toFixed(2)}, ${y.toFixed(2)}).`, "ok");
    refreshOptionName();
  }

  function refuse(text) {
    say(text, "error");
    draw();
  }

  function renderPlaces() {
    const list = (kind, el, empty) => {
      el.textContent = "";
      const names = Object.keys(S[kind]);
      $(empty).hidden = names.length > 0;
      for (const name of names) {
        const p = S[kind][name];
        const li = document.createElement("li");
        li.dataset.name = name;
        if (badPlace(kind, name)) li.className = "bad";
        const dot = document.createElement("i");
        dot.className = "dot " + (kind === "starts" ? "start" : "target");
        const input = document.createElement("input");
        input.value = name;
        input.setAttribute("aria-label", `Name of ${kind === "starts" ? "start" : "target"} ${name}`);
        input.addEventListener("change", () => rename(kind, name, input.value.trim(), input));
        const where = document.createElement("span");
        where.className = "where";
        where.textContent = `(${p[0].toFixed(2)}, ${p[1].toFixed(2)})` + (kind === "starts" ? ` ${Math.round(((((p[2] + 180) % 360) + 360) % 360) - 180)}°` : "");
        const problem = badPlace(kind, name);
        if (problem) where.title = problem;
        const del = document.createElement("button");
        del.type = "button";
        del.textContent = "×";
        del.title = "Remove";
        del.setAttribute("aria-label", `Remove ${name}`);
        del.addEventListener("click", () =>
          changePlaces(`removing '${name}'`, () => {
            delete S[kind][name];
            S.tasks = S.tasks.filter((t) => (kind === "starts" ? t[0] !== name : t[1] !== name));
          }),
        );
        li.append(dot, input, where, del);
        el.appendChild(li);
      }
    };
    list("starts", $("#start-list"), "#start-empty");
    list("targets", $("#target-list"), "#target-empty");
    const tl = $("#task-list");
    tl.textContent = "";
    S.tasks.forEach((t, i) => {
      const li = document.createElement("li");
      const where = document.createElement("span");
      where.className = "where";
      where.textContent = `${i + 1}. ${t[0]} → ${t[1]}`;
      if (badPlace("tasks", i)) li.className = "bad";
      const del = document.createElement("button");
      del.type = "button";
      del.textContent = "×";
      del.title = "Remove this task";
      del.addEventListener("click", () => changePlaces(`removing task ${i + 1}`, () => S.tasks.splice(i, 1)));
      li.append(where, del);
      tl.appendChild(li);
    });
    fillSelect($("#task-start"), Object.keys(S.starts), "start");
    fillSelect($("#task-target"), [...Object.keys(S.targets)], "target");
  }

  function fillSelect(sel, names, what) {
    const keep = sel.value;
    sel.textContent = "";
    if (!names.length) sel.add(new Option(`(no ${what} yet)`, ""));
    for (const n of names) sel.add(new Option(n, n));
    if (names.includes(keep)) sel.value = keep;
  }

  function rename(kind, old, neu, input) {
    if (neu === old) return;
    if (!NAME_RE.test(neu) || neu in S[kind]) {
      refuse(neu in S[kind] ? `There is already a ${kind === "starts" ? "start" : "target"} '${neu}'.` : `The name '${neu}' is not allowed: use letters, digits, '_' or '-'.`);
      input.value = old;
      return;
    }
    changePlaces(`renaming '${old}'`, () => {
      const out = {};
      for (const [k, v] of Object.entries(S[kind])) out[k === old ? neu : k] = v;
      S[kind] = out;
      S.tasks = S.tasks.map((t) => (kind === "starts" ? [t[0] === old ? neu : t[0], t[1]] : [t[0], t[1] === old ? neu : t[1]]));
    });
  }

  function addTask() {
    const s = $("#task-start").value, t = $("#task-target").value;
    if (!s || !t) return refuse("A task needs a start pose and a target: place them first.");
    if (S.tasks.some((x) => x[0] === s && x[1] === t)) return refuse(`The task ${s} → ${t} is there already.`);
    changePlaces(`adding task ${s} → ${t}`, () => S.tasks.push([s, t]));
  }

  // -- the server: checks, probe, save -------------------------------------------------------
  function draft() {
    const body = {
      grid: encodeRle(), resolution: S.res, origin: S.origin, starts: S.starts, targets: S.targets,
      tasks: S.tasks, description: $("#f-desc").value, robot_radius_m: S.robotRadius, goal_radius_m: S.goalRadius,
      meta: S.meta,
    };
    if (S.motor) body.motor = S.motor;
    return body;
  }

  let validateTimer = 0;
  function scheduleValidate(delay = 450) {
    clearTimeout(validateTimer);
    validateTimer = setTimeout(validate, delay);
  }

  async function validate() {
    const seq = ++S.seq;
    S.validating = true;
    try {
      const res = await api("POST", "/api/maps/validate", { ...draft(), name: $("#f-name").value.trim() });
      if (seq !== S.seq) return;
      showProblems(res.problems);
    } catch (e) {
      if (seq === S.seq) showProblems([{ loc: ["body"], msg: "Could not check the map: " + e.message, severity: "error" }]);
    } finally {
      if (seq === S.seq) S.validating = false;
    }
  }

  function showProblems(problems) {
    S.problems = problems || [];
    const ul = $("#checks");
    ul.textContent = "";
    $(".field-error[data-field=name]").textContent = "";
    const errors = S.problems.filter((p) => p.severity === "error");
    if (!errors.length) {
      const li = document.createElement("li");
      li.className = "ok";
      li.textContent = "✓ Ready to save: there is room for the robot and every start and target is clear of walls.";
      ul.appendChild(li);
    }
    for (const p of S.problems) {
      const li = document.createElement("li");
      li.className = p.severity;
      li.textContent = (p.severity === "error" ? "✕ " : "! ") + p.msg;
      li.dataset.loc = (p.loc || []).slice(1).join(".");
      ul.appendChild(li);
      if (p.loc && p.loc[1] === "name" && p.severity === "error") $(".field-error[data-field=name]").textContent = p.msg;
    }
    renderPlaces();
    draw();
  }

  // A start, target or task that the last check found wrong: its message, else "".
  function badPlace(kind, name) {
    for (const p of S.problems) {
      if (p.severity === "error" && p.loc && p.loc[1] === kind && String(p.loc[2]) === String(name)) return p.msg;
    }
    return "";
  }

  let probeTimer = 0;
  function scheduleProbe() {
    clearTimeout(probeTimer);
    probeTimer = setTimeout(() => S.probe && probe(S.probe.pose), 300);
  }

  async function probe(pose) {
    S.probe = { pose };
    draw();
    const info = $("#probe-info");
    try {
      const res = await api("POST", "/api/maps/scan", {
        grid: encodeRle(), resolution: S.res, origin: S.origin, robot_radius_m: S.robotRadius,
        pose: { x: pose[0], y: pose[1], theta_deg: pose[2] }, // the API's Pose
      });
      S.probe = { ...res, pose }; // the editor draws poses as rows [x, y, theta_deg]
      info.className = "probe-info " + (res.fits ? "fits" : "nofit");
      const hit = res.ranges.filter((r) => r < res.max_range);
      const nearest = hit.length ? Math.min(...hit) : null;
      info.textContent =
        `Probe at (${pose[0].toFixed(2)}, ${pose[1].toFixed(2)}), heading ${Math.round(pose[2])}°: ${res.message} ` +
        `Laser: ${hit.length} of ${res.ranges.length} beams hit a wall within ${res.max_range} m` +
        (nearest !== null ? `, the nearest at ${nearest.toFixed(2)} m.` : ".");
    } catch (e) {
      S.probe = null;
      info.className = "probe-info nofit";
      info.textContent = "Probe: " + e.message;
    }
    draw();
  }

  async function save() {
    const name = $("#f-name").value.trim();
    const msg = $("#save-msg");
    if (!NAME_RE.test(name)) {
      // Said here: a name with '/' or '..' would not even reach the save endpoint.
      msg.className = "save-msg error";
      msg.textContent = `Not saved: the name '${name}' is not allowed. Use 1-64 letters, digits, '_' or '-', starting with a letter or digit (no dots, slashes or spaces).`;
      return;
    }
    msg.className = "save-msg";
    msg.textContent = "Saving…";
    $("#save-btn").disabled = true;
    try {
      let res;
      try {
        res = await api("PUT", `/api/maps/${encodeURIComponent(name)}`, { ...draft(), overwrite: false });
      } catch (e) {
        if (e.status === 409 && /exists already/.test(e.message)) {
          const ok = window.confirm(`A map named '${name}' exists already.\n\nReplace it with this one? The current version is kept on the server (you can download it later).`);
          if (!ok) {
            msg.textContent = `Not saved: '${name}' exists. Choose another name, or save again and confirm to replace it.`;
            msg.className = "save-msg error";
            return;
          }
          res = await api("PUT", `/api/maps/${encodeURIComponent(name)}`, { ...draft(), overwrite: true });
        } else throw e;
      }
      S.savedAs = name;
      S.name = name;
      S.dirty = false;
      S.source = { name, builtin: false };
      const warn = (res.warnings || []).map((w) => w.msg);
      msg.className = "save-msg ok";
      msg.textContent = res.previous_version
        ? `Saved: '${name}' replaced; its previous version is kept as version ${res.previous_version}.`
        : `Saved as your map '${name}'. It is listed on the Runs page now.`;
      if (warn.length) msg.textContent += " Note: " + warn.join("; ") + ".";
      const url = new URL(location.href);
      url.searchParams.set("map", name);
      history.replaceState(null, "", url);
      await loadMapList();
      loadVersions();
      updateLinks();
    } catch (e) {
      msg.className = "save-msg error";
      if (e.status === 422 && e.data && Array.isArray(e.data.detail)) {
        msg.textContent = "Not saved: " + e.data.detail.map((d) => d.msg).join("; ") + ".";
        showProblems(e.data.detail.map((d) => ({ loc: d.loc, msg: d.msg, severity: "error" })));
      } else msg.textContent = "Not saved: " + e.message;
    } finally {
      $("#save-btn").disabled = false;
    }
  }

  async function loadVersions() {
    const el = $("#versions");
    if (!S.savedAs) {
      el.textContent = "";
      return;
    }
    try {
      const res = await api("GET", `/api/maps/${encodeURIComponent(S.savedAs)}/versions`);
      el.textContent = "";
      if (!res.versions.length) return;
      el.append(`Earlier versions kept: `);
      res.versions.slice(-5).forEach((v, i) => {
        const a = document.createElement("a");
        a.href = v.download;
        a.textContent = `v${v.version}`;
        a.title = `Replaced ${new Date(v.saved).toLocaleString()}: download it`;
        if (i) el.append(", ");
        el.append(a);
      });
      el.append(" (download).");
    } catch (_) {
      el.textContent = "";
    }
  }

  function updateLinks() {
    const saved = S.savedAs && !S.dirty;
    $("#doc-name").textContent = S.savedAs || $("#f-name").value.trim() || S.name;
    const pill = $("#doc-state");
    if (saved) pill.textContent = "saved";
    else if (S.savedAs) pill.textContent = "unsaved changes";
    else if (S.source && S.source.builtin) pill.textContent = `copy of the built-in '${S.source.name}', not saved yet`;
    else pill.textContent = "not saved yet";
    pill.className = "pill " + (saved ? "saved" : "unsaved");
    const run = $("#run-link"), dl = $("#download-link");
    run.setAttribute("aria-disabled", saved ? "false" : "true");
    dl.setAttribute("aria-disabled", S.savedAs ? "false" : "true");
    if (S.savedAs) {
      run.href = "/?map=" + encodeURIComponent(S.savedAs);
      dl.href = `/api/maps/${encodeURIComponent(S.savedAs)}/download`;
      dl.textContent = `Download '${S.savedAs}' (ROS YAML + PGM, .zip)` + (S.dirty ? ": the last saved version" : "");
    }
    run.title = saved ? `Go to the Runs page with '${S.savedAs}' chosen` : "Save the map first";
    $("#save-btn").textContent = S.savedAs && S.savedAs === $("#f-name").value.trim() ? `Save changes to '${S.savedAs}'` : "Save as my map";
  }

  function updateSize() {
    $("#map-size").textContent =
      `${(S.cols * S.res).toFixed(2)} × ${(S.rows * S.res).toFixed(2)} m · ${S.cols} × ${S.rows} cells of ${S.res} m`;
    updateSizeLabel();
  }

  function updateSizeLabel() {
    $("#size-m").textContent = `cells = ${(S.size * S.res).toFixed(S.size * S.res < 0.1 ? 3 : 2)} m`;
  }

  function say(text, kind) {
    const el = $("#msg");
    el.textContent = text || "";
    el.className = "edit-msg" + (kind ? " " + kind : "");
  }

  // -- tools and forms -----------------------------------------------------------------------
  function setTool(tool) {
    S.tool = tool;
    if (!$("#msg").classList.contains("error")) say("");
    for (const b of document.querySelectorAll("#tools button")) b.classList.toggle("active", b.dataset.tool === tool);
    $("#tool-hint").innerHTML = TOOL_HINTS[tool];
    const opts = $("#tool-options");
    opts.textContent = "";
    if (tool === "rect") {
      const l = document.createElement("label");
      l.className = "inline";
      l.innerHTML = `<input type="checkbox" id="opt-filled" ${S.filled ? "checked" : ""}/> filled`;
      opts.appendChild(l);
      l.querySelector("input").addEventListener("change", (e) => (S.filled = e.target.checked));
    } else if (tool === "start" || tool === "target") {
      const l = document.createElement("label");
      l.className = "inline";
      l.innerHTML = `Name of the next ${tool} <input type="text" id="opt-name" autocomplete="off" />`;
      opts.appendChild(l);
      refreshOptionName();
    }
    $("#paint").style.visibility = ["line", "rect", "brush"].includes(tool) ? "visible" : "hidden";
    $("#f-size").parentElement.style.visibility = ["line", "rect", "brush", "erase"].includes(tool) ? "visible" : "hidden";
    canvas().classList.toggle("pan", tool === "pan");
    draw();
  }

  function refreshOptionName() {
    const el = $("#opt-name");
    if (!el) return;
    const kind = S.tool === "start" ? "starts" : "targets";
    if (!el.value.trim() || el.value.trim() in S[kind]) el.value = nextName(S.tool === "start" ? "start" : "target", S[kind]);
  }

  function setPaint(v) {
    S.paint = v;
    for (const b of document.querySelectorAll("#paint button")) b.classList.toggle("active", +b.dataset.paint === v);
  }

  function showTab(tab) {
    for (const b of document.querySelectorAll(".tabs button")) b.classList.toggle("active", b.dataset.tab === tab);
    for (const f of document.querySelectorAll("[data-pane]")) f.hidden = f.dataset.pane !== tab;
  }

  const state = { mapNames: [], maps: [] };
  async function loadMapList() {
    try {
      const res = await api("GET", "/api/maps");
      state.maps = res.maps || [];
      state.mapNames = state.maps.map((m) => m.name);
      const sel = $("#o-map");
      const keep = sel.value;
      sel.textContent = "";
      const mine = document.createElement("optgroup");
      mine.label = "Your maps";
      const builtin = document.createElement("optgroup");
      builtin.label = "Built-in (opens as a copy)";
      for (const m of state.maps) {
        const size = ` (${(+m.width_m).toFixed(0)} × ${(+m.height_m).toFixed(0)} m)`;
        (m.builtin ? builtin : mine).appendChild(new Option(m.name + size, m.name));
      }
      if (!mine.children.length) {
        const none = new Option("(none saved yet)", "");
        none.disabled = true;
        mine.appendChild(none);
      }
      sel.append(mine, builtin);
      if (state.mapNames.includes(keep)) sel.value = keep;
    } catch (e) {
      say("Could not list the maps: " + e.message, "error");
    }
  }

  function confirmDiscard() {
    return !S.dirty || !S.undo.length || window.confirm("Your changes to this map are not saved. Discard them?");
  }

  async function onNew(ev) {
    ev.preventDefault();
    const err = $(".field-error[data-field=new]");
    err.textContent = "";
    const name = $("#n-name").value.trim(), w = +$("#n-width").value, h = +$("#n-height").value, res = +$("#n-res").value;
    let why = "";
    if (!NAME_RE.test(name)) why = "Name: use 1-64 letters, digits, '_' or '-', starting with a letter or digit.";
    else if (!(res >= 0.005 && res <= 1)) why = "Resolution: between 0.005 and 1 m per cell.";
    else if (!(w > 0 && h > 0)) why = "Width and height: positive numbers of metres.";
    else if (w > MAX_SIDE_M || h > MAX_SIDE_M) why = `The map is too big: at most ${MAX_SIDE_M} m a side.`;
    else if (Math.round(w / res) > MAX_SIDE_CELLS || Math.round(h / res) > MAX_SIDE_CELLS)
      why = `The map is too big: ${Math.round(w / res)} × ${Math.round(h / res)} cells; at most ${MAX_SIDE_CELLS} cells a side: use a coarser resolution.`;
    else if (Math.round(w / res) < 3 || Math.round(h / res) < 3) why = "The map needs at least 3 cells a side.";
    if (why) {
      err.textContent = why;
      return;
    }
    if (!confirmDiscard()) return;
    newRoom(name, w, h, res);
    const url = new URL(location.href);
    url.searchParams.delete("map");
    history.replaceState(null, "", url);
  }

  async function onOpen(ev) {
    ev.preventDefault();
    const name = $("#o-map").value;
    if (!name || !confirmDiscard()) return;
    try {
      await openMap(name);
    } catch (e) {
      say("Could not open the map: " + e.message, "error");
    }
  }

  function showImportKind() {
    const kind = $("#i-kind").value;
    for (const el of document.querySelectorAll("[data-imp]")) el.hidden = !el.dataset.imp.split(" ").includes(kind);
  }

  async function onImport(ev) {
    ev.preventDefault();
    const err = $(".field-error[data-field=import]");
    err.textContent = "";
    const kind = $("#i-kind").value;
    const fd = new FormData();
    const image = $("#i-image").files[0];
    if (!image) return void (err.textContent = "Choose the image file.");
    fd.append("image", image);
    if (kind === "ros") {
      const y = $("#i-yaml").files[0];
      if (!y) return void (err.textContent = "Choose the YAML file.");
      fd.append("yaml", y);
    } else if (kind === "stage") {
      const w = $("#i-world").files[0];
      if (!w) return void (err.textContent = "Choose the .world file.");
      fd.append("world", w);
      if ($("#i-res").value) fd.append("resolution", $("#i-res").value);
    } else {
      if (!$("#i-res").value) return void (err.textContent = "A plain image needs its resolution in metres per pixel (e.g. 0.05).");
      fd.append("resolution", $("#i-res").value);
    }
    if (!confirmDiscard()) return;
    $("#import-btn").disabled = true;
    try {
      const res = await api("POST", "/api/maps/parse", fd);
      loadDraft({
        name: res.name, rows: res.grid.rows, cols: res.grid.cols, res: res.resolution, origin: res.origin,
        cells: decodeRle(res.grid), meta: res.meta,
        note: `Imported '${res.name}' for editing (${res.cells[0]} × ${res.cells[1]} cells): nothing is saved until you press Save.`,
      });
      const notes = $("#import-notes");
      notes.textContent = "";
      for (const n of res.notes || []) {
        const li = document.createElement("li");
        li.textContent = n;
        notes.appendChild(li);
      }
    } catch (e) {
      err.textContent = "Could not import: " + e.message;
    } finally {
      $("#import-btn").disabled = false;
    }
  }

  function onKey(ev) {
    const t = ev.target;
    const typing = t && (t.tagName === "INPUT" || t.tagName === "TEXTAREA" || t.tagName === "SELECT");
    const mod = ev.ctrlKey || ev.metaKey;
    if (mod && !typing && ev.key.toLowerCase() === "z") {
      ev.preventDefault();
      if (ev.shiftKey) redo();
      else undo();
      return;
    }
    if (mod && !typing && ev.key.toLowerCase() === "y") {
      ev.preventDefault();
      redo();
      return;
    }
    if (typing || mod || ev.altKey) return;
    const tools = { l: "line", r: "rect", b: "brush", e: "erase", s: "start", t: "target", p: "probe", h: "pan" };
    const k = ev.key.toLowerCase();
    if (tools[k]) setTool(tools[k]);
    else if (k === "[" || k === "]") {
      S.size = Math.max(1, Math.min(50, S.size + (k === "]" ? 1 : -1)));
      $("#f-size").value = S.size;
      updateSizeLabel();
      draw();
    }
  }

  // -- wiring --------------------------------------------------------------------------------
  function init() {
    const cv = canvas();
    cv.addEventListener("pointerdown", onDown);
    cv.addEventListener("pointermove", onMove);
    cv.addEventListener("pointerup", onUp);
    cv.addEventListener("pointerleave", () => {
      hover = null;
      draw();
    });
    cv.addEventListener("wheel", onWheel, { passive: false });
    cv.addEventListener("contextmenu", (e) => e.preventDefault());
    new ResizeObserver(() => draw()).observe($("#canvas-wrap"));
    for (const b of document.querySelectorAll("#tools button")) b.addEventListener("click", () => setTool(b.dataset.tool));
    for (const b of document.querySelectorAll("#paint button")) b.addEventListener("click", () => setPaint(+b.dataset.paint));
    for (const b of document.querySelectorAll(".tabs button")) b.addEventListener("click", () => showTab(b.dataset.tab));
    $("#f-size").addEventListener("input", () => {
      S.size = Math.max(1, Math.min(50, Math.round(+$("#f-size").value) || 1));
      updateSizeLabel();
    });
    $("#f-radius").addEventListener("change", () => {
      const v = +$("#f-radius").value;
      if (v > 0 && v <= 5) {
        S.robotRadius = v;
        changedDraft();
      }
    });
    $("#f-goal").addEventListener("change", () => {
      const v = +$("#f-goal").value;
      if (v > 0) {
        S.goalRadius = v;
        changedDraft();
      }
    });
    $("#f-name").addEventListener("input", () => {
      updateLinks();
      scheduleValidate();
    });
    $("#f-desc").addEventListener("input", () => {
      S.dirty = true;
      updateLinks();
    });
    $("#undo-btn").addEventListener("click", undo);
    $("#redo-btn").addEventListener("click", redo);
    $("#fit-btn").addEventListener("click", () => {
      fitView();
      draw();
    });
    $("#task-add").addEventListener("click", addTask);
    $("#save-btn").addEventListener("click", save);
    $("#new-form").addEventListener("submit", onNew);
    $("#open-form").addEventListener("submit", onOpen);
    $("#import-form").addEventListener("submit", onImport);
    $("#i-kind").addEventListener("change", showImportKind);
    document.addEventListener("keydown", onKey);
    window.addEventListener("beforeunload", (e) => {
      if (S.dirty && S.undo.length) {
        e.preventDefault();
        e.returnValue = "";
      }
    });
    setPaint(WALL);
    setTool("line");
    showImportKind();
    const n = $("#n-width"), nh = $("#n-height"), nr = $("#n-res");
    const cellsHint = () => {
      const c = Math.round(+n.value / +nr.value), r = Math.round(+nh.value / +nr.value);
      $("#n-hint").textContent = `An empty room with a wall round it: ${isFinite(c) ? c : "?"} × ${isFinite(r) ? r : "?"} cells. At most ${MAX_SIDE_CELLS} cells and ${MAX_SIDE_M} m a side.`;
    };
    for (const el of [n, nh, nr]) el.addEventListener("input", cellsHint);
    cellsHint();

    const want = new URLSearchParams(location.search).get("map");
    loadMapList().then(async () => {
      if (want) {
        try {
          await openMap(want);
          showTab("open");
          $("#o-map").value = want;
          return;
        } catch (e) {
          say(`Could not open the map '${want}': ${e.message}`, "error");
        }
      }
      if (!img) newRoom("my-room", 10, 8, 0.05);
    });
  }

  // Tests and curious users can reach the editor from the console.
  window.editorState = {
    S,
    api,
    toClient(x, y) {
      const rect = canvas().getBoundingClientRect();
      const [px, py] = toPx(x, y);
      return { x: rect.left + px, y: rect.top + py };
    },
    cellAt: valueAt,
    encodeRle,
    setTool,
    get ready() {
      return !!img && !S.validating;
    },
  };
  if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", init);
  else init();
})();
