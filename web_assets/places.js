// The teaching demo's A2 overlay (Sec. 7.2.2): places, path segments and gateways of an A1
// navigate run's learned policy, from GET /api/runs/{id}/demo/places, drawn over the map.
// demo.js owns the canvas: it calls places.draw(g, toPx) from its own draw() and
// places.forRun(id, redraw) when the run changes; this module owns the checkbox and caption.
import { api } from "./api.js";

const $ = (sel) => document.querySelector(sel);
const hue = (k) => (k * 137.508) % 360; // well-spread colours, one per place
const state = { runId: null, doc: null, shown: false, redraw: () => {} };

function caption(text) {
  $("#places-caption").textContent = text;
}

// What the overlay says in words (the numbers a teacher can point at).
function describe(doc) {
  const g = doc.gateways.length;
  const p = doc.paths.length;
  const q = doc.places.length;
  const s = doc.split;
  return (
    `${g} gateway${g === 1 ? "" : "s"} (squares), ${p} path segment${p === 1 ? "" : "s"} (dashed), ` +
    `${q} place${q === 1 ? "" : "s"} (dots, one colour each), from ${doc.episodes} greedy episodes ` +
    `(${doc.successes} reached the goal; ${doc.mean_decisions.toFixed(0)} A1 actions each on average). ` +
    `Long actions: over ${Math.round(s.threshold_steps)} primitive steps (k-means, ${s.n_long} long, ${s.n_short} short).`
  );
}

async function show(on) {
  state.shown = on;
  $("#places-show").checked = on;
  if (!on) {
    caption("");
    state.redraw();
    return;
  }
  if (!state.doc) {
    const asked = state.runId;
    caption("Building places, paths and gateways from the learned policy…");
    try {
      const doc = await api("GET", `/api/runs/${asked}/demo/places`);
      if (asked !== state.runId) return; // another run was picked meanwhile
      state.doc = doc;
    } catch (e) {
      state.shown = false;
      $("#places-show").checked = false;
      caption(e.message);
      return;
    }
  }
  caption(describe(state.doc));
  state.redraw();
}

// A new run: forget the last one's overlay (a unit id means nothing in another GNG).
function forRun(runId, redraw) {
  state.runId = runId;
  state.doc = null;
  state.redraw = redraw;
  if (state.shown) show(true);
}

function line(g, toPx, rows) {
  g.beginPath();
  rows.forEach((r, k) => {
    const [x, y] = toPx(r[0], r[1]);
    if (k === 0) g.moveTo(x, y);
    else g.lineTo(x, y);
  });
  g.stroke();
}

function draw(g, toPx) {
  const doc = state.doc;
  if (!state.shown || !doc) return;
  for (const q of doc.places) {
    g.fillStyle = `hsla(${hue(q.id)}, 75%, 45%, 0.75)`;
    for (const r of q.poses) {
      const [x, y] = toPx(r[0], r[1]);
      g.beginPath();
      g.arc(x, y, 5, 0, 2 * Math.PI);
      g.fill();
    }
  }
  g.lineWidth = 3;
  g.strokeStyle = "#1c3d8f";
  g.setLineDash([7, 4]);
  for (const p of doc.paths) if (p.poses.length > 1) line(g, toPx, p.poses);
  g.setLineDash([]);
  g.font = "bold 11px system-ui, sans-serif";
  for (const gw of doc.gateways) {
    if (!gw.pose) continue;
    const [x, y] = toPx(gw.pose.x, gw.pose.y);
    g.fillStyle = "#ffd43b";
    g.strokeStyle = "#111";
    g.lineWidth = 2;
    g.fillRect(x - 7, y - 7, 14, 14);
    g.strokeRect(x - 7, y - 7, 14, 14);
    g.fillStyle = "#111";
    g.fillText(`g${gw.name}`, x + 9, y - 8);
  }
}

function wire() {
  $("#places-show").addEventListener("change", (e) => show(e.target.checked));
}

export const places = { forRun, draw, wire, state };
window.demoPlaces = state; // the browser tests read what is drawn
