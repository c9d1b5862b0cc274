// SODA Lab teaching demo: units (prototypes), activation maps, hill-climbing, trajectory
// following and a learned A1 policy, for a run with a trained GNG. Plain JavaScript, no build
// step, no CDN; every figure is drawn here on a <canvas>. Talks to /api/runs/{id}/demo/...
// (server/api/demo.py). window.demoState holds what the page shows (the browser tests read it).
import { api } from "./api.js";
import { classroom } from "./classroom.js"; // the player, run to goal, show me, presentation mode
import { drawLaserFan, drawRobot as drawRobotDisc, gridImage } from "./mapview.js";
import { places } from "./places.js"; // the A2 overlay: places, paths and gateways

(() => {

  const $ = (sel) => document.querySelector(sel);
  const el = (tag, attrs = {}, text) => {
    const e = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
    if (text !== undefined) e.textContent = text;
    return e;
  };
  const f3 = (v) => (v === null || v === undefined ? "–" : Number(v).toFixed(3));
  const ACTIONS = ["forward", "backward", "turn left", "turn right"];
  const TF_COLOUR = "#f76707"; // orange: visible on every viridis colour

  // -- the page's state (read by the browser tests) -------------------------------------------
  const S = (window.demoState = {
    runs: [],
    runId: null,
    info: null,
    units: null,
    unit: null,
    overlay: "activation",
    headingMode: "max",
    robot: null, // {x, y, theta_deg}
    scan: null, // POST .../scan at the robot
    activation: null, // GET .../activation for the unit
    activationLoading: false,
    lastOption: null, // the last hill-climb / TF answer, plus done: true once animated
    animating: false,
    path: null, // poses being drawn, rows [[x, y, theta_deg], ...]
    policy: { session: null, rows: [], done: false, start: null },
    tourStep: null,
    ready: false,
    toClient: null, // (x, y) metres -> {x, y} client pixels of the map canvas
  });

  // -- colours ----------------------------------------------------------------------------------
  // Viridis (perceptually even, readable in grey) for activations in [0, 1].
  const VIRIDIS = [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]];
  function viridis(t) {
    t = Math.max(0, Math.min(1, t)) * (VIRIDIS.length - 1);
    const i = Math.min(Math.floor(t), VIRIDIS.length - 2);
    const a = VIRIDIS[i], b = VIRIDIS[i + 1], u = t - i;
    return [0, 1, 2].map((k) => Math.round(a[k] + (b[k] - a[k]) * u));
  }
  function unitColour(id, alpha = 1) {
    const ids = S.units ? S.units.ids : [];
    const k = Math.max(0, ids.indexOf(id));
    const h = (k * 137.508) % 360; // golden angle: neighbours in the list get distant hues
    return `hsla(${h.toFixed(0)}, 70%, ${k % 2 ? 62 : 48}%, ${alpha})`;
  }
  function unitRGB(id) {
    const ids = S.units ? S.units.ids : [];
    const k = Math.max(0, ids.indexOf(id));
    return hslToRgb(((k * 137.508) % 360) / 360, 0.7, k % 2 ? 0.62 : 0.48);
  }
  function hslToRgb(h, s, l) {
    const q = l < 0.5 ? l * (1 + s) : l + s - l * s, p = 2 * l - q;
    const f = (t) => {
      t = (t + 1) % 1;
      if (t < 1 / 6) return p + (q - p) * 6 * t;
      if (t < 1 / 2) return q;
      if (t < 2 / 3) return p + (q - p) * (2 / 3 - t) * 6;
      return p;
    };
    return [f(h + 1 / 3), f(h), f(h - 1 / 3)].map((v) => Math.round(v * 255));
  }

  // -- runs -------------------------------------------------------------------------------------
  async function loadRuns() {
    const sel = $("#run-select");
    let doc;
    try {
      doc = await api("GET", "/api/demo/runs");
    } catch (e) {
      $("#run-hint").textContent = "Cannot reach the lab's server: " + e.message;
      return;
    }
    S.runs = doc.runs;
    sel.innerHTML = "";
    $("#no-runs").hidden = doc.runs.length > 0;
    sel.disabled = doc.runs.length === 0;
    if (!doc.runs.length) {
      sel.append(el("option", { value: "" }, "no run with a trained GNG yet"));
      $("#run-hint").textContent = "";
      return;
    }
    for (const r of doc.runs) {
      const extra = [];
      if (r.units) extra.push(r.units + " units");
      if (r.learned_hc) extra.push(r.learned_hc + " learned HC");
      if (r.policy) extra.push("learned " + (r.condition || "A1") + " policy");
      const o = el("option", { value: r.id }, `${r.kind} on ${r.map} · ${r.id} · ${r.status}${extra.length ? " · " + extra.join(", ") : ""}`);
      sel.append(o);
    }
    const want = new URLSearchParams(location.search).get("run");
    const pick = doc.runs.find((r) => r.id === want) || doc.runs[0];
    sel.value = pick.id;
    await selectRun(pick.id);
  }

  async function selectRun(id) {
    S.ready = false;
    S.runId = id;
    S.unit = null; // a unit of the previous run's GNG means nothing in this one
    S.scan = null;
    S.activation = null;
    S.lastOption = null;
    S.path = null;
    S.policy = { session: null, rows: [], done: false, start: null };
    places.forRun(id, () => draw());
    renderPolicy();
    $("#option-result").hidden = true;
    clearTrace();
    try {
      const [info, units] = await Promise.all([api("GET", `/api/runs/${id}/demo`), api("GET", `/api/runs/${id}/demo/units`)]);
      S.info = info;
      S.units = units;
    } catch (e) {
      $("#run-hint").textContent = e.message;
      return;
    }
    const i = S.info;
    const kindWords = { explore: "an exploration run: its robot wandered at random and learned the feature map", options: "an options run: it also learned hill-climbing / trajectory-following options", navigate: "a navigation run: it also learned a policy over high-level actions", a2: "an A2 run: on an A1 run's feature map, it learned a policy over places, paths and gateways (Sec. 7.2.2)" };
    $("#run-hint").textContent = `This is ${kindWords[i.kind] || i.kind}. Its GNG has ${i.units} units; σ (the mean length of a GNG edge, eq. 3.2) is ${i.sigma.toFixed(2)} m.`;
    await loadMapImage();
    buildGallery();
    updateButtons();
    renderPolicy(); // its words were written before this run's info came
    // Put the robot somewhere sensible at once, so a first-time user sees the laser at work.
    const starts = Object.values(i.map.starts || {});
    const start = i.policy && i.policy.start ? i.policy.start : starts.length ? { x: starts[0][0], y: starts[0][1], theta_deg: starts[0][2] } : null;
    if (start) await placeRobot(start.x, start.y, start.theta_deg, false);
    const first = S.scan ? S.scan.winner : S.units.ids[0];
    await selectUnit(first);
    S.ready = true;
  }

  // -- the map canvas ---------------------------------------------------------------------------
  const mapCanvas = $("#map");
  let mapImg = null;
  let overlayCanvas = null; // nx x ny pixels, drawn scaled over the map
  let scale = 1;

  // The floor from the map's cells (GET /api/maps/{name}, run-length coded, row 0 at the
  // bottom): walls dark grey, free floor white, unknown light grey.
  async function loadMapImage() {
    const i = S.info;
    const [xmin, xmax, ymin, ymax] = i.map.extent;
    const w = 1000;
    scale = w / (xmax - xmin);
    let h = Math.round((ymax - ymin) * scale);
    if (h > 800) {
      scale = 800 / (ymax - ymin);
      h = 800;
    }
    mapCanvas.width = Math.round((xmax - xmin) * scale);
    mapCanvas.height = h;
    mapImg = null;
    let m;
    try {
      m = await api("GET", `/api/maps/${encodeURIComponent(i.map.name)}`);
    } catch (e) {
      $("#robot-status").textContent = "The map cannot be read: " + e.message;
      return;
    }
    const { rows, cols, rle, values } = m.grid;
    const colour = { [values.free]: [255, 255, 255], [values.occupied]: [82, 90, 107], [values.unknown]: [214, 218, 226] };
    const cells = new Uint8Array(rows * cols);
    let k = 0;
    for (let q = 0; q < rle.length; q += 2) cells.fill(rle[q], k, (k += rle[q + 1]));
    const grid = gridImage(rows, cols, (v) => colour[v] || [214, 218, 226]);
    grid.paint(cells, 0, 0, rows - 1, cols - 1);
    mapImg = grid.img;
    draw();
  }

  function toPx(x, y) {
    const [xmin, , , ymax] = S.info.map.extent;
    return [(x - xmin) * scale, (ymax - y) * scale];
  }
  function fromPx(px, py) {
    const [xmin, , , ymax] = S.info.map.extent;
    return [xmin + px / scale, ymax - py / scale];
  }
  S.toClient = (x, y) => {
    const [px, py] = toPx(x, y);
    const r = mapCanvas.getBoundingClientRect();
    return { x: r.left + (px * r.width) / mapCanvas.width, y: r.top + (py * r.height) / mapCanvas.height };
  };

  function buildOverlay() {
    const a = S.activation;
    if (!a) {
      overlayCanvas = null;
      return;
    }
    const c = document.createElement("canvas");
    c.width = a.nx;
    c.height = a.ny;
    const g = c.getContext("2d");
    const img = g.createImageData(a.nx, a.ny);
    const u = S.unit;
    // Colours stretched from the lowest to the highest value on this floor (the legend says
    // which numbers they are): with sigma about 15 m most values sit in a narrow band.
    const lo = a.min, span = Math.max(1e-6, a.max - a.min);
    for (let r = 0; r < a.ny; r++) {
      for (let col = 0; col < a.nx; col++) {
        const k = r * a.nx + col;
        const o = ((a.ny - 1 - r) * a.nx + col) * 4; // image rows go down, lattice rows up
        const v = a.activation[k];
        if (v === null) continue;
        let rgb, alpha;
        if (S.overlay === "winner") {
          const w = a.winners[k];
          rgb = unitRGB(w);
          alpha = w === u ? 235 : 120;
        } else {
          rgb = viridis((v - lo) / span);
          alpha = 220;
        }
        img.data[o] = rgb[0];
        img.data[o + 1] = rgb[1];
        img.data[o + 2] = rgb[2];
        img.data[o + 3] = alpha;
      }
    }
    g.putImageData(img, 0, 0);
    overlayCanvas = c;
  }

  function draw(uptoPose) {
    const g = mapCanvas.getContext("2d");
    g.clearRect(0, 0, mapCanvas.width, mapCanvas.height);
    if (!S.info) return;
    g.imageSmoothingEnabled = false;
    if (mapImg) g.drawImage(mapImg, 0, 0, mapCanvas.width, mapCanvas.height);
    const a = S.activation;
    if (overlayCanvas && a) {
      const [px0, py0] = toPx(a.x0 - a.step / 2, a.y0 - a.step / 2 + a.ny * a.step);
      g.drawImage(overlayCanvas, px0, py0, a.nx * a.step * scale, a.ny * a.step * scale);
      if (S.overlay === "winner") {
        outlineRegion(g, a);
        labelRegions(g, a);
      }
      // The lattice point where the unit's activation is highest.
      const [qx, qy] = toPx(a.peak.x, a.peak.y);
      g.strokeStyle = "#fff";
      g.lineWidth = 3;
      star(g, qx, qy, 9);
      g.stroke();
      g.strokeStyle = "#d6336c";
      g.lineWidth = 1.5;
      star(g, qx, qy, 9);
      g.stroke();
    }
    drawTargets(g);
    places.draw(g, toPx);
    drawPolicyPaths(g);
    let pose = S.robot;
    if (uptoPose !== undefined && S.path) {
      const p = S.path[uptoPose];
      pose = { x: p[0], y: p[1], theta_deg: p[2] }; // pose rows are [x, y, theta_deg]
    }
    if (pose) drawRobot(g, pose, uptoPose === undefined && S.scan ? S.scan.ranges : null);
    // The path over the robot: a climb often moves only a few centimetres.
    if (S.path && S.path.length) {
      drawPath(g, S.path, uptoPose === undefined ? S.path.length - 1 : uptoPose, S.pathColour || "#d6336c");
      const [sx, sy] = toPx(S.path[0][0], S.path[0][1]);
      g.strokeStyle = "#111";
      g.fillStyle = "#fff";
      g.lineWidth = 2;
      g.beginPath();
      g.arc(sx, sy, 5, 0, 2 * Math.PI);
      g.fill();
      g.stroke();
      g.fillStyle = "#111";
      g.font = "bold 12px system-ui, sans-serif";
      g.fillText("start", sx + 8, sy + 4);
    }
  }

  function outlineRegion(g, a) {
    // Outline the chosen unit's perceptual neighbourhood: cell edges between "u" and "not u".
    g.strokeStyle = "#111";
    g.lineWidth = 1.5;
    g.beginPath();
    const u = S.unit, s = a.step;
    const isU = (r, c) => r >= 0 && c >= 0 && r < a.ny && c < a.nx && a.winners[r * a.nx + c] === u;
    for (let r = 0; r < a.ny; r++) {
      for (let c = 0; c < a.nx; c++) {
        if (!isU(r, c)) continue;
        const x0 = a.x0 + (c - 0.5) * s, y0 = a.y0 + (r - 0.5) * s;
        const edges = [[r, c - 1, x0, y0, x0, y0 + s], [r, c + 1, x0 + s, y0, x0 + s, y0 + s], [r - 1, c, x0, y0, x0 + s, y0], [r + 1, c, x0, y0 + s, x0 + s, y0 + s]];
        for (const [rr, cc, xa, ya, xb, yb] of edges) {
          if (isU(rr, cc)) continue;
          const [pa, qa] = toPx(xa, ya), [pb, qb] = toPx(xb, yb);
          g.moveTo(pa, qa);
          g.lineTo(pb, qb);
        }
      }
    }
    g.stroke();
  }

  function labelRegions(g, a) {
    // Each unit's id at the lattice point of its region nearest the region's mean.
    const sums = new Map();
    a.winners.forEach((w, k) => {
      if (w < 0) return;
      const e = sums.get(w) || [0, 0, 0];
      e[0] += k % a.nx;
      e[1] += Math.floor(k / a.nx);
      e[2] += 1;
      sums.set(w, e);
    });
    g.font = "bold 13px system-ui, sans-serif";
    for (const [w, [sx, sy, n]] of sums) {
      if (n < 4) continue;
      const mx = sx / n, my = sy / n;
      let best = -1, bd = Infinity;
      a.winners.forEach((v, k) => {
        if (v !== w) return;
        const d = (k % a.nx - mx) ** 2 + (Math.floor(k / a.nx) - my) ** 2;
        if (d < bd) {
          bd = d;
          best = k;
        }
      });
      const [px, py] = toPx(a.x0 + (best % a.nx) * a.step, a.y0 + Math.floor(best / a.nx) * a.step);
      const t = String(w);
      const tw = g.measureText(t).width;
      g.fillStyle = "rgba(255,255,255,0.85)";
      g.fillRect(px - tw / 2 - 3, py - 9, tw + 6, 16);
      g.fillStyle = "#111";
      g.fillText(t, px - tw / 2, py + 4);
    }
  }

  function star(g, x, y, r) {
    g.beginPath();
    for (let k = 0; k < 10; k++) {
      const rr = k % 2 ? r * 0.45 : r, t = -Math.PI / 2 + (k * Math.PI) / 5;
      g.lineTo(x + rr * Math.cos(t), y + rr * Math.sin(t));
    }
    g.closePath();
  }

  function drawTargets(g) {
    const pol = S.info.policy;
    if (pol && pol.available && S.policy.session) {
      const [gx, gy] = toPx(pol.goal[0], pol.goal[1]);
      g.fillStyle = "rgba(40, 160, 70, 0.25)";
      g.strokeStyle = "#28a046";
      g.lineWidth = 2;
      g.beginPath();
      g.arc(gx, gy, pol.goal_radius * scale, 0, 2 * Math.PI);
      g.fill();
      g.stroke();
      g.fillStyle = "#1d6b34";
      g.font = "bold 13px system-ui, sans-serif";
      g.fillText("goal", gx - 12, gy + 4);
    }
  }

  function drawPath(g, poses, upto, colour, dash) {
    if (poses.length < 2) return;
    g.strokeStyle = "rgba(255,255,255,0.85)";
    g.lineWidth = 5;
    g.setLineDash([]);
    pathLine(g, poses, upto);
    g.strokeStyle = colour;
    g.lineWidth = 2.5;
    if (dash) g.setLineDash(dash);
    pathLine(g, poses, upto);
    g.setLineDash([]);
  }
  function pathLine(g, poses, upto) {
    g.beginPath();
    for (let k = 0; k <= Math.min(upto, poses.length - 1); k++) {
      const [px, py] = toPx(poses[k][0], poses[k][1]);
      if (k === 0) g.moveTo(px, py);
      else g.lineTo(px, py);
    }
    g.stroke();
  }

  function drawRobot(g, pose, ranges) {
    const th = (pose.theta_deg * Math.PI) / 180;
    if (ranges && S.info) {
      // The laser fan: each beam from the centre to where it hit.
      const angles = S.info.laser.beam_angles_deg.map((d) => th + (d * Math.PI) / 180);
      drawLaserFan(g, toPx, pose.x, pose.y, ranges, angles);
    }
    drawRobotDisc(g, toPx, pose.x, pose.y, th, Math.max(S.info.robot.radius * scale, 5));
  }

  function drawPolicyPaths(g) {
    for (const row of S.policy.rows) {
      const hc = row.hc_from;
      const poses = row.poses;
      if (hc === null || hc === undefined) drawPath(g, poses, poses.length - 1, TF_COLOUR);
      else {
        drawPath(g, poses.slice(0, hc + 1), hc, TF_COLOUR);
        drawPath(g, poses.slice(hc), poses.length - 1 - hc, "#c828aa", [4, 3]);
      }
      const e = poses[poses.length - 1];
      const [ex, ey] = toPx(e[0], e[1]);
      g.fillStyle = "#fff";
      g.strokeStyle = "#333";
      g.lineWidth = 1;
      g.beginPath();
      g.arc(ex, ey, 8, 0, 2 * Math.PI);
      g.fill();
      g.stroke();
      g.fillStyle = "#111";
      g.font = "bold 10px system-ui, sans-serif";
      g.fillText(String(row.decision), ex - (row.decision > 9 ? 6 : 3), ey + 3.5);
    }
  }

  function renderLegend() {
    const L = $("#map-legend");
    L.innerHTML = "";
    const a = S.activation;
    if (!a) return;
    if (S.overlay === "activation") {
      const bar = el("span", { class: "bar" });
      bar.style.background = `linear-gradient(90deg, ${[0, 0.25, 0.5, 0.75, 1].map((t) => "rgb(" + viridis(t).join(",") + ")").join(",")})`;
      const s1 = el("span");
      s1.append(`activation of unit ${S.unit} (1 = the scan is exactly the prototype, 0 = nothing alike): ${f3(a.min)} `, bar, ` ${f3(a.max)}`);
      L.append(s1);
    } else {
      L.append(el("span", {}, `each colour = the unit that wins there (its perceptual neighbourhood); unit ${S.unit}'s region is outlined (${(100 * a.win_fraction).toFixed(0)} % of the floor):`));
      for (const w of a.units_present) {
        const sw = el("span");
        sw.innerHTML = `<i style="background:${unitColour(w)}"></i>${w}`;
        L.append(sw);
      }
    }
    const pk = el("span");
    pk.innerHTML = `<i style="background:#d6336c"></i>★ where unit ${S.unit}'s activation is highest (${f3(a.peak.activation)})`;
    L.append(pk);
    L.append(el("span", {}, "grey: walls; white rim: floor too close to a wall for the robot's body"));
    const rb = el("span");
    rb.innerHTML = '<i style="background:#1e5ac8"></i>robot <i style="background:#eb5a3c; margin-left:8px"></i>its 180 laser beams';
    L.append(rb);
  }

  // -- activation map ---------------------------------------------------------------------------
  let actSeq = 0;
  async function loadActivation() {
    if (S.unit === null) return;
    const seq = ++actSeq;
    const heading = S.headingMode === "max" ? "max" : String(Math.round(S.robot ? S.robot.theta_deg : Number($("#heading").value)));
    S.activationLoading = true;
    $("#map-timing").textContent = "computing the map…";
    try {
      const a = await api("GET", `/api/runs/${S.runId}/demo/activation?unit=${S.unit}&heading=${heading}&step=${S.info.default_step}`);
      if (seq !== actSeq) return;
      S.activation = a;
      const what = a.heading === "max" ? "best of 16 headings at every spot" : `every spot seen facing ${Math.round(wrapDeg(Number(a.heading)))}°`;
      $("#map-timing").textContent = `${a.free.toLocaleString("en-US")} spots every ${+Number(a.step).toPrecision(3)} m, ${what} (${+Number(a.elapsed_s).toFixed(2)} s)`;
    } catch (e) {
      if (seq !== actSeq) return;
      $("#map-timing").textContent = "the map failed: " + e.message;
    } finally {
      if (seq === actSeq) S.activationLoading = false;
    }
    buildOverlay();
    renderLegend();
    draw();
  }

  // -- units: gallery, prototype views ----------------------------------------------------------
  function egoDraw(canvas, ranges, others, opts = {}) {
    const g = canvas.getContext("2d");
    const W = canvas.width, H = canvas.height;
    g.clearRect(0, 0, W, H);
    const maxR = S.info.laser.max_range;
    const m = opts.margin === undefined ? 6 : opts.margin;
    const R = Math.min(W / 2 - m, H - 2 * m);
    const s = R / maxR;
    const cx = W / 2, cy = H - m;
    const angles = S.info.laser.beam_angles_deg;
    if (opts.rings) {
      g.strokeStyle = "#e3e6ec";
      g.fillStyle = "#8a93a5";
      g.lineWidth = 1;
      g.font = "11px system-ui, sans-serif";
      for (let d = 2; d <= maxR; d += 2) {
        g.beginPath();
        g.arc(cx, cy, d * s, Math.PI, 2 * Math.PI);
        g.stroke();
        if (d < maxR) g.fillText(d + " m", cx + d * s + 3, cy - 3);
      }
    }
    const poly = (rs, fill, stroke, width) => {
      g.beginPath();
      g.moveTo(cx, cy);
      for (let b = 0; b < rs.length; b++) {
        const a = (angles[b] * Math.PI) / 180;
        g.lineTo(cx - rs[b] * s * Math.sin(a), cy - rs[b] * s * Math.cos(a));
      }
      g.closePath();
      if (fill) {
        g.fillStyle = fill;
        g.fill();
      }
      g.strokeStyle = stroke;
      g.lineWidth = width;
      g.stroke();
    };
    poly(ranges, "rgba(30, 90, 200, 0.18)", "#1e5ac8", opts.width || 1.5);
    if (others) poly(others, null, "#eb5a3c", 1.5);
    const rr = Math.max(3, S.info.robot.radius * s);
    g.fillStyle = "#1d2330";
    g.beginPath();
    g.arc(cx, cy, rr, Math.PI, 2 * Math.PI);
    g.fill();
    g.beginPath();
    g.moveTo(cx, cy - rr);
    g.lineTo(cx, cy - rr * 2.6);
    g.strokeStyle = "#1d2330";
    g.lineWidth = 2;
    g.stroke();
  }

  function sensorDraw(canvas, ranges, others) {
    const g = canvas.getContext("2d");
    const W = canvas.width, H = canvas.height;
    g.clearRect(0, 0, W, H);
    const L = 40, R = 10, T = 10, B = 30;
    const maxR = S.info.laser.max_range;
    const X = (b) => L + (b / (ranges.length - 1)) * (W - L - R);
    const Y = (v) => T + (1 - v / maxR) * (H - T - B);
    g.strokeStyle = "#e3e6ec";
    g.fillStyle = "#5d6678";
    g.font = "12px system-ui, sans-serif";
    g.lineWidth = 1;
    for (let v = 0; v <= maxR; v += 2) {
      g.beginPath();
      g.moveTo(L, Y(v));
      g.lineTo(W - R, Y(v));
      g.stroke();
      g.fillText(v + " m", 4, Y(v) + 4);
    }
    g.fillText("beam 0 (right)", L, H - 10);
    g.fillText("ahead", X(89.5) - 16, H - 10);
    g.fillText("179 (left)", W - R - 56, H - 10);
    const line = (rs, colour, width) => {
      g.strokeStyle = colour;
      g.lineWidth = width;
      g.beginPath();
      rs.forEach((v, b) => (b ? g.lineTo(X(b), Y(v)) : g.moveTo(X(b), Y(v))));
      g.stroke();
    };
    if (others) line(others, "#eb5a3c", 1.5);
    line(ranges, "#1e5ac8", 2);
  }

  function buildGallery() {
    const G = $("#gallery");
    G.innerHTML = "";
    S.units.ids.forEach((id, k) => {
      const t = el("button", { type: "button", class: "tile", role: "option", "data-unit": String(id), title: `unit ${id}: click to see where the robot sees it` });
      const c = el("canvas", { width: "128", height: "72" });
      t.append(c, el("span", {}, "unit " + id));
      t.style.borderBottom = "4px solid " + unitColour(id); // the colour of its region
      t.addEventListener("click", () => selectUnit(id));
      G.append(t);
      egoDraw(c, S.units.prototypes[k], null, { margin: 3, width: 1.2 });
    });
  }

  function markTiles() {
    const w = S.scan ? S.scan.winner : null;
    for (const t of document.querySelectorAll(".tile")) {
      const id = Number(t.dataset.unit);
      t.classList.toggle("selected", id === S.unit);
      t.classList.toggle("winner", id === w);
      t.setAttribute("aria-selected", id === S.unit ? "true" : "false");
    }
  }

  function renderPrototype() {
    const k = S.units.ids.indexOf(S.unit);
    if (k < 0) return;
    const w = S.units.prototypes[k];
    const now = S.scan ? S.scan.ranges : null;
    $("#proto-id").textContent = S.unit;
    for (const n of document.querySelectorAll("[data-unit-label]")) n.textContent = S.unit;
    $("#map-unit").textContent = S.unit;
    egoDraw($("#ego"), w, now, { rings: true, margin: 8 });
    sensorDraw($("#sensor"), w, now);
    const nb = $("#neighbours");
    nb.innerHTML = "";
    const ns = S.units.neighbours[String(S.unit)] || [];
    if (!ns.length) nb.textContent = "none";
    for (const n of ns) {
      const b = el("button", { type: "button", title: `show unit ${n}` }, "unit " + n);
      b.style.borderColor = unitColour(n);
      b.addEventListener("click", () => selectUnit(n));
      nb.append(b);
    }
    let stats = "";
    if (S.scan) {
      const f = S.scan.activations[S.scan.ids.indexOf(S.unit)];
      stats = `Where the robot stands, unit ${S.unit}'s activation is ${f3(f)} (1 = the scan is exactly the prototype). `;
    }
    const near = w.filter((v) => v < S.info.laser.max_range).length;
    $("#proto-stats").textContent = stats + `${near} of its 180 beams hit a wall within ${S.info.laser.max_range} m.`;
  }

  async function selectUnit(id) {
    S.unit = id;
    markTiles();
    renderPrototype();
    updateButtons();
    await loadActivation();
  }

  // -- the robot --------------------------------------------------------------------------------
  let scanSeq = 0;
  async function placeRobot(x, y, thetaDeg, reloadMap = true) {
    const seq = ++scanSeq;
    try {
      const scan = await api("POST", `/api/runs/${S.runId}/demo/scan`, { x, y, theta_deg: thetaDeg });
      if (seq !== scanSeq) return;
      S.robot = scan.pose;
      S.scan = scan;
      $("#heading").value = String(Math.round(wrapDeg(scan.pose.theta_deg)));
      $("#heading-out").textContent = Math.round(wrapDeg(scan.pose.theta_deg)) + "°";
      $("#robot-status").classList.remove("error");
    } catch (e) {
      if (seq !== scanSeq) return;
      $("#robot-status").textContent = e.message;
      $("#robot-status").classList.add("error");
      return;
    }
    renderRobotStatus();
    markTiles();
    if (S.unit !== null) renderPrototype();
    updateButtons();
    if (reloadMap && S.headingMode === "robot") scheduleActivation();
    draw();
  }

  function renderRobotStatus() {
    if (!S.scan) return;
    const p = S.robot, s = S.scan;
    const f = S.unit === null ? null : s.activations[s.ids.indexOf(S.unit)];
    const top = s.top_n.slice(0, 3).map((u, k) => `${u} (${f3(s.top_activations[k])})`).join(", ");
    $("#robot-status").textContent = `Robot at (${p.x.toFixed(2)}, ${p.y.toFixed(2)}) m facing ${Math.round(wrapDeg(p.theta_deg))}°. It sees unit ${s.winner} best (the winner); best three: ${top}.` + (f === null ? "" : ` Unit ${S.unit}: ${f3(f)}.`);
  }

  const wrapDeg = (d) => ((((d + 180) % 360) + 360) % 360) - 180;
  let actTimer = null;
  function scheduleActivation() {
    clearTimeout(actTimer);
    actTimer = setTimeout(loadActivation, 250);
  }

  // Click places the robot; dragging while pressed turns it towards the pointer.
  let drag = null;
  function eventWorld(e) {
    const r = mapCanvas.getBoundingClientRect();
    return fromPx(((e.clientX - r.left) * mapCanvas.width) / r.width, ((e.clientY - r.top) * mapCanvas.height) / r.height);
  }
  mapCanvas.addEventListener("mousedown", (e) => {
    if (!S.info || S.animating) return;
    const [x, y] = eventWorld(e);
    drag = { x, y, moved: false, theta: S.robot ? S.robot.theta_deg : Number($("#heading").value) };
  });
  mapCanvas.addEventListener("mousemove", (e) => {
    if (!drag) return;
    const [x, y] = eventWorld(e);
    const d = Math.hypot(x - drag.x, y - drag.y);
    if (d > 0.15) {
      drag.moved = true;
      drag.theta = (Math.atan2(y - drag.y, x - drag.x) * 180) / Math.PI;
      S.robot = { x: drag.x, y: drag.y, theta_deg: drag.theta };
      S.scan = null;
      draw();
    }
  });
  window.addEventListener("mouseup", () => {
    if (!drag) return;
    const d = drag;
    drag = null;
    S.path = null;
    placeRobot(d.x, d.y, d.theta);
  });
  $("#heading").addEventListener("input", () => {
    const v = Number($("#heading").value);
    $("#heading-out").textContent = v + "°";
    if (S.robot && !S.animating) {
      S.robot = { ...S.robot, theta_deg: v };
      clearTimeout(headingTimer);
      headingTimer = setTimeout(() => placeRobot(S.robot.x, S.robot.y, v), 120);
      draw();
    }
  });
  let headingTimer = null;

  // -- toolbar ----------------------------------------------------------------------------------
  for (const b of document.querySelectorAll("#overlay-mode button")) {
    b.addEventListener("click", () => {
      S.overlay = b.dataset.overlay;
      for (const o of document.querySelectorAll("#overlay-mode button")) o.classList.toggle("active", o === b);
      buildOverlay();
      renderLegend();
      draw();
    });
  }
  for (const b of document.querySelectorAll("#heading-mode button")) {
    b.addEventListener("click", () => {
      S.headingMode = b.dataset.heading;
      for (const o of document.querySelectorAll("#heading-mode button")) o.classList.toggle("active", o === b);
      loadActivation();
    });
  }

  // -- options: hill-climb and TF ---------------------------------------------------------------
  function updateButtons() {
    const i = S.info;
    if (!i) return;
    const placed = !!S.scan;
    const busy = S.animating;
    const need = placed ? "" : "Click on the map first to place the robot. ";
    const learned = $("#hc-learned");
    if (!i.learned_hc.length) {
      learned.disabled = true;
      learned.title = "Not available: " + i.hc_learned_why_not + ".";
    } else if (!i.learned_hc.includes(S.unit)) {
      learned.disabled = true;
      learned.title = `This run learned hill-climbing only for units ${i.learned_hc.join(", ")}: pick one of those.`;
    } else {
      learned.disabled = !placed || busy;
      learned.title = need + `Run the option HC_${S.unit} the robot learned (Sarsa over the Top-4 winners, Sec. 3.4.2; greedy, no more learning).`;
    }
    for (const id of ["#hc-sampling", "#hc-model", "#tf-go"]) $(id).disabled = !placed || busy;
    if (!placed) for (const id of ["#hc-sampling", "#hc-model", "#tf-go"]) $(id).title = need;
    else {
      $("#hc-sampling").title = "Try each of the 4 small moves, undo it, keep the best; stop when none helps (Table 3.2)";
      $("#hc-model").title = "Predict each move's effect with a simple hand-made model of the laser instead of trying it (Sec. 5.2.1)";
      $("#tf-go").title = "Drive the chosen way while the winner stays the same; stop where it changes (Sec. 3.3)";
    }
    const j = S.scan ? S.scan.winner : null;
    const a = Number($("#tf-action").value);
    $("#tf-j").textContent = j === null ? "the winner where the robot stands" : `unit ${j}, the winner where the robot stands`;
    if (j === null) $("#tf-which").textContent = "";
    else if (tfLearned(a, j)) $("#tf-which").textContent = `Runs the learned option TF_${a},${j}: ${ACTIONS[a]}, with small corrections it learned, while unit ${j} wins.`;
    else $("#tf-which").textContent = `TF_${a},${j} (${ACTIONS[a]} while unit ${j} wins) was ${i.learned_tf.length ? "not learned by this run" : "never learned (no options in this run)"}: the open-loop version runs, repeating "${ACTIONS[a]}" until the winner changes.`;
    policyButtons();
  }
  const tfLearned = (a, j) => S.info.learned_tf.some((k) => k[0] === a && k[1] === j);
  $("#tf-action").addEventListener("change", updateButtons);

  for (const b of document.querySelectorAll("#hc-group button")) {
    b.addEventListener("click", () => runOption("hill-climb", { unit: S.unit, method: b.dataset.method }));
  }
  $("#tf-go").addEventListener("click", () => {
    const a = Number($("#tf-action").value);
    runOption("tf", { action: a, method: tfLearned(a, S.scan.winner) ? "learned" : "open_loop" });
  });

  async function runOption(kind, extra) {
    if (!S.robot || S.animating) return;
    const body = { x: S.robot.x, y: S.robot.y, theta_deg: S.robot.theta_deg, noise: $("#noise").checked, seed: Math.floor(Math.random() * 1e6), ...extra };
    const box = $("#option-result");
    box.hidden = false;
    box.className = "result";
    $("#result-title").textContent = kind === "tf" ? "Following a trajectory…" : "Hill-climbing…";
    $("#result-cause").textContent = "";
    $("#result-note").textContent = "";
    $("#local-max").innerHTML = "";
    let res;
    S.animating = true;
    updateButtons();
    try {
      res = await api("POST", `/api/runs/${S.runId}/demo/${kind}`, body);
    } catch (e) {
      S.animating = false;
      updateButtons();
      box.className = "result warn";
      $("#result-title").textContent = "It could not run";
      $("#result-cause").textContent = e.message;
      return;
    }
    res.done = false;
    S.lastOption = res;
    S.path = res.poses;
    S.pathColour = kind === "tf" ? TF_COLOUR : "#d6336c";
    await animate(res);
    S.animating = false;
    res.done = true;
    await placeRobot(res.end_pose.x, res.end_pose.y, res.end_pose.theta_deg);
    showResult(res);
    updateButtons();
  }

  // Plays the run's poses (classroom.js's player: pause, step, scrub, speed); resolves at the end.
  function animate(res) {
    const dur = Math.max(1200, Math.min(5000, res.steps * 12));
    return classroom.play(res.poses.length, dur, (k) => {
      draw(k);
      if (res.kind !== "policy") drawTrace(res, k);
    });
  }

  function showResult(res) {
    const box = $("#option-result");
    const m = { HC: "learned HC option", HC_sampling: "sampling", HC_model: "linear model", TF: "learned TF option", TF_macro: "open-loop macro" }[res.kind];
    if (res.kind.startsWith("HC")) {
      const samp = res.sampling_steps ? ` (${res.sampling_steps} of them trying a move and undoing it)` : "";
      $("#result-title").textContent = `Hill-climb on unit ${res.feature} (${m}): ${res.steps} primitive steps${samp}, activation ${f3(res.trace[0])} → ${f3(res.final_activation)}.`;
    } else {
      $("#result-title").textContent = `TF_${res.action},${res.feature} (${ACTIONS[res.action]} while unit ${res.feature} wins; ${m}): ${res.steps} primitive steps, ${(res.steps * 0.1).toFixed(1)} s.`;
    }
    $("#result-cause").textContent = "Why it stopped: " + res.cause_text;
    let hill = "";
    const a = S.activation;
    if (res.kind.startsWith("HC") && a && a.unit === res.feature && res.final_activation < a.max - 0.02) {
      hill = `This is the top of the nearest hill, not the highest point on the floor (★, ${f3(a.max)}): hill-climbing only ever goes up, so it stops on the first top it reaches. Each hill top is a distinctive state the robot can find again from nearby.`;
    }
    $("#result-note").textContent = [res.note, hill, res.noise ? "With noise on, each scan and move is slightly random, as on the real robot." : ""].filter(Boolean).join(" ");
    classroom.flatStartHint(res);
    const lm = res.local_max;
    const L = $("#local-max");
    L.innerHTML = "";
    if (lm) {
      box.className = "result " + (lm.is_local_max ? "ok" : "warn");
      const verdict = el("p", {}, lm.is_local_max
        ? `✓ A local maximum of unit ${res.feature}'s activation: each of the 4 one-step moves from here makes it lower (checked without noise).`
        : `✗ Not exactly a local maximum: one move would still raise the activation (checked without noise).`);
      verdict.style.margin = "4px 0 0";
      verdict.style.fontWeight = "600";
      L.append(verdict);
      const t = el("table");
      t.innerHTML = "<tr><th>one more step</th><th>activation after it</th><th>change</th></tr>";
      t.append(row(["stay here", f3(lm.f_end), ""]));
      for (const nb of lm.neighbours) {
        const tr = row([nb.action + (nb.stalled ? " (blocked by a wall)" : ""), f3(nb.f), (nb.delta >= 0 ? "+" : "") + (Math.abs(nb.delta) < 0.001 ? nb.delta.toExponential(1) : nb.delta.toFixed(4))]);
        tr.lastChild.className = nb.delta > 1e-9 ? "up" : "down";
        t.append(tr);
      }
      L.append(t);
    } else {
      box.className = "result " + (res.cause === "winner_changed" ? "ok" : "warn");
    }
    drawTrace(res, res.poses.length - 1);
  }
  function row(cells) {
    const tr = el("tr");
    for (const c of cells) tr.append(el("td", {}, c));
    return tr;
  }

  // The activation trace: f of the option's unit at each primitive step, and under it a strip
  // coloured by the winning unit (where TF's winner changes, the colour changes).
  function drawTrace(res, upto) {
    const c = $("#trace");
    const g = c.getContext("2d");
    const W = c.width, H = c.height;
    g.clearRect(0, 0, W, H);
    const L = 54, R = 16, T = 14, B = 48, strip = 10;
    const xs = res.index, ys = res.trace;
    const xmax = Math.max(1, xs[xs.length - 1]);
    let lo = Math.min(...ys.filter((v) => v !== null)), hi = Math.max(...ys.filter((v) => v !== null));
    const pad = Math.max(0.02, (hi - lo) * 0.15);
    lo = Math.max(0, lo - pad);
    hi = Math.min(1, hi + pad);
    const X = (s) => L + (s / xmax) * (W - L - R);
    const Y = (v) => T + (1 - (v - lo) / (hi - lo)) * (H - T - B - strip - 6);
    g.font = "12px system-ui, sans-serif";
    g.fillStyle = "#5d6678";
    g.strokeStyle = "#e3e6ec";
    g.lineWidth = 1;
    for (let k = 0; k <= 4; k++) {
      const v = lo + ((hi - lo) * k) / 4;
      g.beginPath();
      g.moveTo(L, Y(v));
      g.lineTo(W - R, Y(v));
      g.stroke();
      g.fillText(v.toFixed(3), 6, Y(v) + 4);
    }
    for (let k = 0; k <= 5; k++) {
      const s = Math.round((xmax * k) / 5);
      g.fillText(String(s), X(s) - 8, H - 20);
    }
    g.fillText("primitive steps (0.1 s each)", W / 2 - 70, H - 4);
    const sy = H - B - strip + 2;
    // Segment k -> k+1 is coloured by the winner of the scan after that step.
    const last = Math.min(upto, xs.length - 1);
    g.fillStyle = unitColour(res.winners[0]);
    g.fillRect(X(0), sy, 2, strip + 4);
    let runStart = 0;
    for (let k = 0; k < last; k++) {
      g.fillStyle = unitColour(res.winners[k + 1]);
      g.fillRect(X(xs[k]), sy, Math.max(1, X(xs[k + 1]) - X(xs[k]) + 0.5), strip + 4);
      if (k + 1 === last || res.winners[k + 2] !== res.winners[k + 1]) {
        const a = X(xs[runStart]), b = X(xs[k + 1]);
        if (b - a > 40) {
          g.fillStyle = "#111";
          g.font = "11px system-ui, sans-serif";
          g.fillText("unit " + res.winners[k + 1], (a + b) / 2 - 18, sy + 11);
        }
        runStart = k + 1;
      }
    }
    g.font = "12px system-ui, sans-serif";
    g.fillStyle = "#5d6678";
    g.fillText("winner", 6, sy + 11);
    g.strokeStyle = res.kind.startsWith("TF") ? TF_COLOUR : "#d6336c";
    g.lineWidth = 2;
    g.beginPath();
    for (let k = 0; k <= Math.min(upto, xs.length - 1); k++) {
      if (ys[k] === null) continue;
      if (k === 0) g.moveTo(X(xs[k]), Y(ys[k]));
      else g.lineTo(X(xs[k]), Y(ys[k]));
    }
    g.stroke();
    $("#trace-caption").textContent = res.kind.startsWith("TF")
      ? `Activation of unit ${res.feature} (the unit TF_${res.action},${res.feature} follows) at every step; the strip shows which unit won. TF ends where the strip changes colour.`
      : `Activation of unit ${res.feature} at every step of the climb: it rises, then levels off at the top (a distinctive state). The strip shows which unit won.`;
  }

  function clearTrace() {
    const c = $("#trace");
    const g = c.getContext("2d");
    g.clearRect(0, 0, c.width, c.height);
    g.fillStyle = "#8a93a5";
    g.font = "15px system-ui, sans-serif";
    g.fillText("Place the robot on the map, then press a hill-climb or TF button above:", 24, c.height / 2 - 10);
    g.fillText("the activation of the option's unit at every 0.1 s step is plotted here as the robot moves.", 24, c.height / 2 + 14);
    $("#trace-caption").textContent = "";
  }

  // -- the A1 policy ----------------------------------------------------------------------------
  function policyButtons() {
    const p = S.info && S.info.policy;
    const ok = !!(p && p.available);
    $("#policy-reset").disabled = !ok || S.animating;
    $("#policy-step").disabled = !ok || !S.policy.session || S.policy.done || S.animating;
    $("#policy-run").disabled = !ok || (S.animating && !S.policy.running); // resets first when needed
    if (!ok) {
      const why = p ? p.why : "pick a run";
      $("#policy-reset").title = "Not available: " + why;
      $("#policy-step").title = "Not available: " + why;
      $("#policy-totals").textContent = "Not available for this run: " + why + ". Pick a Navigate run (A1 or TF) to try it.";
    } else {
      $("#policy-reset").title = "Put the robot at the task's start (a fresh copy of the learned agent; it does not learn here)";
      $("#policy-step").title = S.policy.session ? "Take the next decision: the action with the highest learned value" : "Press Reset first";
    }
  }

  $("#policy-reset").addEventListener("click", () => policyReset());
  const A1_POLICY_HINT = $("#policy-hint").textContent;
  const ORACLE_POLICY_HINT =
    "A high-level action (the oracle A1) = follow a trajectory, then the sampling climber: it tries every move and keeps the best, so it ends at a local maximum of the feature (a diagnostic, not the thesis's learned hill-climbing). The robot decides only at the end of each.";
  // What each A1 action under an A2 option does, by the A1 layer's condition.
  const A1_ACTION_WORDS = { A1: "follow a trajectory, then hill-climb", "A1-oracle": "follow a trajectory, then the sampling climber: the oracle A1" };
  const A2_POLICY_HINTS = {
    A1: (layer) => `A high-level action (A2, Sec. 7.2.2) = drive to a gateway, or along a path segment, with A1 actions (each: ${A1_ACTION_WORDS[layer] || A1_ACTION_WORDS.A1}). One decision runs several A1 actions.`,
    A0: () => "A high-level action (A2, Sec. 7.2.2) = drive to a gateway, or along a path segment, with primitive actions: this run re-learned its options over A0 (the section's last paragraph). One decision runs many 0.1 s steps.",
  };
  async function policyReset() {
    try {
      const r = await api("POST", `/api/runs/${S.runId}/demo/policy/reset`, {});
      const a2Hint = () => (A2_POLICY_HINTS[r.options_over] || A2_POLICY_HINTS.A1)(r.a1_condition);
      $("#policy-hint").textContent = r.condition === "A2" ? a2Hint() : r.condition === "A1-oracle" ? ORACLE_POLICY_HINT : A1_POLICY_HINT;
      S.policy = { session: r.session, rows: [], done: false, start: r.pose, reset: r };
      S.path = null;
      await placeRobot(r.pose.x, r.pose.y, r.pose.theta_deg);
    } catch (e) {
      $("#policy-totals").textContent = e.message;
    }
    renderPolicy();
  }

  $("#policy-step").addEventListener("click", () => policyStep());
  async function policyStep() {
    if (!S.policy.session || S.policy.done) return;
    S.animating = true;
    policyButtons();
    let r;
    try {
      r = await api("POST", `/api/runs/${S.runId}/demo/policy/step`, { session: S.policy.session });
    } catch (e) {
      S.animating = false;
      $("#policy-totals").textContent = e.message;
      policyButtons();
      return;
    }
    S.path = r.poses;
    S.pathColour = unitColour(r.tf.j);
    await animate({ poses: r.poses, steps: r.steps, index: r.poses.map((_, k) => k), trace: r.poses.map(() => 0), winners: r.poses.map(() => r.end_winner), kind: "policy", feature: r.end_winner });
    S.path = null;
    S.policy.rows.push(r);
    S.policy.done = r.done;
    S.animating = false;
    await placeRobot(r.end_pose.x, r.end_pose.y, r.end_pose.theta_deg);
    renderPolicy();
  }

  function renderPolicy() {
    const t = $("#policy-table");
    const body = t.querySelector("tbody");
    body.innerHTML = "";
    const rows = S.policy.rows;
    t.hidden = rows.length === 0;
    rows.forEach((r, k) => {
      const tr = el("tr");
      if (k === rows.length - 1) tr.className = "latest";
      const what = el("td");
      const sw = el("span", { class: "swatch" });
      sw.style.background = unitColour(r.tf.j);
      what.append(sw, r.label);
      const steps = r.a2 ? `${r.steps} (${r.a2.a1_actions} A1)` : r.hc ? `${r.steps} (TF ${r.tf.steps} + HC ${r.hc.steps})` : String(r.steps);
      const win = el("td");
      const sw2 = el("span", { class: "swatch" });
      sw2.style.background = unitColour(r.end_winner);
      win.append(sw2, "unit " + r.end_winner);
      tr.append(el("td", { class: "num" }, String(r.decision)), what, el("td", { class: "num" }, steps), win, el("td", { class: "num" }, String(r.reward)));
      body.append(tr);
    });
    policyButtons();
    if (S.info && S.info.policy && S.info.policy.available) {
      if (!S.policy.session) $("#policy-totals").textContent = "Press Reset to put the robot at the start of the task it learned.";
      else {
        const steps = rows.reduce((s, r) => s + r.steps, 0);
        const reward = rows.reduce((s, r) => s + r.reward, 0);
        let end = "";
        const last = rows[rows.length - 1];
        if (last && last.reached) end = " Goal reached!";
        else if (last && last.timeout) end = " Time-out: the episode's step budget is spent.";
        const eps = S.policy.reset ? S.policy.reset.episodes_learned : "?";
        $("#policy-totals").textContent = `${rows.length} high-level action${rows.length === 1 ? "" : "s"} = ${steps.toLocaleString("en-US")} primitive steps (${(steps * 0.1).toFixed(0)} s), reward ${reward} so far.${end} This agent learned for ${eps} episode${eps === 1 ? "" : "s"} (the thesis: 1000), always picking the action it values most.`;
      }
    }
    draw();
  }

  // -- the guided tour --------------------------------------------------------------------------
  const TOUR = [
    {
      title: "What the robot senses",
      target: "#map-card",
      html: "<p>The robot (blue disc) has a <strong>laser range-finder</strong>: 180 beams spread over the half-circle in front of it, each measuring how far away the nearest wall is, up to 8 m. The red fan on the map is what it reads right now.</p><p>Those 180 numbers, ten times a second, are <em>all</em> it knows: it has no map and does not know where it is. Click anywhere on the floor to put it there and watch the fan change.</p>",
    },
    {
      title: "What a prototype is",
      target: "#units-card",
      html: "<p>While it wandered, the robot sorted the scans it saw into a few typical ones, using a <strong>Growing Neural Gas</strong> (GNG): a network that adds a unit where its units fit the scans badly. Each unit keeps a <strong>prototype</strong>: the typical scan it stands for, like \"corridor ahead\" or \"wall on the left\".</p><p>The tiles show every prototype; below them the chosen one is drawn two ways: around the robot (<em>egocentric</em>) and beam by beam (<em>sensor-centric</em>). Units joined in the GNG (its neighbours) have similar prototypes.</p>",
    },
    {
      title: "How much a scan looks like a prototype",
      target: "#map-card",
      html: "<p>A unit's <strong>activation</strong> f = exp(−d²/σ²) says how much the current scan looks like its prototype (d = distance between the two lists of 180 numbers): 1 means identical, 0 nothing alike. The colours on the floor show it for every spot the robot could stand on.</p><p>The <em>winner map</em> button colours each spot by the unit that matches best there: its <strong>perceptual neighbourhood</strong>. That is how the robot chops the world into regions.</p>",
    },
    {
      title: "What a distinctive state is",
      target: "#hc-group",
      html: "<p>A <strong>distinctive state</strong> is a spot where one unit's activation is at a <strong>local maximum</strong>: every small move makes the scan look less like the prototype. The robot can find it again from anywhere nearby, so it can use it as a landmark.</p><p><strong>Hill-climbing</strong> finds one: try each of the 4 small moves (forward, back, turn left, turn right), keep the best, and stop when none helps. Press <em>sampling</em> and watch the trace below rise and level off.</p>",
    },
    {
      title: "Moving between distinctive states",
      target: "#tf-group",
      html: "<p>To get from one region to the next, the robot <strong>follows a trajectory</strong> (TF): keep driving one way while the same unit wins; stop as soon as the winner changes, i.e. the robot has entered a new region. The strip under the trace shows the winner changing.</p><p>Then it hill-climbs in the new region, and is at the next distinctive state.</p>",
    },
    {
      title: "Why high-level actions shrink the task",
      target: "#policy-card",
      html: "<p>One <strong>high-level action</strong> (A1) = follow a trajectory, then hill-climb. It replaces tens or hundreds of primitive steps of 0.1 s. Crossing the T-Maze takes a few thousand primitive steps but only <strong>tens of A1 actions</strong>, so the robot has far fewer decisions to learn, and each lands in a place it recognises.</p><p>With a Navigate run, press <em>Reset</em>, then <em>Step</em>: each row is one decision, labelled with what it did.</p>",
    },
  ];

  function showTour(k) {
    document.querySelectorAll(".tour-focus").forEach((n) => n.classList.remove("tour-focus"));
    if (k === null) {
      $("#tour").hidden = true;
      S.tourStep = null;
      return;
    }
    const step = TOUR[k];
    S.tourStep = k;
    $("#tour").hidden = false;
    $("#tour-count").textContent = `Guided tour · step ${k + 1} of ${TOUR.length}`;
    $("#tour-title").textContent = step.title;
    $("#tour-body").innerHTML = step.html;
    $("#tour-back").disabled = k === 0;
    $("#tour-next").textContent = k === TOUR.length - 1 ? "Finish" : "Next";
    const target = $(step.target);
    if (target) {
      target.classList.add("tour-focus");
      target.scrollIntoView({ block: "center", behavior: "instant" });
    }
  }
  $("#tour-open").addEventListener("click", () => showTour(0));
  $("#tour-next").addEventListener("click", () => showTour(S.tourStep + 1 < TOUR.length ? S.tourStep + 1 : null));
  $("#tour-back").addEventListener("click", () => showTour(Math.max(0, S.tourStep - 1)));
  $("#tour-close").addEventListener("click", () => showTour(null));
  document.addEventListener("keydown", (e) => {
    if (e.key === "Escape" && S.tourStep !== null) showTour(null);
  });
  S.tour = TOUR;

  $("#run-select").addEventListener("change", (e) => selectRun(e.target.value));
  places.wire();
  // What classroom.js's tour "show me", run-to-goal and presentation mode drive.
  window.demoActions = { selectRun, selectUnit, placeRobot, runOption, policyReset, policyStep, showTour, draw, setOverlay: (mode) => $(`#overlay-mode button[data-overlay="${mode}"]`).click() };
  policyButtons();
  loadRuns();
})();
