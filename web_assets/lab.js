// SODA Lab page: run list, new-run form, controls for the selected run, the live scene.
// Plain JavaScript, no build step, no CDN. Talks to the REST API under /api; the scene is
// viser's own client in an iframe, connected through the app's websocket relay (/viser/ws).
import { api, messageOf } from "./api.js";
import { records } from "./records.js"; // names, tags, filters, delete, compare
import { scenePlaces } from "./sceneplaces.js"; // the scene's A2 overlay button

(() => {
  const $ = (sel) => document.querySelector(sel);
  const fmt = (n) => (n === undefined || n === null || n === "" ? "–" : Number(n).toLocaleString("en-US"));
  const listOf = (data, key) => (Array.isArray(data) ? data : (data && data[key]) || []);

  // -- the kinds of run: GET /api/kinds (the server's registry) is the only list --------------
  // kind -> {label, hint, speed, steps, episodes, gng_steps, stepsHint, pausable, steppable,
  // speed_control}, filled by loadKinds.
  const KINDS = {};
  const OPTION_HINTS = {
    tf: "TF: follow a trajectory in direction a_i while the start's winning feature stays the winner (Sec. 3.3; Sec. 5.1: forward, Top-3 states).",
    hc: "HC: climb the start's winning feature to a local maximum, a distinctive state (Sec. 3.4; Sec. 5.2: Top-4 states).",
    a1: "A1: one abstract action: TF, then HC on the feature where TF ended (Sec. 3.5).",
  };
  const CONDITION_HINTS = {
    A1: "A1: each action runs TF_ij, then HC on the feature where TF ended: |A1| = 4 in every state (Sec. 3.1 step 5, 6.1).",
    "A1-oracle": "A1-oracle: TF_ij, then the sampling climber instead of the learned HC: it tries each move and keeps the best, so it ends at a local maximum of the feature (not the thesis's; the oracle of E6.2; an A2 run can build on it).",
    TF: "TF only: the same without the HC step, the ablation of Sec. 6.2.",
    A0: "A0: forward, backward, left, right, one primitive step each (the baseline of Sec. 6.1; slower here: a Python loop).",
  };
  const EXPERIMENT_LABELS = {
    tf: "tf: E5.1 trajectory following (Sec. 5.1)",
    hc: "hc: E5.2 hill climbing (Sec. 5.2)",
    tmaze: "tmaze: E6.1 navigation in the T-Maze (Sec. 6.1)",
    ablation: "ablation: E6.2 A1 vs TF-only vs A0 (Sec. 6.2)",
    aces: "aces: E6.3 navigation on the ACES floor (Sec. 6.3)",
    a2: "a2: A2 places, paths and gateways over A1 (Sec. 7.2.2)",
  };
  const EXPERIMENT_MAPS = { tf: "tmaze", hc: "tmaze", tmaze: "tmaze", ablation: "tmaze", aces: "aces4", a2: "tmaze" };
  const FIGURE = /\.(png|svg)$/i;
  const TERMINAL = new Set(["finished", "failed", "stopped"]);

  const state = {
    runs: new Map(), // id -> run
    order: [], // ids as the server lists them
    selected: null,
    maps: new Map(),
    formSpeed: null,
    formSpeedTouched: false,
    events: null,
    eventsFor: null,
  };

  // -- health --------------------------------------------------------------------------------
  async function pollHealth() {
    const el = $("#health");
    try {
      const h = await api("GET", "/api/health");
      el.className = "health ok";
      const active = h && h.runs_active !== undefined ? ` · ${h.runs_active} active` : "";
      el.textContent = `server ok${h && h.version ? " · v" + h.version : ""}${active}`;
    } catch (e) {
      el.className = "health bad";
      el.textContent = e.status === 401 || e.status === 403 ? "access token needed (?token=…)" : "server unreachable";
    }
  }

  // -- the new-run form ----------------------------------------------------------------------
  function setFormSpeed(speed) {
    state.formSpeed = speed;
    for (const b of document.querySelectorAll("#f-speed button")) {
      const on = b.dataset.speed === speed;
      b.classList.toggle("active", on);
      b.setAttribute("aria-checked", on ? "true" : "false");
    }
  }

  const kindOf = () => $("#f-kind").value;

  // What a run does in a few words: its kind's headline template filled from its config.
  function headlineOf(run) {
    const t = (KINDS[run.kind] || {}).headline;
    if (!t || !run.config) return "";
    return " " + t.replace(/\{(\w+)\}/g, (_, key) => String(run.config[key] ?? "?"));
  }

  // Shows the parts of the form the chosen kind takes, as GET /api/kinds describes it: a part
  // marked data-param="p" when the kind's params have p, data-needs="c" when it has
  // capability c (chooses_map, speed_control). The page names no kind.
  function showKindFields() {
    const k = KINDS[kindOf()];
    if (!k) return; // the kinds are not loaded yet
    for (const el of document.querySelectorAll("#run-form [data-param]")) el.hidden = !(el.dataset.param in k.props);
    for (const el of document.querySelectorAll("#run-form [data-needs]")) el.hidden = !k[el.dataset.needs];
    $("#gng-steps-row").hidden = !!$("#f-gng-run").value;
  }

  // The JSON-schema types of a param ("integer", "string", "null", ...) and its minimum.
  const typesOf = (spec) => (spec.anyOf ? spec.anyOf.map((t) => t.type) : [spec.type]);
  const minimumOf = (spec) => {
    const t = spec.anyOf ? spec.anyOf.find((x) => x.type === "integer") || {} : spec;
    return t.minimum !== undefined ? t.minimum : t.exclusiveMinimum !== undefined ? t.exclusiveMinimum + 1 : 0;
  };

  // The run's params from the form's visible controls whose name is one of the kind's params
  // (typed by its schema: an integer is checked, an empty optional value is null); null when
  // a field is wrong (its message is shown beside it).
  function paramsOf(k) {
    const params = {};
    let ok = true;
    for (const el of document.querySelectorAll("#run-form [name]")) {
      const spec = k.props[el.name];
      if (!spec || el.closest("[hidden]")) continue; // not this kind's, or not in use
      const types = typesOf(spec);
      const raw = el.value.trim();
      if (raw === "" && types.includes("null")) params[el.name] = null;
      else if (types.includes("boolean")) params[el.name] = raw === "true";
      else if (types.includes("integer")) {
        const v = checkInt(el.name, minimumOf(spec), el);
        if (v === null) ok = false;
        params[el.name] = v;
      } else params[el.name] = raw;
    }
    return ok ? params : null;
  }

  function applyKindDefaults() {
    const kind = kindOf();
    const k = KINDS[kind];
    if (!k) return; // the kinds are not loaded yet
    if (k.steps !== undefined) $("#f-steps").value = k.steps;
    if (k.episodes !== undefined) $("#f-episodes").value = k.episodes;
    if (k.gng_steps !== undefined) $("#f-gng-steps").value = k.gng_steps;
    $("#kind-hint").textContent = k.hint;
    $("#steps-hint").textContent = k.stepsHint || "";
    if (!state.formSpeedTouched) setFormSpeed(k.speed);
    showKindFields();
    showOptionHint();
    showWhichHint();
    showConditionHint();
  }

  function showConditionHint() {
    $("#condition-hint").textContent = CONDITION_HINTS[$("#f-condition").value] || "";
  }

  function showOptionHint() {
    $("#option-hint").textContent = OPTION_HINTS[$("#f-option").value] || "";
    $("#f-action").disabled = $("#f-option").value === "hc";
  }

  function showWhichHint() {
    const which = $("#f-which").value;
    const map = EXPERIMENT_MAPS[which];
    $("#which-hint").textContent =
      (map ? `Runs on the ${map} map (fixed by the thesis). ` : "") +
      "quick is what CI runs; full is the thesis's size and takes hours (run it with the lab left open, or from the command line).";
  }

  // The start poses of the chosen map, and the finished explore runs on it (their GNG).
  function fillStartsAndGngs() {
    const m = state.maps.get($("#f-map").value);
    const sel = $("#f-start");
    const keep = sel.value;
    sel.textContent = "";
    const add = (parent, value, text) => {
      const opt = document.createElement("option");
      opt.value = value;
      opt.textContent = text;
      parent.appendChild(opt);
    };
    const starts = (m && m.starts) || {};
    const names = Object.keys(starts);
    add(sel, "map", names.length ? `the map's first start (${names[0]})` : "the map's first start");
    for (const n of names) add(sel, n, `${n} (${starts[n].map((v) => (+v).toFixed(1)).join(", ")})`);
    add(sel, "random", "random free pose (a new one every episode)");
    sel.value = [...sel.options].some((o) => o.value === keep) ? keep : "map";

    // Navigation: start and goal names (the map's first task when left empty).
    const task = ((m && m.tasks) || [])[0] || [];
    const targets = Object.assign({}, starts, (m && m.targets) || {});
    for (const [id, pool, first] of [["#f-nav-start", starts, task[0]], ["#f-nav-goal", targets, task[1]]]) {
      const nsel = $(id);
      const nkeep = nsel.value;
      nsel.textContent = "";
      add(nsel, "", first ? `the map's first task (${first})` : "the map's first task");
      for (const n of Object.keys(pool)) add(nsel, n, n);
      nsel.value = [...nsel.options].some((o) => o.value === nkeep) ? nkeep : "";
    }

    const gsel = $("#f-gng-run");
    const gkeep = gsel.value;
    gsel.textContent = "";
    add(gsel, "", "train a new GNG first (exploration inside this run)");
    for (const id of state.order) {
      const r = state.runs.get(id);
      if (!r || !(KINDS[r.kind] || {}).gng_source || r.map !== $("#f-map").value) continue;
      if (r.status !== "finished" && r.status !== "stopped") continue;
      const units = (r.progress || {}).units;
      add(gsel, id, `explore run ${id}: ${fmt((r.progress || {}).steps)} steps${units ? ", " + units + " units" : ""}`);
    }
    gsel.value = [...gsel.options].some((o) => o.value === gkeep) ? gkeep : "";
    // A2 runs build on a finished navigation run of this map, of a condition the kind takes.
    const asel = $("#f-a1-run");
    const akeep = asel.value;
    const layers = (KINDS[kindOf()] || {}).a1_conditions || [];
    asel.textContent = "";
    add(asel, "", `pick a finished ${layers.join(" or ") || "A1"} Navigate run`);
    for (const id of state.order) {
      const r = state.runs.get(id);
      if (!r || r.map !== $("#f-map").value || r.status !== "finished") continue;
      const cond = (r.config || {}).condition; // navigate runs' configs have one
      if (!layers.includes(cond)) continue;
      add(asel, id, `${r.name || cond + " run"} ${id}: ${cond}, ${fmt((r.progress || {}).episodes)} episodes`);
    }
    asel.value = [...asel.options].some((o) => o.value === akeep) ? akeep : "";
    showKindFields();
  }

  async function loadKinds() {
    try {
      const data = await api("GET", "/api/kinds");
      const menu = $("#f-kind");
      const keepKind = menu.value;
      menu.textContent = "";
      for (const info of listOf(data, "kinds")) {
        const d = info.defaults || {};
        const props = (info.params_schema && info.params_schema.properties) || {};
        const k = (KINDS[info.kind] = {
          props,
          chooses_map: info.chooses_map !== false,
          gng_source: !!info.gng_source,
          a1_conditions: info.a1_conditions || [],
          headline: info.headline || "",
          label: info.label,
          hint: info.hint,
          speed: info.default_speed,
          pausable: info.pausable,
          steppable: info.steppable,
          speed_control: info.speed_control,
          stepsHint: props.steps && props.steps.description,
        });
        if (Number.isInteger(d.steps)) k.steps = d.steps;
        if (Number.isInteger(d.episodes)) k.episodes = d.episodes;
        if (Number.isInteger(d.gng_steps)) k.gng_steps = d.gng_steps;
        const opt = document.createElement("option");
        opt.value = info.kind;
        opt.textContent = info.label || info.kind;
        menu.appendChild(opt);
        const which = info.params_schema && info.params_schema.properties && info.params_schema.properties.which;
        if (which && Array.isArray(which.enum)) {
          const sel = $("#f-which");
          const keep = sel.value;
          sel.textContent = "";
          for (const w of which.enum) {
            const opt = document.createElement("option");
            opt.value = w;
            opt.textContent = EXPERIMENT_LABELS[w] || w;
            sel.appendChild(opt);
          }
          sel.value = which.enum.includes(keep) ? keep : which.enum[0];
        }
      }
      if (KINDS[keepKind]) menu.value = keepKind;
    } catch (e) {
      $("#kind-hint").textContent = "Could not load the kinds of run: " + e.message;
    }
    applyKindDefaults();
  }

  async function loadMaps() {
    try {
      const data = await api("GET", "/api/maps");
      const maps = listOf(data, "maps").map((m) => (typeof m === "string" ? { name: m } : m));
      if (!maps.length) return;
      const sel = $("#f-map");
      const keep = sel.value;
      sel.textContent = "";
      for (const m of maps) {
        state.maps.set(m.name, m);
        const opt = document.createElement("option");
        opt.value = m.name;
        const size = m.width_m ? ` (${(+m.width_m).toFixed(0)} × ${(+m.height_m).toFixed(0)} m)` : "";
        opt.textContent = m.name + size + (m.builtin === false ? " · yours" : "");
        sel.appendChild(opt);
      }
      // ?map=NAME (the map editor's "use this map" link) picks the map on first load.
      const asked = new URLSearchParams(location.search).get("map");
      const first = state.maps.has(asked) ? asked : state.maps.has("tmaze") ? "tmaze" : maps[0].name;
      sel.value = state.maps.has(keep) && keep !== "" && sel.dataset.loaded ? keep : first;
      sel.dataset.loaded = "1";
      showMapHint();
      fillStartsAndGngs();
    } catch (e) {
      $("#map-hint").textContent = "Could not list the maps: " + e.message;
    }
  }

  function showMapHint() {
    const m = state.maps.get($("#f-map").value);
    const text = (m && m.description) || "";
    $("#map-hint").textContent = text.length > 220 ? text.slice(0, 217) + "…" : text;
  }

  const FIELDS = [
    "steps", "seed", "map", "speed", "kind", "paused", "episodes", "gng_run", "gng_steps",
    "option", "start", "action", "which", "scale", "workers", "condition", "goal", "max_steps", "walk", "a1_run",
  ];
  // The form's control for a field: the one in use where several share a name (start).
  const inputOf = (field) =>
    [...document.querySelectorAll(`#run-form [name="${field}"]`)].find((el) => !el.closest("[hidden]")) ||
    document.querySelector("#f-" + field.replace(/_/g, "-"));

  function clearErrors() {
    for (const el of document.querySelectorAll("#run-form .field-error")) el.textContent = "";
    for (const el of document.querySelectorAll("#run-form .invalid")) el.classList.remove("invalid");
    $("#form-error").textContent = "";
  }

  function showFieldError(field, message) {
    // The slot of the shown form (options and navigate both have a start).
    const slots = [...document.querySelectorAll(`#run-form .field-error[data-field="${field}"]`)];
    const slot = slots.find((el) => !el.closest("[hidden]")) || slots[0];
    if (!slot) {
      $("#form-error").textContent = message;
      return;
    }
    slot.textContent = slot.textContent ? slot.textContent + "; " + message : message;
    const input = inputOf(field);
    if (input) input.classList.add("invalid");
  }

  // Puts each message of a 4xx answer beside the field it names.
  function showApiErrors(err) {
    const detail = err.data && err.data.detail;
    if (Array.isArray(detail) && detail.length) {
      for (const e of detail) {
        const loc = (e.loc || []).map(String);
        const field = [...loc].reverse().find((p) => FIELDS.includes(p));
        showFieldError(field || "form", (field ? "" : loc.filter((p) => p !== "body").join(".") + ": ") + e.msg);
      }
      return;
    }
    const text = messageOf(err.data) || err.message;
    const field = FIELDS.find((f) => new RegExp(`\\b${f}\\b`, "i").test(text));
    showFieldError(field || "form", text);
  }

  function checkInt(field, min, input = inputOf(field)) {
    const raw = input.value.trim();
    const v = Number(raw);
    if (raw === "" || !Number.isInteger(v) || v < min) {
      showFieldError(field, `${field} must be a whole number ≥ ${min}`);
      return null;
    }
    return v;
  }

  async function submitRun(ev) {
    ev.preventDefault();
    clearErrors();
    const kind = kindOf();
    const seed = checkInt("seed", 0);
    const k = KINDS[kind];
    if (!k) return showFieldError("kind", "the kinds of run are not loaded yet: reload the page");
    const params = paramsOf(k);
    if (params === null) return;
    if (seed === null) return;
    const body = { kind, seed, params };
    if (!$("#map-row").hidden) body.map = $("#f-map").value; // an experiment has its own map
    if (state.formSpeed && k.speed_control) body.speed = state.formSpeed;
    Object.assign(body, records.formLabels());
    const btn = $("#start-btn");
    btn.disabled = true;
    btn.textContent = "Starting…";
    try {
      const created = await api("POST", "/api/runs", body);
      $("#f-name").value = ""; // a name is for one run; the tags often go on to the next
      saveForm();
      await refreshRuns();
      if (created && created.id) selectRun(created.id);
    } catch (e) {
      showApiErrors(e);
    } finally {
      btn.disabled = false;
      btn.textContent = "Start run";
    }
  }

  // -- the run list --------------------------------------------------------------------------
  async function refreshRuns() {
    try {
      const data = await api("GET", "/api/runs");
      const runs = listOf(data, "runs");
      state.order = runs.map((r) => r.id);
      state.runs = new Map(runs.map((r) => [r.id, r]));
      renderRuns();
      renderSelected();
      const props = (KINDS[kindOf()] || {}).props || {};
      const learns = "gng_run" in props || "a1_run" in props;
      if (learns && document.activeElement !== $("#f-gng-run")) fillStartsAndGngs();
    } catch (_) {
      // The health pill says what is wrong; keep the last list on screen.
    }
  }

  // Progress as a fraction: steps of total, or (options, experiments) episodes of their total.
  function progressOf(run) {
    const p = run.progress || {};
    const total = p.total || (run.config && run.config.steps) || 0;
    const out = { steps: p.steps || 0, total, episodes: p.episodes || 0, units: p.units, episodesTotal: p.episodes_total || 0 };
    const byEpisodes = out.episodesTotal && p.phase !== "gng";
    out.fraction = byEpisodes ? out.episodes / out.episodesTotal : total ? out.steps / total : 0;
    if (TERMINAL.has(run.status) && run.status === "finished") out.fraction = 1;
    out.label = byEpisodes
      ? `${fmt(out.episodes)} / ${fmt(out.episodesTotal)} episodes`
      : `${fmt(out.steps)}${total ? " / " + fmt(total) : ""} steps` + (p.phase === "gng" ? " (GNG)" : "");
    out.preparing = !!p.preparing && run.status === "running";
    if (out.preparing) out.label = "preparing (compiling, first run only)";
    return out;
  }

  function renderRuns() {
    const ul = $("#runs");
    ul.textContent = "";
    $("#runs-empty").hidden = state.order.length > 0;
    let shown = 0;
    for (const id of state.order) {
      const run = state.runs.get(id);
      if (!records.keep(run)) continue;
      shown += 1;
      const p = progressOf(run);
      const li = document.createElement("li");
      li.dataset.id = id;
      li.className = id === state.selected ? "selected" : "";
      const title = document.createElement("span");
      title.className = "title";
      title.textContent = `${run.kind} · ${run.map}`;
      const pill = document.createElement("span");
      pill.className = "pill " + run.status;
      pill.textContent = run.status;
      const sub = document.createElement("span");
      sub.className = "sub";
      const what = headlineOf(run);
      title.textContent = `${run.kind}${what} · ${run.map}`;
      sub.textContent = `${id} · seed ${run.seed} · ${p.label}`;
      const mini = document.createElement("div");
      mini.className = "mini";
      const fill = document.createElement("div");
      fill.style.width = (100 * Math.min(1, p.fraction)).toFixed(1) + "%";
      mini.appendChild(fill);
      li.append(title, pill, sub, mini);
      records.decorate(li, run, title);
      li.addEventListener("click", () => selectRun(id));
      ul.appendChild(li);
    }
    records.afterList(shown);
    return shown;
  }

  // -- the selected run: progress and controls -----------------------------------------------
  async function selectRun(id) {
    if (state.selected !== id) {
      state.selected = id;
      $("#control-msg").textContent = "";
      openEvents(id);
      records.onSelect(id);
      scenePlaces.select(id);
    }
    renderRuns();
    renderSelected();
    await watchInScene(id);
  }

  // -- what the scene shows ------------------------------------------------------------------
  // The scene is one for every viewer: another tab's click, or a newly started run, changes
  // it. So the note says what GET /api/scene reports it shows, never what this tab asked for.
  async function watchInScene(id) {
    try {
      showScene(await api("POST", "/api/scene/watch", { run_id: id }));
    } catch (e) {
      $("#scene-note").textContent = "Could not switch the scene to this run: " + e.message;
    }
  }

  async function pollScene() {
    try {
      showScene(await api("GET", "/api/scene"));
    } catch (e) {
      /* the health pill reports a server that is gone */
    }
  }

  function showScene(res) {
    const note = $("#scene-note");
    if (!res || res.scene === false) {
      note.textContent = "The 3-D scene is not available on this server (see its log).";
      return;
    }
    scenePlaces.sync(res);
    note.dataset.run = res.run_id || "";
    note.dataset.step = res.snapshot_step == null ? "" : String(res.snapshot_step);
    note.replaceChildren();
    if (!res.run_id) {
      note.textContent = res.watched
        ? `The scene waits for run ${res.watched}'s first snapshot.`
        : "Start or select a run and its robot appears here.";
      return;
    }
    const run = state.runs.get(res.run_id);
    const what = run ? ` (${run.kind} on ${run.map})` : "";
    const step = res.snapshot_step == null ? "" : `, step ${res.snapshot_step.toLocaleString()}`;
    note.append(`The scene shows run ${res.run_id}${what}${step}.`);
    if (res.watched && res.watched !== res.run_id) {
      note.append(` Switching to run ${res.watched}…`);
    } else if (state.selected && state.selected !== res.run_id) {
      note.append(" Not the selected run: the scene is shared by every tab and follows the newest started run. ");
      const b = document.createElement("button");
      b.type = "button";
      b.className = "link";
      b.id = "scene-show-selected";
      b.textContent = "Show the selected run";
      b.addEventListener("click", () => watchInScene(state.selected));
      note.append(b);
    }
  }

  function deselect() {
    state.selected = null;
    closeEvents();
    records.onSelect(null);
    scenePlaces.select(null);
    renderRuns();
    renderSelected();
  }

  function renderSelected() {
    const run = state.selected && state.runs.get(state.selected);
    $("#sel-none").hidden = !!run;
    $("#sel-body").hidden = !run;
    $("#sel-id").textContent = run ? run.id : "";
    const pill = $("#sel-status");
    pill.textContent = run ? run.status : "none";
    pill.className = "pill " + (run ? run.status : "");
    if (!run) return;
    const p = progressOf(run);
    const cov = (run.progress || {}).coverage;
    const reached = typeof cov === "number" ? ` · coverage: the walk has reached ${Math.round(100 * cov)} % of the floor (1 m squares)` : "";
    $("#sel-desc").textContent = (run.name ? `${run.name}: ` : "") + `${run.kind} on ${run.map}, seed ${run.seed}` + reached + (run.error ? ` · error: ${run.error}` : "");
    $("#sel-steps").textContent = p.preparing ? "preparing…" : fmt(p.steps) + (p.total ? " / " + fmt(p.total) : "");
    $("#sel-steps").title = p.preparing ? "Compiling the simulator and learner (first run after an install only; later runs start at once)" : "";
    $("#sel-episodes").textContent = fmt(p.episodes) + (p.episodesTotal ? " / " + fmt(p.episodesTotal) : "");
    $("#sel-units").textContent = p.units === undefined ? "–" : fmt(p.units);
    $("#sel-speed").textContent = run.speed || "–";
    $("#sel-bar").style.width = (100 * Math.min(1, p.fraction)).toFixed(1) + "%";

    const s = run.status;
    const live = !TERMINAL.has(s);
    const can = KINDS[run.kind] || { pausable: true, steppable: true, speed_control: true };
    const enable = {
      pause: can.pausable && (s === "running" || s === "queued"),
      resume: s === "paused" || s === "interrupted" || s === "crashed",
      step: can.steppable && s === "paused",
      stop: live,
    };
    for (const b of document.querySelectorAll("#control-card [data-cmd]")) b.disabled = !enable[b.dataset.cmd];
    for (const b of document.querySelectorAll("#sel-speeds button")) {
      b.disabled = !live || !can.speed_control;
      b.classList.toggle("active", b.dataset.speed === run.speed);
    }
    if (TERMINAL.has(s)) {
      closeEvents();
      // A control's "done (now running)" is stale once the run has ended.
      const msg = $("#control-msg");
      if (msg.dataset.status && msg.dataset.status !== s) {
        msg.textContent = `The run is ${s}.`;
        msg.dataset.status = s;
      }
    }
    records.describe(run);
    renderArtifacts(run);
  }

  // A finished (or stopped) run's files: figures first, each opening in a new tab.
  async function renderArtifacts(run) {
    const box = $("#sel-artifacts");
    if (!TERMINAL.has(run.status)) {
      box.hidden = true;
      state.artifactsFor = null;
      return;
    }
    const key = run.id + ":" + run.status;
    if (state.artifactsFor === key) return;
    state.artifactsFor = key;
    let files = [];
    try {
      files = listOf(await api("GET", `/api/runs/${encodeURIComponent(run.id)}/artifacts`), "artifacts");
    } catch (_) {
      state.artifactsFor = null;
      return;
    }
    if (state.selected !== run.id) return;
    const ul = $("#artifact-list");
    ul.textContent = "";
    const rank = (a) => (FIGURE.test(a.name) ? 0 : a.name === "results.json" ? 1 : 2);
    files.sort((a, b) => rank(a) - rank(b) || a.name.localeCompare(b.name));
    for (const a of files) {
      const li = document.createElement("li");
      if (FIGURE.test(a.name)) li.className = "figure";
      const link = document.createElement("a");
      link.href = `/api/runs/${encodeURIComponent(run.id)}/artifacts/${encodeURIComponent(a.name)}`;
      link.target = "_blank";
      link.rel = "noopener";
      link.textContent = a.name;
      const size = document.createElement("span");
      size.className = "size";
      size.textContent = a.size >= 1048576 ? (a.size / 1048576).toFixed(1) + " MB" : Math.max(1, Math.round(a.size / 1024)) + " kB";
      li.append(link, size);
      ul.appendChild(li);
    }
    box.hidden = files.length === 0;
  }

  async function control(cmd, speed) {
    const id = state.selected;
    if (!id) return;
    const msg = $("#control-msg");
    const before = state.runs.get(id);
    // Stopping is final: ask first when the run has done more than a minute of work.
    if (cmd === "stop" && before && runLong(before) && !window.confirm(`Stop run ${id} for good? It cannot be resumed after a stop (pause can).`)) return;
    msg.className = "control-msg";
    msg.textContent = `${cmd}${speed ? " " + speed : ""}…`;
    try {
      const path = `/api/runs/${encodeURIComponent(id)}/${cmd}`;
      const res = speed ? await api("POST", path, { speed }) : await api("POST", path);
      const run = state.runs.get(id);
      if (run && res) {
        if (res.status) run.status = res.status;
        if (res.progress) run.progress = res.progress;
        if (speed) run.speed = speed;
      }
      msg.textContent = `${cmd}${speed ? " " + speed : ""}: done` + (res && res.status ? ` (now ${res.status})` : "");
      msg.dataset.status = (res && res.status) || "";
      renderSelected();
      renderRuns();
    } catch (e) {
      msg.className = "control-msg error";
      msg.textContent = `${cmd} failed: ${e.message}`;
    }
  }

  // More than a minute of simulated time (600 primitive steps) or of wall time since creation.
  function runLong(run) {
    const p = run.progress || {};
    const created = Date.parse(run.created || "");
    return (p.steps || 0) > 600 || (Number.isFinite(created) && Date.now() - created > 60000);
  }

  // Server-sent events make the selected run's progress live between two list polls.
  function openEvents(id) {
    closeEvents();
    if (typeof EventSource === "undefined") return;
    const es = new EventSource(`/api/runs/${encodeURIComponent(id)}/events`);
    state.events = es;
    state.eventsFor = id;
    const onData = (ev) => {
      let data;
      try {
        data = JSON.parse(ev.data);
      } catch (_) {
        return;
      }
      const run = state.runs.get(id);
      if (!run || !data || typeof data !== "object") return;
      if (data.status) run.status = data.status;
      if (data.progress) run.progress = Object.assign({}, run.progress, data.progress);
      else if (data.steps !== undefined) run.progress = Object.assign({}, run.progress, data);
      if (data.speed) run.speed = data.speed;
      if (id === state.selected) renderSelected();
    };
    es.onmessage = onData;
    for (const name of ["progress", "status", "run"]) es.addEventListener(name, onData);
    es.onerror = () => {
      // A finished run's stream ends; polling the list still keeps the page current.
      const run = state.runs.get(id);
      if (!run || TERMINAL.has(run.status)) closeEvents();
    };
  }

  function closeEvents() {
    if (state.events) state.events.close();
    state.events = null;
    state.eventsFor = null;
  }

  // -- the scene: viser's client through the relay --------------------------------------------
  function loadScene() {
    const wsScheme = location.protocol === "https:" ? "wss://" : "ws://";
    const ws = wsScheme + location.host + "/viser/ws";
    const src = "/viser/?websocket=" + encodeURIComponent(ws) + "&hideViserLogo";
    $("#scene").src = src;
  }

  // -- the new-run form survives a reload (sessionStorage: this tab, this session) -----------
  const FORM_KEY = "soda-lab.new-run-form";

  function saveForm() {
    const values = { "@speed": state.formSpeedTouched ? state.formSpeed : null };
    for (const el of document.querySelectorAll("#run-form input[id], #run-form select[id]")) values[el.id] = el.value;
    try {
      sessionStorage.setItem(FORM_KEY, JSON.stringify(values));
    } catch (_) {
      // Storage off (private mode): the form just starts fresh after a reload.
    }
  }

  function restoreForm() {
    let values = null;
    try {
      values = JSON.parse(sessionStorage.getItem(FORM_KEY) || "null");
    } catch (_) {
      values = null;
    }
    if (!values || typeof values !== "object") return;
    const set = (id) => {
      const el = document.getElementById(id);
      if (!el || typeof values[id] !== "string") return;
      if (el.tagName === "SELECT" && ![...el.options].some((o) => o.value === values[id])) return;
      el.value = values[id];
    };
    set("f-kind");
    applyKindDefaults();
    if (!new URLSearchParams(location.search).get("map")) set("f-map"); // a ?map= link wins
    showMapHint();
    fillStartsAndGngs();
    for (const id of Object.keys(values)) if (id !== "f-kind" && id !== "f-map" && id[0] !== "@") set(id);
    if (values["@speed"]) {
      state.formSpeedTouched = true;
      setFormSpeed(values["@speed"]);
    }
    showKindFields();
    showOptionHint();
    showWhichHint();
    showConditionHint();
  }

  // -- wiring ----------------------------------------------------------------------------------
  function init() {
    $("#f-kind").addEventListener("change", () => {
      applyKindDefaults();
      fillStartsAndGngs();
    });
    $("#f-map").addEventListener("change", () => {
      showMapHint();
      fillStartsAndGngs();
    });
    $("#f-option").addEventListener("change", showOptionHint);
    $("#f-condition").addEventListener("change", showConditionHint);
    $("#f-which").addEventListener("change", showWhichHint);
    $("#f-gng-run").addEventListener("change", showKindFields);
    $("#run-form").addEventListener("submit", submitRun);
    $("#run-form").addEventListener("input", saveForm);
    $("#run-form").addEventListener("change", saveForm);
    for (const b of document.querySelectorAll("#f-speed button")) {
      b.addEventListener("click", () => {
        state.formSpeedTouched = true;
        setFormSpeed(b.dataset.speed);
        saveForm();
      });
    }
    for (const b of document.querySelectorAll("#control-card [data-cmd]")) {
      b.addEventListener("click", () => control(b.dataset.cmd));
    }
    for (const b of document.querySelectorAll("#sel-speeds button")) {
      b.addEventListener("click", () => control("speed", b.dataset.speed));
    }
    records.wire();
    applyKindDefaults();
    loadScene();
    pollHealth();
    const kindsAndMaps = Promise.all([loadKinds(), loadMaps()]);
    const listed = refreshRuns();
    Promise.all([kindsAndMaps, listed]).then(restoreForm); // what the form held before a reload
    listed.then(() => {
      // A link to one run (/?run=ID) selects it, running or not; else the newest live run.
      const linked = records.linkedRun();
      if (linked && state.runs.has(linked)) return selectRun(linked);
      if (linked) $("#sel-none").textContent = `No run ${linked} in this lab (deleted?): select or start another.`;
      const live = state.order.find((id) => !TERMINAL.has(state.runs.get(id).status));
      if (live && !state.selected) selectRun(live);
    });
    setInterval(refreshRuns, 1000);
    scenePlaces.init();
    setInterval(pollScene, 1000);
    setInterval(pollHealth, 5000);
  }

  // Tests and curious users can reach the page's state from the console.
  window.sodaLab = { state, api, selectRun, refreshRuns, renderRuns, deselect };
  if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", init);
  else init();
})();
