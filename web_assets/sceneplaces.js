// The live scene's A2 overlay (Sec. 7.2.2): a button that asks POST /api/scene/places to
// draw the selected run's places, path segments and gateways over the scene's map (the same
// abstraction as the teaching demo's card 5), or to remove them. The scene is shared by every
// tab, so the button follows what GET /api/scene says the scene holds (places_run).
import { api } from "./api.js";

const $ = (sel) => document.querySelector(sel);
const state = { selected: null, placesRun: null, busy: false };

function render() {
  const b = $("#scene-places");
  const on = !!state.selected && state.placesRun === state.selected;
  b.disabled = !state.selected || state.busy;
  b.textContent = on ? "Hide places, paths and gateways" : "Overlay places, paths and gateways";
  b.setAttribute("aria-pressed", on ? "true" : "false");
}

function say(text) {
  $("#scene-places-msg").textContent = text;
}

async function toggle() {
  const id = state.selected;
  if (!id) return;
  const show = state.placesRun !== id;
  state.busy = true;
  render();
  say(show ? "Building places, paths and gateways from the run's A1 actions…" : "");
  try {
    const res = await api("POST", "/api/scene/places", { run_id: id, show });
    state.placesRun = res.places_run;
    if (show) {
      say(
        `Run ${id}: ${res.places} place${res.places === 1 ? "" : "s"} (dots, one colour each), ` +
          `${res.paths} path segment${res.paths === 1 ? "" : "s"} (cyan), ` +
          `${res.gateways} gateway${res.gateways === 1 ? "" : "s"} (yellow squares). ${res.definition}`,
      );
    }
  } catch (e) {
    say(e.message);
  } finally {
    state.busy = false;
    render();
  }
}

export const scenePlaces = {
  init() {
    $("#scene-places").addEventListener("click", toggle);
    render();
  },
  // The selected run changed (lab.js's selectRun / deselect).
  select(id) {
    if (id !== state.selected) say("");
    state.selected = id;
    render();
  },
  // What GET /api/scene (or a watch) answered.
  sync(res) {
    state.placesRun = (res && res.places_run) || null;
    render();
  },
};
