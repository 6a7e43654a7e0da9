// Connection settings: database URL, namespace, robot id, sign-in API key, display options.
// Sources, later ones winning: defaults < localStorage (only if the user ticked "remember") < address.
// Nothing here is ever written into the repo. A token is never stored: the page signs in (session.js),
// and `auth` is only a token handed over in the address (the local database's reader token).
import { DEFAULT_ROBOT_ID } from "./protocol_flags.js";
import { parsePack } from "./owner.js";
import { isKey } from "./rtdb.js";

export const DEFAULTS = Object.freeze({
  db: "http://127.0.0.1:9000", // `clmr rtdb` on loopback; a real project: https://<name>.firebaseio.com
  ns: "", // namespace query parameter (`?ns=`), needed by a local server that hosts several databases
  robot: DEFAULT_ROBOT_ID, // the database layout's default (protocol/database.py)
  auth: "", // an ID token given in the address (tools, tests), sent as `?auth=`; never asked for, never stored
  apiKey: "", // the Firebase project's Web API key (public; any non-empty key for `clmr rtdb`)
  authUrl: "", // sign-in endpoints' origin; empty: Google's for a Firebase database, else the database's
  stale: 3, // seconds without a new sample before the data is called stale
  window: 60, // seconds of samples kept in the live charts
  pack: "3s", // the battery: "Ns" LiPo cells (3.5–4.2 V each) or "EMPTY-FULL" volts, for the charge shown
});

const STORAGE_KEY = "clmr-monitor-settings";
const NUMERIC = { stale: [0.5, 600], window: [5, 3600] };

/**
 * Parses settings from the page address: the fragment (`#db=…&auth=…`, never sent to any server, so
 * the token stays out of web-server logs) and the query (`?db=…`), the fragment winning.
 * Keys: db, ns, robot, auth, apiKey, authUrl, stale, window, pack.
 */
export function fromAddress(search, hash = "") {
  const out = {};
  for (const part of [search, String(hash).replace(/^#/, "")]) {
    const q = new URLSearchParams(part);
    for (const key of Object.keys(DEFAULTS)) {
      if (q.has(key)) out[key] = q.get(key);
    }
  }
  return out;
}

/** The page address without its auth token (query and fragment). */
export function withoutToken(href) {
  const url = new URL(href);
  url.searchParams.delete("auth");
  const frag = new URLSearchParams(url.hash.replace(/^#/, ""));
  frag.delete("auth");
  url.hash = frag.toString();
  return url.toString();
}

/** Reads remembered settings; an unreadable entry is ignored, not fatal. */
export function fromStorage(storage) {
  try {
    const raw = storage && storage.getItem(STORAGE_KEY);
    const value = raw ? JSON.parse(raw) : {};
    if (!value || typeof value !== "object") return {};
    delete value.auth; // an older page stored it: never used again
    return value;
  } catch {
    return {};
  }
}

/** Stores settings, never a token; false when the browser refuses (storage disabled or full). */
export function remember(storage, settings) {
  try {
    const kept = { ...settings };
    delete kept.auth;
    storage.setItem(STORAGE_KEY, JSON.stringify(kept));
    return true;
  } catch {
    return false;
  }
}

export function forget(storage) {
  try {
    storage.removeItem(STORAGE_KEY);
  } catch {
    /* storage disabled: nothing was stored */
  }
}

export function isRemembered(storage) {
  try {
    return Boolean(storage && storage.getItem(STORAGE_KEY));
  } catch {
    return false;
  }
}

/**
 * Merges sources over the defaults and validates them.
 * Returns {settings, errors}: settings always complete (defaults where a value was bad).
 */
export function resolve(...sources) {
  const merged = { ...DEFAULTS };
  const errors = [];
  for (const src of sources) {
    for (const [key, value] of Object.entries(src || {})) {
      if (key in DEFAULTS && value !== undefined && value !== null) merged[key] = value;
    }
  }
  const settings = { ...DEFAULTS };
  const db = String(merged.db).trim().replace(/\/+$/, "");
  try {
    const url = new URL(db);
    if (url.protocol !== "http:" && url.protocol !== "https:") throw new Error("scheme");
    settings.db = db;
  } catch {
    errors.push(`database URL ${JSON.stringify(merged.db)} is not an http(s) URL`);
  }
  settings.ns = String(merged.ns).trim();
  const robot = String(merged.robot).trim();
  if (isKey(robot)) settings.robot = robot;
  else errors.push(`robot id ${JSON.stringify(merged.robot)} is not a valid database key`);
  settings.auth = String(merged.auth);
  settings.apiKey = String(merged.apiKey).trim();
  const authUrl = String(merged.authUrl).trim().replace(/\/+$/, "");
  if (!authUrl || /^https?:\/\/[^/]+$/.test(authUrl)) settings.authUrl = authUrl;
  else errors.push(`sign-in URL ${JSON.stringify(merged.authUrl)} is not an http(s) origin`);
  const pack = String(merged.pack).trim().toLowerCase();
  if (parsePack(pack)) settings.pack = pack;
  else errors.push(`pack ${JSON.stringify(merged.pack)} is neither "Ns" (LiPo cells) nor "EMPTY-FULL" volts`);
  for (const [key, [lo, hi]] of Object.entries(NUMERIC)) {
    const n = Number(merged[key]);
    if (Number.isFinite(n) && n >= lo && n <= hi) settings[key] = n;
    else errors.push(`${key} must be a number in [${lo}, ${hi}], got ${JSON.stringify(merged[key])}`);
  }
  return { settings, errors };
}
