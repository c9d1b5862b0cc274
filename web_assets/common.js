// Plumbing shared by the lab's pages (index, editor, demo): the access token and JSON
// requests to the REST API. Plain JavaScript, no build step; loaded before each page's script
// and read from window.SodaLab.
"use strict";

(() => {
  // When the server is exposed beyond 127.0.0.1 it requires a token, given once as ?token=
  // on the page's address (what `soda serve` prints). The server answers that first load
  // with the soda_token cookie (HttpOnly, SameSite=Strict), which every later request
  // carries (fetch, EventSource, links, the scene's frame and websocket), so no URL carries
  // the token again: it is removed from the address bar at once (not in the history, a
  // bookmark or a shared screen) and kept in this tab's sessionStorage for the
  // Authorization header of the JSON requests.
  const KEY = "soda_token";
  const params = new URLSearchParams(location.search);
  let TOKEN = params.get("token");
  try {
    if (TOKEN) sessionStorage.setItem(KEY, TOKEN);
    else TOKEN = sessionStorage.getItem(KEY);
  } catch (_) {
    // storage refused (private mode): the cookie still carries the token
  }
  if (params.has("token")) {
    params.delete("token");
    const query = params.toString();
    history.replaceState(history.state, "", location.pathname + (query ? "?" + query : "") + location.hash);
  }

  class ApiError extends Error {
    constructor(status, data, message) {
      super(message);
      this.status = status;
      this.data = data;
    }
  }

  // FastAPI answers {"detail": "text"} or, for validation, {"detail": [{"loc", "msg"}],
  // "message": "one line naming every field"} (server/app.py).
  function messageOf(data) {
    if (!data) return "";
    if (typeof data === "string") return data.slice(0, 300);
    if (typeof data.message === "string" && data.message) return data.message;
    const d = data.detail !== undefined ? data.detail : data.error;
    if (typeof d === "string") return d;
    if (Array.isArray(d)) return d.map((e) => (e.loc ? e.loc.filter((p) => p !== "body").join(".") + ": " : "") + e.msg).join("; ");
    return JSON.stringify(d || data).slice(0, 300);
  }

  // JSON in (or a FormData upload), JSON out; a 4xx/5xx throws an ApiError with the message.
  async function api(method, path, body) {
    const opts = { method, headers: { Accept: "application/json" } };
    if (TOKEN) opts.headers.Authorization = "Bearer " + TOKEN;
    if (body instanceof FormData) opts.body = body;
    else if (body !== undefined) {
      opts.headers["Content-Type"] = "application/json";
      opts.body = JSON.stringify(body);
    }
    const res = await fetch(path, opts);
    const text = await res.text();
    let data = null;
    try {
      data = text ? JSON.parse(text) : null;
    } catch (_) {
      data = text;
    }
    if (!res.ok) throw new ApiError(res.status, data, messageOf(data) || res.status + " " + res.statusText);
    return data;
  }

  window.SodaLab = { TOKEN, ApiError, messageOf, api };
})();
