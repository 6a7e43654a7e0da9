// Firebase Realtime Database REST protocol, browser side: URLs, one-shot reads, and the
// Server-Sent-Events stream (`EventSource`: events put / patch / keep-alive / cancel / auth_revoked).
// The same code talks to a real Firebase project and to `clmr rtdb`.

/** `{db}/{path}.json?ns=…&auth=…&…`; query values are passed as given (JSON-quote them yourself). */
export function restUrl(settings, path, params = {}) {
  const clean = String(path).replace(/^\/+|\/+$/g, "");
  const url = new URL(`${settings.db}/${clean}.json`);
  if (settings.ns) url.searchParams.set("ns", settings.ns);
  if (settings.auth) url.searchParams.set("auth", settings.auth);
  for (const [k, v] of Object.entries(params)) url.searchParams.set(k, String(v));
  return url.toString();
}

/** A valid database key: non-empty, none of . # $ [ ] / (Firebase's rule). */
export function isKey(text) {
  return typeof text === "string" && /^[^.#$[\]/\x00-\x1f\x7f]+$/.test(text);
}

/** Splits an event path ("/", "/a/b") into keys. */
export function splitPath(path) {
  return String(path || "/").split("/").filter(Boolean);
}

/**
 * Applies one stream event to a local copy of the subtree, returning the new copy (the input is not mutated).
 * put: replace the value at path (null deletes); patch: set each child of data under path.
 */
export function applyEvent(tree, kind, path, data) {
  const keys = splitPath(path);
  if (kind === "put") return setAt(tree, keys, data);
  if (kind === "patch") {
    let out = tree;
    for (const [k, v] of Object.entries(data || {})) out = setAt(out, [...keys, ...splitPath(k)], v);
    return out;
  }
  return tree;
}

function setAt(tree, keys, value) {
  if (keys.length === 0) return value === undefined ? null : value;
  const base = tree && typeof tree === "object" && !Array.isArray(tree) ? { ...tree } : {};
  const [head, ...rest] = keys;
  const child = setAt(base[head], rest, value);
  if (child === null) delete base[head];
  else base[head] = child;
  return Object.keys(base).length ? base : null;
}

/** An HTTP error with the server's message (Firebase replies `{"error": "..."}`). */
export class RestError extends Error {
  constructor(status, message) {
    super(status ? `HTTP ${status}: ${message}` : message);
    this.status = status;
  }
}

/** GET a path; resolves to the parsed JSON value (null for an empty location). */
export async function getJson(settings, path, params = {}, { signal } = {}) {
  let resp;
  try {
    resp = await fetch(restUrl(settings, path, params), { signal, cache: "no-store" });
  } catch (err) {
    if (err && err.name === "AbortError") throw err;
    throw new RestError(0, "database unreachable");
  }
  const text = await resp.text();
  if (!resp.ok) {
    let message = text.slice(0, 200);
    try {
      message = JSON.parse(text).error || message;
    } catch {
      /* not JSON: keep the text */
    }
    throw new RestError(resp.status, message);
  }
  return text ? JSON.parse(text) : null;
}

/**
 * A live subscription to one path. Keeps a local copy of the subtree and reports:
 *   onValue(tree, {initial})    after each put/patch
 *   onState(state, detail)      "connecting" | "open" | "error" | "closed"
 * EventSource reconnects by itself after network errors; when the browser gives up (HTTP error,
 * wrong content type) or the server cancels the stream, this class probes the URL with a GET to
 * report the reason and retries after `retryMs`.
 */
export class Subscription {
  constructor(settings, path, { onValue, onState, retryMs = 3000 } = {}) {
    this.settings = settings;
    this.path = path;
    this.onValue = onValue || (() => {});
    this.onState = onState || (() => {});
    this.retryMs = retryMs;
    this.tree = null;
    this.source = null;
    this.timer = null;
    this.stopped = false;
    this.gotInitial = false;
  }

  start() {
    this.stopped = false;
    this._open();
    return this;
  }

  stop() {
    this.stopped = true;
    clearTimeout(this.timer);
    if (this.source) this.source.close();
    this.source = null;
    this.onState("closed", "");
  }

  /** Reopens the stream (with the settings' current token: after a sign-in or a token refresh). */
  reopen() {
    if (this.stopped) return;
    clearTimeout(this.timer);
    if (this.source) this.source.close();
    this.source = null;
    this._open();
  }

  _open() {
    if (this.stopped) return;
    this.gotInitial = false;
    this.onState("connecting", "");
    const source = new EventSource(restUrl(this.settings, this.path));
    this.source = source;
    let opened = false;
    source.onopen = () => {
      opened = true;
      this.gotInitial = false; // after a reconnection the server sends the whole value again
      this.onState("open", "");
    };
    const handle = (kind) => (ev) => {
      let msg;
      try {
        msg = JSON.parse(ev.data);
      } catch {
        this.onState("error", `unreadable ${kind} event`);
        return;
      }
      if (!msg || typeof msg !== "object" || typeof msg.path !== "string") return;
      this.tree = applyEvent(this.gotInitial ? this.tree : null, kind, msg.path, msg.data);
      const initial = !this.gotInitial;
      this.gotInitial = true;
      this.onValue(this.tree, { initial });
    };
    source.addEventListener("put", handle("put"));
    source.addEventListener("patch", handle("patch"));
    source.addEventListener("cancel", () => this._fail("the server cancelled the stream (permission?)"));
    source.addEventListener("auth_revoked", () => this._fail("the auth token was revoked or expired"));
    source.onerror = () => {
      if (source.readyState === EventSource.CLOSED) this._fail("");
      else this.onState("error", opened ? "connection lost, reconnecting" : "database unreachable, retrying");
    };
  }

  async _fail(reason) {
    if (this.source) this.source.close();
    this.source = null;
    if (this.stopped) return;
    let detail = reason;
    if (!detail) {
      try {
        await getJson(this.settings, this.path, { shallow: "true" });
        detail = "stream refused";
      } catch (err) {
        detail = err instanceof RestError ? err.message : String(err);
      }
    }
    if (this.stopped) return;
    this.onState("error", detail);
    clearTimeout(this.timer);
    this.timer = setTimeout(() => this._open(), this.retryMs);
  }
}
