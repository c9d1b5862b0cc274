// Plumbing shared by the lab's pages (index, editor, demo): the access token and JSON
// requests to the REST API. An ES module, no build step: `import { api } from "./api.js"`.

// When the server is exposed beyond 127.0.0.1 it requires a token, given as ?token= on the
// page URL; every request (fetch, EventSource, the scene's websocket) carries it on.
const TOKEN = new URLSearchParams(location.search).get("token");

const withToken = (path) =>
  TOKEN ? path + (path.includes("?") ? "&" : "?") + "token=" + encodeURIComponent(TOKEN) : path;

class ApiError extends Error {
  constructor(status, data, message) {
    super(message);
    this.status = status;
    this.data = data;
  }
}

// Every error answer is {"detail", "message", "field"?} (server/errors.py): "message" is
// one human line (for a 422 it names every bad field).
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
  const res = await fetch(withToken(path), opts);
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

export { TOKEN, withToken, ApiError, messageOf, api };
