// SODA Lab teaching demo, the classroom (issue 16): the animation player (pause, step,
// scrub, speed) every demo animation goes through, "run to goal" for the learned policy,
// the guided tour's "show me" (it does each step for the teacher), the hint for a climb
// with nothing to climb, and presentation mode (large text, everything on a 1280 x 720
// projector without scrolling; ?present=1 opens in it). An ES module, no build step:
// demo.js imports `classroom` (play, flatStartHint; also window.sodaClassroom, for tests and
// the console) and exposes window.demoState and window.demoActions, which this reads.

const $ = (sel) => document.querySelector(sel);
const S = () => window.demoState;
const A = () => window.demoActions;
const SPEEDS = [0.25, 0.5, 1, 2, 4];

// -- the animation player ---------------------------------------------------------------------
// play(n, durationMs, onFrame): shows frames 0..n-1 over durationMs at speed 1; resolves
// when frame n-1 has been shown. Pause holds the frame, step shows the next one, the
// scrubber jumps to any frame (also after the end, until the next animation starts).
const P = { n: 0, k: 0, rate: 0, onFrame: null, resolve: null, playing: false, last: 0, path: null };

function play(n, durationMs, onFrame) {
  if (P.resolve) P.resolve(); // a newer animation replaces an unfinished one
  Object.assign(P, { n, k: 0, onFrame, rate: (n - 1) / Math.max(1, durationMs), playing: !$("#pl-play").dataset.held, last: performance.now(), path: S().path });
  const scrub = $("#pl-scrub");
  scrub.max = String(Math.max(0, n - 1));
  scrub.value = "0";
  $("#player").classList.add("active");
  show(0);
  return new Promise((resolve) => {
    P.resolve = resolve;
    if (n <= 1) return finish();
    requestAnimationFrame(tick);
  });
}

function tick(t) {
  if (!P.resolve) return;
  if (P.playing) {
    const speed = SPEEDS[Number($("#pl-speed").value)] || 1;
    P.k = Math.min(P.n - 1, P.k + (t - P.last) * P.rate * speed);
    show(Math.round(P.k));
    if (P.k >= P.n - 1) return finish();
  }
  P.last = t;
  requestAnimationFrame(tick);
}

function show(k) {
  k = Math.max(0, Math.min(P.n - 1, k));
  $("#pl-scrub").value = String(k);
  $("#pl-pos").textContent = `step ${k.toLocaleString("en-US")} of ${Math.max(0, P.n - 1).toLocaleString("en-US")}`;
  if (P.onFrame) P.onFrame(k);
}

function finish() {
  const r = P.resolve;
  P.resolve = null;
  P.k = P.n - 1;
  show(P.n - 1);
  if (r) r();
}

function setPlaying(on) {
  P.playing = on;
  P.last = performance.now();
  const b = $("#pl-play");
  b.textContent = on ? "❚❚ Pause" : "▶ Play";
  b.setAttribute("aria-pressed", on ? "false" : "true");
  if (on) delete b.dataset.held;
  else b.dataset.held = "1";
}

// After the end the frames can still be looked at, as long as the drawn path is the same.
const canScrub = () => P.onFrame && (P.resolve || (S().path && S().path === P.path));

function wirePlayer() {
  $("#pl-play").addEventListener("click", () => setPlaying(!P.playing));
  $("#pl-step").addEventListener("click", () => {
    if (!canScrub()) return;
    setPlaying(false);
    P.k = Math.min(P.n - 1, Math.floor(P.k) + 1);
    if (P.resolve && P.k >= P.n - 1) return finish();
    show(P.k);
  });
  $("#pl-scrub").addEventListener("input", () => {
    if (!canScrub()) return;
    P.k = Number($("#pl-scrub").value);
    if (P.resolve && P.k >= P.n - 1) return finish();
    show(P.k);
  });
  $("#pl-speed").addEventListener("input", () => {
    $("#pl-speed-out").textContent = SPEEDS[Number($("#pl-speed").value)] + "×";
  });
  setPlaying(true);
}

// -- hints ------------------------------------------------------------------------------------
// A climb that starts where its unit's activation is (nearly) 0 may have no slope to feel.
function flatStartHint(res) {
  const old = $("#flat-hint");
  if (old) old.remove();
  if (!res.kind || !res.kind.startsWith("HC") || !res.trace || !res.trace.length) return;
  if (res.trace[0] > 1e-3) return;
  const s = S();
  // The winner where the climb started (the trace's first), else where the robot is now.
  const winner = res.winners && res.winners.length ? res.winners[0] : s.scan ? s.scan.winner : null;
  const hint = document.createElement("p");
  hint.className = "hint-box";
  hint.id = "flat-hint";
  const gain = res.final_activation - res.trace[0];
  const outcome = gain > 0.01 ? ` (This time it found a slope after all: ${res.trace[0].toFixed(3)} → ${res.final_activation.toFixed(3)}.)` : " (It found none here.)";
  hint.textContent = `Hint: unit ${res.feature}'s activation was only ${res.trace[0].toFixed(3)} where the robot started: far from anything like its prototype, where a climb may find no slope at all.${outcome} For a clear climb, pick the winner${winner !== null && winner !== res.feature ? ` (unit ${winner})` : ""}, or move the robot to where the map is bright for unit ${res.feature}.`;
  if (winner !== null && winner !== res.feature) {
    const b = document.createElement("button");
    b.type = "button";
    b.textContent = `Pick unit ${winner}, the winner`;
    b.addEventListener("click", () => A().selectUnit(winner));
    hint.append(" ", b);
  }
  $("#result-note").after(hint);
}

// -- run to goal ------------------------------------------------------------------------------
// Repeats the one-action step (POST .../policy/step) until the goal or the time-out.
async function runToGoal() {
  const s = S();
  if (s.policy.running) {
    s.policy.running = false; // a second press stops after the current action
    return;
  }
  if (!s.policy.session || s.policy.done) await A().policyReset();
  s.policy.running = true;
  $("#policy-run").textContent = "Stop";
  $("#policy-run").disabled = false;
  try {
    while (s.policy.running && s.policy.session && !s.policy.done) {
      const before = s.policy.rows.length;
      await A().policyStep();
      if (s.policy.rows.length === before) break; // the step failed: its message is shown
    }
  } finally {
    s.policy.running = false;
    $("#policy-run").textContent = "Run to goal";
    A().placeRobot(s.robot.x, s.robot.y, s.robot.theta_deg, false);
  }
}

// -- the tour's "show me" ---------------------------------------------------------------------
// Each step of the tour (by its title) done for the teacher: pick a run, a unit, place the
// robot, switch the map, climb, follow a trajectory, step the policy.
const SHOW = {
  "What the robot senses": async () => {
    await ensureRun();
    const st = firstStart();
    if (st) await A().placeRobot(st[0], st[1], st[2]);
    return "The robot is at the map's start; the red fan is its laser.";
  },
  "What a prototype is": async () => {
    await ensureRun();
    const s = S();
    if (!s.scan) await SHOW["What the robot senses"]();
    await A().selectUnit(S().scan.winner);
    return `Unit ${S().unit}, the winner where the robot stands, is picked: its prototype is drawn below the tiles.`;
  },
  "How much a scan looks like a prototype": async () => {
    await SHOW["What a prototype is"]();
    A().setOverlay("activation");
    await until(() => S().activation && S().activation.unit === S().unit);
    return `The floor is coloured by unit ${S().unit}'s activation: bright where the scan looks like its prototype.`;
  },
  "What a distinctive state is": async () => {
    await ensureRun();
    const st = firstStart();
    if (st) await A().placeRobot(st[0], st[1], st[2]);
    await A().selectUnit(S().scan.winner);
    await A().runOption("hill-climb", { unit: S().unit, method: "sampling" });
    const r = S().lastOption;
    return r ? `The robot climbed unit ${r.feature}'s activation from ${r.trace[0].toFixed(3)} to ${r.final_activation.toFixed(3)} in ${r.steps} steps and stopped at a distinctive state.` : "";
  },
  "Moving between distinctive states": async () => {
    await ensureRun();
    if (!S().scan) await SHOW["What the robot senses"]();
    $("#tf-action").value = "0";
    $("#tf-action").dispatchEvent(new Event("change"));
    $("#tf-go").click();
    await until(() => S().lastOption && S().lastOption.kind.startsWith("TF") && S().lastOption.done, 60000);
    const r = S().lastOption;
    return `The robot drove forward for ${r.steps} steps while unit ${r.feature} won, and stopped where the winner changed.`;
  },
  "Why high-level actions shrink the task": async () => {
    const nav = S().runs.find((r) => r.policy);
    if (!nav) return "No Navigate run with a learned A1 or TF policy yet: start one on the Runs page, then press Show me again.";
    if (S().runId !== nav.id) {
      $("#run-select").value = nav.id;
      await A().selectRun(nav.id);
    }
    await A().policyReset();
    for (let i = 0; i < 3 && !S().policy.done; i++) await A().policyStep();
    const rows = S().policy.rows;
    const steps = rows.reduce((t, r) => t + r.steps, 0);
    return `${rows.length} high-level actions took ${steps.toLocaleString("en-US")} primitive steps: press Run to goal for the whole trip.`;
  },
};

async function ensureRun() {
  await until(() => S().ready || (S().runs && S().runs.length === 0), 60000);
  if (!S().runs.length) throw new Error("No run with a trained feature map yet: start an Explore run on the Runs page first.");
}

function firstStart() {
  const i = S().info;
  const p = i && i.policy && i.policy.start;
  if (p) return [p.x, p.y, p.theta_deg];
  const starts = Object.values((i && i.map.starts) || {});
  return starts.length ? starts[0] : null;
}

function until(pred, timeout = 30000) {
  return new Promise((resolve, reject) => {
    const t0 = performance.now();
    const check = () => {
      if (pred()) return resolve();
      if (performance.now() - t0 > timeout) return reject(new Error("timed out"));
      setTimeout(check, 50);
    };
    check();
  });
}

async function showMe() {
  const s = S();
  const step = s.tour && s.tourStep !== null ? s.tour[s.tourStep] : null;
  const act = step && SHOW[step.title];
  const out = $("#tour-shown");
  if (!act) return;
  const b = $("#tour-show");
  b.disabled = true;
  out.textContent = "Doing it…";
  try {
    out.textContent = (await act()) || "Done.";
  } catch (e) {
    out.textContent = e.message;
  } finally {
    b.disabled = false;
    s.tourShown = s.tourStep;
  }
}

// -- presentation mode ----------------------------------------------------------------------
function setPresent(on) {
  document.body.classList.toggle("present", on);
  // The activation trace sits under the map on a projector (it is the options card's last figure).
  $(on ? "#map-card" : "#options-card").appendChild($(".trace-fig"));
  const b = $("#present-toggle");
  b.setAttribute("aria-pressed", on ? "true" : "false");
  b.textContent = on ? "Leave presentation" : "Presentation mode";
  const url = new URL(location.href);
  if (on) url.searchParams.set("present", "1");
  else url.searchParams.delete("present");
  history.replaceState(null, "", url);
  if (S() && S().info) A().draw();
}

function wire() {
  wirePlayer();
  $("#policy-run").addEventListener("click", runToGoal);
  $("#tour-show").addEventListener("click", showMe);
  for (const id of ["#tour-next", "#tour-back", "#tour-open"]) $(id).addEventListener("click", () => ($("#tour-shown").textContent = ""));
  $("#present-toggle").addEventListener("click", () => setPresent(!document.body.classList.contains("present")));
  if (new URLSearchParams(location.search).get("present") === "1") setPresent(true);
}

export const classroom = { play, flatStartHint, runToGoal, showMe, setPresent, player: P };
window.sodaClassroom = classroom;
if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", wire);
else wire();
