// SODA Lab page, runs as records (issue 16): names and tags, the list's filters, deletion,
// a link to one run (/?run=ID), the compare view (overlaid curves, smoothing, mean ± s.e.)
// and the A1-vs-A0 view. An ES module, no build step: lab.js imports `records` and calls its
// hooks (keep, decorate, describe, onSelect, wire; also window.sodaRecords, for the console);
// lab.js's window.sodaLab is what this reads of the page's state. The numbers come from
// GET /api/compare and GET /api/runs/{id}/greedy (server/api/records.py).
import { api } from "./api.js";

const $ = (sel) => document.querySelector(sel);
const SVG = "http://www.w3.org/2000/svg";
const ENDED = new Set(["finished", "failed", "stopped", "interrupted", "crashed"]);
const PALETTE = ["#1e5ac8", "#d9480f", "#2b8a3e", "#862e9c", "#c92a2a", "#0b7285", "#e67700", "#5f3dc4"];
// What each shared series means to a reader; the server's definitions say it exactly.
const KEY_LABELS = {
  episode_steps: "episode length (primitive steps)",
  a1_actions: "decisions per episode",
  success: "success rate",
  reward: "reward per episode",
  units: "GNG units",
  quantisation_error: "quantisation error",
  edges: "GNG edges",
  pseudo_return: "pseudo-return",
  final_activation: "final activation",
  stall_fraction: "stall fraction",
};
const KEY_ORDER = Object.keys(KEY_LABELS);

const rec = { chosen: new Set(), filters: { kind: "", map: "", status: "", tag: "" } };

// -- the list: filters, names, tags, the compare checkboxes --------------------------------
function keep(run) {
  const f = rec.filters;
  if (f.kind && run.kind !== f.kind) return false;
  if (f.map && run.map !== f.map) return false;
  if (f.status && run.status !== f.status) return false;
  if (f.tag && !(run.tags || []).includes(f.tag)) return false;
  return true;
}

function decorate(li, run, title) {
  if (run.name) {
    title.textContent = run.name;
    title.title = `${run.kind} · ${run.map}`;
  }
  const box = document.createElement("input");
  box.type = "checkbox";
  box.className = "pick";
  box.title = "Choose for the compare view";
  box.setAttribute("aria-label", `compare run ${run.id}`);
  box.checked = rec.chosen.has(run.id);
  box.addEventListener("click", (ev) => ev.stopPropagation());
  box.addEventListener("change", () => {
    if (box.checked) rec.chosen.add(run.id);
    else rec.chosen.delete(run.id);
    showChosen();
  });
  li.prepend(box);
  if ((run.tags || []).length) {
    const tags = document.createElement("span");
    tags.className = "tags";
    for (const t of run.tags) {
      const chip = document.createElement("button");
      chip.type = "button";
      chip.className = "tag";
      chip.textContent = t;
      chip.title = `Show only runs tagged ${t}`;
      chip.addEventListener("click", (ev) => {
        ev.stopPropagation();
        $("#flt-tag").value = t;
        readFilters();
      });
      tags.appendChild(chip);
    }
    li.appendChild(tags);
  }
}

function fillFilterChoices() {
  const runs = [...window.sodaLab.state.runs.values()];
  // Rebuilt only when the choices change (the list refreshes every second; an open select stays open).
  const sig = JSON.stringify(runs.map((r) => [r.kind, r.map, r.status, r.tags]));
  if (sig === rec.choicesSig) return;
  rec.choicesSig = sig;
  const fill = (id, values) => {
    const sel = $(id);
    const keepValue = sel.value;
    const first = sel.options[0].textContent;
    sel.textContent = "";
    const add = (v, text) => {
      const o = document.createElement("option");
      o.value = v;
      o.textContent = text;
      sel.appendChild(o);
    };
    add("", first);
    for (const v of [...new Set(values)].sort()) add(v, v);
    sel.value = [...sel.options].some((o) => o.value === keepValue) ? keepValue : "";
  };
  fill("#flt-kind", runs.map((r) => r.kind));
  fill("#flt-map", runs.map((r) => r.map));
  fill("#flt-status", runs.map((r) => r.status));
  fill("#flt-tag", runs.flatMap((r) => r.tags || []));
}

function readFilters() {
  for (const k of Object.keys(rec.filters)) rec.filters[k] = $("#flt-" + k).value;
  const shown = window.sodaLab.renderRuns();
  $("#flt-count").textContent = `${shown} of ${window.sodaLab.state.order.length} shown`;
}

function afterList(shown) {
  fillFilterChoices();
  $("#flt-count").textContent = `${shown} of ${window.sodaLab.state.order.length} shown`;
  for (const id of [...rec.chosen]) if (!window.sodaLab.state.runs.has(id)) rec.chosen.delete(id);
  showChosen();
}

// -- the selected run's record: name, tags, link, delete -----------------------------------
function describe(run) {
  const box = $("#sel-record");
  if (!run) return;
  if (box.dataset.for !== run.id) {
    box.dataset.for = run.id;
    $("#rec-name").value = run.name || "";
    $("#rec-tags").value = (run.tags || []).join(", ");
    $("#rec-msg").textContent = "";
  }
  const link = $("#rec-link");
  link.href = `/?run=${encodeURIComponent(run.id)}`;
  link.textContent = `${location.origin}/?run=${run.id}`;
  const del = $("#rec-delete");
  del.disabled = !ENDED.has(run.status);
  del.title = ENDED.has(run.status) ? "Delete this run, its metrics and its files" : "Stop the run first: a live run cannot be deleted";
}

const tagsOf = (text) => text.split(",").map((t) => t.trim()).filter(Boolean);

async function saveRecord(ev) {
  ev.preventDefault();
  const id = window.sodaLab.state.selected;
  const msg = $("#rec-msg");
  msg.className = "control-msg";
  try {
    const run = await api("PATCH", `/api/runs/${encodeURIComponent(id)}`, {
      name: $("#rec-name").value.trim() || null,
      tags: tagsOf($("#rec-tags").value),
    });
    Object.assign(window.sodaLab.state.runs.get(id) || {}, run);
    msg.textContent = "Saved.";
    window.sodaLab.renderRuns();
  } catch (e) {
    msg.className = "control-msg error";
    msg.textContent = "Not saved: " + e.message;
  }
}

async function deleteSelected() {
  const id = window.sodaLab.state.selected;
  const run = window.sodaLab.state.runs.get(id);
  if (!run) return;
  const what = run.name ? `"${run.name}" (${id})` : `${run.kind} run ${id}`;
  if (!window.confirm(`Delete ${what}? Its metrics, figures and checkpoints are removed for good.`)) return;
  const msg = $("#rec-msg");
  try {
    await api("DELETE", `/api/runs/${encodeURIComponent(id)}`);
    rec.chosen.delete(id);
    window.sodaLab.deselect();
    await window.sodaLab.refreshRuns();
    $("#sel-none").textContent = `Run ${id} deleted, with its metrics and files. Select or start a run to control it here.`;
  } catch (e) {
    msg.className = "control-msg error";
    msg.textContent = "Not deleted: " + e.message;
  }
}

// The address bar carries the selected run (?run=ID), so a reload or a shared link comes back to it.
function onSelect(id) {
  const url = new URL(location.href);
  if (id) url.searchParams.set("run", id);
  else url.searchParams.delete("run");
  history.replaceState(null, "", url);
}

const linkedRun = () => new URLSearchParams(location.search).get("run");

// -- the compare view -----------------------------------------------------------------------
function showChosen() {
  const n = rec.chosen.size;
  $("#cmp-count").textContent = n ? `${n} run${n === 1 ? "" : "s"} chosen` : "Tick runs in the list to compare them.";
  $("#cmp-go").disabled = n < 1;
  $("#cmp-clear").disabled = n < 1;
  const pair = a1Pair();
  $("#cmp-a1a0").disabled = !pair;
  $("#cmp-a1a0").title = pair ? "" : "Choose a finished navigate A1 run and an A0 (or TF) run on the same map";
}

function a1Pair() {
  const runs = [...rec.chosen].map((id) => window.sodaLab.state.runs.get(id)).filter(Boolean);
  const nav = runs.filter((r) => (r.config || {}).condition && ENDED.has(r.status)); // runs of a navigation learner
  const a1 = nav.find((r) => (r.config || {}).condition === "A1");
  const other = nav.find((r) => r !== a1 && a1 && r.map === a1.map && (r.config || {}).condition !== "A1");
  return a1 && other ? [a1, other] : null;
}

function compareUrl(ids, extra) {
  const q = new URLSearchParams({ runs: ids.join(","), ...extra });
  return `/api/compare?${q}`;
}

async function runCompare() {
  const ids = [...rec.chosen];
  const smooth = Math.max(1, Math.round(Number($("#cmp-smooth").value) || 1));
  const box = $("#cmp-charts");
  $("#cmp-msg").textContent = "Loading…";
  try {
    const doc = await api("GET", compareUrl(ids, { smooth }));
    $("#cmp-msg").textContent = doc.keys.length
      ? `Aligned by ${doc.by}; smoothing over ${doc.smooth} point${doc.smooth === 1 ? "" : "s"}. Thin lines: single runs; bold line and band: mean ± s.e. of runs with the same config.`
      : "These runs share no logged series (different kinds log different things).";
    $("#cmp-json").href = compareUrl(ids, { smooth });
    $("#cmp-csv").href = compareUrl(ids, { smooth, format: "csv" });
    $("#cmp-exports").hidden = false;
    box.textContent = "";
    const colours = groupColours(doc);
    const keys = [...doc.keys].sort((a, b) => rank(a) - rank(b) || a.localeCompare(b));
    for (const key of keys) box.appendChild(chartOfKey(doc, key, colours));
    box.appendChild(legendOf(doc, colours));
    $("#compare-card").hidden = false;
    $("#compare-card").scrollIntoView({ block: "nearest" });
  } catch (e) {
    $("#cmp-msg").textContent = "Cannot compare: " + e.message;
  }
}

const rank = (key) => (KEY_ORDER.includes(key) ? KEY_ORDER.indexOf(key) : 99);

function groupColours(doc) {
  const out = new Map();
  doc.groups.forEach((g, i) => out.set(g.group, PALETTE[i % PALETTE.length]));
  return out;
}

function runLabel(doc, id) {
  const r = doc.runs.find((x) => x.id === id);
  return r ? `${r.name || id} (seed ${r.seed})` : id;
}

function chartOfKey(doc, key, colours) {
  const s = doc.series[key];
  const lines = [];
  const bands = [];
  for (const g of doc.groups) {
    const colour = colours.get(g.group);
    for (const id of g.runs) lines.push({ x: s.x, y: s.values[id], colour, width: g.runs.length > 1 ? 1 : 2, opacity: g.runs.length > 1 ? 0.45 : 1, label: runLabel(doc, id) });
    if (g.runs.length > 1) {
      const st = g.series[key];
      lines.push({ x: s.x, y: st.mean, colour, width: 2.5, label: `${g.group}: mean of ${g.runs.length}` });
      bands.push({ x: s.x, lo: st.mean.map((m, i) => (m === null || st.se[i] === null ? null : m - st.se[i])), hi: st.mean.map((m, i) => (m === null || st.se[i] === null ? null : m + st.se[i])), colour });
    }
  }
  const label = (KEY_LABELS[key] || key) + (key === "success" && doc.smooth > 1 ? ` (last ${doc.smooth} episodes)` : "");
  return chart({ title: label, xLabel: doc.by, lines, bands, definition: doc.definitions[key] || "", key });
}

function legendOf(doc, colours) {
  const ul = document.createElement("ul");
  ul.className = "legend cmp-legend";
  for (const g of doc.groups) {
    const li = document.createElement("li");
    const i = document.createElement("i");
    i.style.background = colours.get(g.group);
    li.append(i, `${g.group}: ${g.runs.map((id) => runLabel(doc, id)).join(", ")}`);
    ul.appendChild(li);
  }
  return ul;
}

// A small SVG line chart: lines [{x, y, colour, width, opacity}], bands [{x, lo, hi, colour}].
// log: a log10 y axis (values <= 0 are left out), for series that differ by orders of magnitude.
function chart({ title, xLabel, lines, bands = [], definition = "", key = "", width = 420, height = 220, log = false }) {
  if (log) {
    const lg = (v) => (v === null || v === undefined || !(v > 0) ? null : Math.log10(v));
    lines = lines.map((l) => ({ ...l, y: l.y.map(lg) }));
    bands = bands.map((b) => ({ ...b, lo: b.lo.map(lg), hi: b.hi.map(lg) }));
  }
  const fig = document.createElement("figure");
  fig.className = "chart";
  if (key) fig.dataset.key = key;
  const cap = document.createElement("figcaption");
  cap.textContent = title;
  if (definition) cap.title = definition;
  const pad = { l: 52, r: 10, t: 8, b: 32 };
  const xs = lines.flatMap((l) => l.x);
  const ys = [...lines.flatMap((l) => l.y), ...bands.flatMap((b) => [...b.lo, ...b.hi])].filter((v) => v !== null && Number.isFinite(v));
  const svg = document.createElementNS(SVG, "svg");
  svg.setAttribute("viewBox", `0 0 ${width} ${height}`);
  svg.setAttribute("role", "img");
  svg.setAttribute("aria-label", title);
  fig.append(cap, svg);
  if (!xs.length || !ys.length) return fig;
  let [x0, x1] = [Math.min(...xs), Math.max(...xs)];
  let [y0, y1] = [Math.min(...ys), Math.max(...ys)];
  if (x1 === x0) x1 = x0 + 1;
  if (y1 === y0) [y0, y1] = [y0 - 1, y1 + 1];
  const px = (x) => pad.l + ((x - x0) / (x1 - x0)) * (width - pad.l - pad.r);
  const py = (y) => height - pad.b - ((y - y0) / (y1 - y0)) * (height - pad.t - pad.b);
  const el = (name, attrs, text) => {
    const e = document.createElementNS(SVG, name);
    for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
    if (text !== undefined) e.textContent = text;
    svg.appendChild(e);
    return e;
  };
  el("rect", { x: pad.l, y: pad.t, width: width - pad.l - pad.r, height: height - pad.t - pad.b, fill: "#fbfbfc", stroke: "#dde1e8" });
  let yTicks = log ? ticks(Math.floor(y0), Math.ceil(y1), Math.max(1, Math.ceil(y1) - Math.floor(y0))).filter((t) => Number.isInteger(t) && t >= y0 - 1e-9 && t <= y1 + 1e-9) : ticks(y0, y1, 4);
  if (log && yTicks.length < 2) yTicks = ticks(y0, y1, 3); // less than a decade: plain steps of log10
  for (const t of yTicks) {
    el("line", { x1: pad.l, x2: width - pad.r, y1: py(t), y2: py(t), stroke: "#eceef2" });
    el("text", { x: pad.l - 6, y: py(t) + 4, "text-anchor": "end", "font-size": 11, fill: "#5d6678" }, tickText(log ? Math.pow(10, t) : t));
  }
  for (const t of ticks(x0, x1, 5)) el("text", { x: px(t), y: height - pad.b + 14, "text-anchor": "middle", "font-size": 11, fill: "#5d6678" }, tickText(t));
  el("text", { x: (pad.l + width - pad.r) / 2, y: height - 4, "text-anchor": "middle", "font-size": 11, fill: "#5d6678" }, xLabel);
  for (const b of bands) {
    const top = [];
    const bottom = [];
    b.x.forEach((x, i) => {
      if (b.lo[i] === null || b.hi[i] === null) return;
      top.push(`${px(x).toFixed(1)},${py(b.hi[i]).toFixed(1)}`);
      bottom.unshift(`${px(x).toFixed(1)},${py(b.lo[i]).toFixed(1)}`);
    });
    if (top.length > 1) el("polygon", { points: [...top, ...bottom].join(" "), fill: b.colour, "fill-opacity": 0.18, stroke: "none", class: "band" });
  }
  for (const l of lines) {
    const pts = [];
    l.x.forEach((x, i) => {
      if (l.y[i] !== null && l.y[i] !== undefined) pts.push(`${px(x).toFixed(1)},${py(l.y[i]).toFixed(1)}`);
    });
    if (!pts.length) continue;
    const line = el(pts.length > 1 ? "polyline" : "circle", pts.length > 1 ? { points: pts.join(" "), fill: "none", stroke: l.colour, "stroke-width": l.width, "stroke-opacity": l.opacity ?? 1, class: "series" } : { cx: pts[0].split(",")[0], cy: pts[0].split(",")[1], r: 3, fill: l.colour, class: "series" });
    if (l.label) {
      const t = document.createElementNS(SVG, "title");
      t.textContent = l.label;
      line.appendChild(t);
    }
  }
  return fig;
}

function ticks(a, b, n) {
  const step = niceStep((b - a) / n);
  const out = [];
  for (let t = Math.ceil(a / step) * step; t <= b + step * 1e-9; t += step) out.push(+t.toPrecision(12));
  return out;
}

function niceStep(raw) {
  const p = Math.pow(10, Math.floor(Math.log10(raw || 1)));
  const f = raw / p;
  return (f <= 1 ? 1 : f <= 2 ? 2 : f <= 5 ? 5 : 10) * p;
}

const tickText = (t) => t.toLocaleString("en-US", { maximumFractionDigits: Math.abs(t) >= 100 ? 1 : 3 });

// -- the A1-vs-A0 view ------------------------------------------------------------------
async function runA1vsA0() {
  const pair = a1Pair();
  if (!pair) return;
  const [a1, other] = pair;
  const card = $("#a1a0-card");
  card.hidden = false;
  $("#a1a0-msg").textContent = "Running one greedy episode of each learned policy…";
  $("#a1a0-body").textContent = "";
  try {
    const smooth = Math.max(1, Math.round(Number($("#cmp-smooth").value) || 1));
    const [doc, g1, g0, info] = await Promise.all([
      api("GET", compareUrl([a1.id, other.id], { key: "episode_steps,a1_actions,success", smooth })),
      api("GET", `/api/runs/${a1.id}/greedy`),
      api("GET", `/api/runs/${other.id}/greedy`),
      api("GET", `/api/maps/${encodeURIComponent(a1.map)}`),
    ]);
    const otherName = (other.config || {}).condition;
    const colour = { [a1.id]: "#1e5ac8", [other.id]: "#d9480f" };
    const body = $("#a1a0-body");
    const curves = document.createElement("div");
    curves.className = "chart-row";
    for (const key of ["episode_steps", "a1_actions"]) {
      const s = doc.series[key];
      if (!s) continue;
      // The other run first and wider, A1 on top: equal curves (both timed out) stay visible.
      curves.appendChild(chart({
        title: key === "episode_steps" ? "learning curve: primitive steps per episode" : `decisions per episode, log scale (A1 actions vs ${otherName === "A0" ? "primitive actions" : otherName + " actions"})`,
        xLabel: "episode",
        key,
        log: key === "a1_actions",
        lines: [other, a1].map((r) => ({ x: s.x, y: s.values[r.id], colour: colour[r.id], width: r === a1 ? 2 : 4, label: `${(r.config || {}).condition} ${r.name || r.id}` })),
      }));
    }
    const maps = document.createElement("div");
    maps.className = "chart-row";
    maps.append(await episodeMap(info, g1, colour[a1.id], "A1"), await episodeMap(info, g0, colour[other.id], otherName));
    const say = (g, name) => `${name}: ${g.decisions.toLocaleString("en-US")} decisions, ${g.steps.toLocaleString("en-US")} primitive steps${g.success ? ", reached the goal" : ", timed out"}`;
    const summary = document.createElement("p");
    summary.className = "a1a0-summary";
    summary.textContent = `One greedy episode each. ${say(g1, "A1")}; ${say(g0, otherName)}. High-level actions shrink the task: each A1 decision (a dot) covers many primitive steps.`;
    body.append(summary, curves, maps);
    $("#a1a0-msg").textContent = `A1 run ${a1.name || a1.id} beside ${otherName} run ${other.name || other.id}, ${a1.map}.`;
    card.scrollIntoView({ block: "nearest" });
  } catch (e) {
    $("#a1a0-msg").textContent = "Cannot show the pair: " + e.message;
  }
}

// One greedy episode on the map: the path, the decision points (dots), A1's HC starts (rings).
async function episodeMap(info, ep, colour, name) {
  const fig = document.createElement("figure");
  fig.className = "chart episode-map";
  fig.dataset.condition = name;
  const cap = document.createElement("figcaption");
  cap.textContent = `${name}: greedy episode, ${ep.decisions} decision${ep.decisions === 1 ? "" : "s"} over ${ep.steps} steps`;
  const canvas = document.createElement("canvas");
  const [cols, rows] = info.cells;
  const scale = Math.min(420 / cols, 300 / rows);
  canvas.width = Math.round(cols * scale);
  canvas.height = Math.round(rows * scale);
  fig.append(cap, canvas);
  const img = new Image();
  img.src = `/api/maps/${encodeURIComponent(info.name)}/image`;
  await img.decode().catch(() => null);
  const ctx = canvas.getContext("2d");
  ctx.imageSmoothingEnabled = false;
  ctx.drawImage(img, 0, 0, canvas.width, canvas.height);
  const [ox, oy] = info.origin;
  const X = (x) => ((x - ox) / info.resolution) * scale;
  const Y = (y) => canvas.height - ((y - oy) / info.resolution) * scale;
  ctx.fillStyle = "rgba(42,157,58,0.25)";
  ctx.beginPath();
  ctx.arc(X(ep.goal[0]), Y(ep.goal[1]), (ep.goal_radius / info.resolution) * scale, 0, 2 * Math.PI);
  ctx.fill();
  ctx.strokeStyle = colour;
  ctx.lineWidth = 2;
  ctx.beginPath();
  ep.poses.forEach((p, i) => (i ? ctx.lineTo(X(p[0]), Y(p[1])) : ctx.moveTo(X(p[0]), Y(p[1]))));
  ctx.stroke();
  // A0 decides at every step: mark every 10th so the path stays visible (the caption counts all).
  const every = ep.decision_steps.length > 200 ? 10 : 1;
  ctx.fillStyle = colour;
  ep.decision_steps.forEach((k, i) => {
    if (i % every) return;
    const p = ep.poses[Math.min(k, ep.poses.length - 1)];
    ctx.beginPath();
    ctx.arc(X(p[0]), Y(p[1]), every > 1 ? 2 : 4.5, 0, 2 * Math.PI);
    ctx.fill();
  });
  ctx.strokeStyle = "#111";
  ctx.lineWidth = 1.2;
  for (const k of ep.hc_steps) {
    if (k < 0) continue;
    const p = ep.poses[Math.min(k, ep.poses.length - 1)];
    ctx.beginPath();
    ctx.arc(X(p[0]), Y(p[1]), 6, 0, 2 * Math.PI);
    ctx.stroke();
  }
  fig.dataset.decisions = String(ep.decisions);
  fig.dataset.steps = String(ep.steps);
  const note = document.createElement("p");
  note.className = "hint";
  note.textContent = every > 1 ? "Dots: every 10th decision (one per primitive step)." : ep.hc_steps.some((k) => k >= 0) ? `Dots: decision points (an ${name} action starts: TF); rings: its HC climb starts.` : "Dots: decision points.";
  fig.appendChild(note);
  return fig;
}

// -- presentation mode (this page) ---------------------------------------------------------
// Large text; the new-run form and the long hints hidden; the scene's camera locked in its
// top-down view (the scene takes no pointer input); ?present=1 opens in it.
function setPresent(on) {
  document.body.classList.toggle("present", on);
  const b = $("#present-toggle");
  b.setAttribute("aria-pressed", on ? "true" : "false");
  b.textContent = on ? "Leave presentation" : "Presentation mode";
  const url = new URL(location.href);
  // The scene's camera: straight down, fitted to the map, and kept so (the scene itself
  // takes no pointer input in this mode). A lab without a live scene answers 409: nothing to lock.
  if (on) api("POST", "/api/scene/view", { top_down: true }).catch(() => {});
  if (on) url.searchParams.set("present", "1");
  else url.searchParams.delete("present");
  history.replaceState(null, "", url);
}

// -- wiring ------------------------------------------------------------------------------------
function wire() {
  $("#present-toggle").addEventListener("click", () => setPresent(!document.body.classList.contains("present")));
  if (new URLSearchParams(location.search).get("present") === "1") setPresent(true);
  for (const k of Object.keys(rec.filters)) $("#flt-" + k).addEventListener("change", readFilters);
  $("#flt-clear").addEventListener("click", () => {
    for (const k of Object.keys(rec.filters)) $("#flt-" + k).value = "";
    readFilters();
  });
  $("#rec-form").addEventListener("submit", saveRecord);
  $("#rec-delete").addEventListener("click", deleteSelected);
  $("#cmp-go").addEventListener("click", runCompare);
  $("#cmp-a1a0").addEventListener("click", runA1vsA0);
  $("#cmp-clear").addEventListener("click", () => {
    rec.chosen.clear();
    window.sodaLab.renderRuns();
    showChosen();
  });
  $("#cmp-smooth").addEventListener("change", () => {
    if (!$("#compare-card").hidden) runCompare();
  });
  showChosen();
}

// The new-run form's name and tags (lab.js adds them to the POST /api/runs body).
function formLabels() {
  const out = {};
  const name = $("#f-name").value.trim();
  const tags = tagsOf($("#f-tags").value);
  if (name) out.name = name;
  if (tags.length) out.tags = tags;
  return out;
}

export const records = { setPresent, rec, keep, decorate, afterList, describe, onSelect, linkedRun, wire, formLabels, chart };
window.sodaRecords = records;
