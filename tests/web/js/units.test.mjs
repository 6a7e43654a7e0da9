// Unit tests of the page's pure modules (node --test). Run through tests/web/test_page_units.py.
import assert from "node:assert/strict";
import { mock, test } from "node:test";

import { equalBounds } from "../../../web/js/charts.js";
import { endpoints, explain, refreshMargin, Session } from "../../../web/js/session.js";
import {
  bitNames, faultNames, hex, modeName, reasonName, RUN_MODE, statusNames,
} from "../../../web/js/flags.js";
import { changeTime, dataState, headline, robotAlarm, STATE_TEXT, wantsSignIn } from "../../../web/js/linkstate.js";
import {
  batteryPercent, batteryTrend, clock, DUTY_WORDS, dutyShown, dutyText, EventLog, parsePack, stoppedText, tickLabel, toDeg, transitions,
  trendText, wrapDeg,
} from "../../../web/js/owner.js";
import { RUN_MODES, STOP_REASONS } from "../../../web/js/protocol_flags.js";
import { LiveFeed } from "../../../web/js/live.js";
import { applyEvent, isKey, restUrl, splitPath, Subscription } from "../../../web/js/rtdb.js";
import { cleanSample, rms, SampleBuffer, sampleKey } from "../../../web/js/samples.js";
import {
  DEFAULTS, forget, fromAddress, fromStorage, isRemembered, remember, resolve, withoutToken,
} from "../../../web/js/settings.js";

const good = (i, t = i * 0.02) => ({ i, t, x: 1, y: 2, x_r: 1, y_r: 1.5, battery_v: 12.1, armed: true });

test("settings: query over storage over defaults, validated", () => {
  const address = fromAddress("?db=https://x.firebaseio.com/&stale=2&robot=r1", "#robot=r3&stale=4");
  const { settings, errors } = resolve({ robot: "r2", stale: 9 }, address);
  assert.deepEqual(errors, []);
  assert.equal(settings.db, "https://x.firebaseio.com"); // trailing slash dropped
  assert.equal(settings.robot, "r3"); // fragment over query over storage
  assert.equal(settings.stale, 4);
  assert.equal(settings.window, DEFAULTS.window);
});

test("settings: the token is removed from query and fragment, the rest kept", () => {
  const href = withoutToken("http://h:8000/index.html?auth=a&db=x#robot=r&auth=b");
  assert.ok(!href.includes("auth"), href);
  assert.ok(href.includes("db=x") && href.includes("#robot=r"), href);
});

test("settings: bad values are named and replaced by defaults", () => {
  const { settings, errors } = resolve({ db: "ftp://x", robot: "a/b", stale: "NaN", window: 1 });
  assert.equal(errors.length, 4, errors.join("; "));
  assert.equal(settings.db, DEFAULTS.db);
  assert.equal(settings.robot, DEFAULTS.robot);
  assert.equal(settings.stale, DEFAULTS.stale);
  assert.equal(settings.window, DEFAULTS.window);
});

test("settings: unreadable storage is ignored", () => {
  assert.deepEqual(fromStorage({ getItem: () => "{not json" }), {});
  assert.deepEqual(fromStorage({ getItem: () => "3" }), {});
  assert.deepEqual(fromStorage(null), {});
});

test("restUrl: .json path, ns and auth only when set, encoded query", () => {
  const base = { db: "http://127.0.0.1:9000", ns: "", auth: "" };
  assert.equal(restUrl(base, "/robots/clmr-01/status/"), "http://127.0.0.1:9000/robots/clmr-01/status.json");
  const url = new URL(restUrl({ ...base, ns: "clmr", auth: "t&k" }, "robots", { orderBy: '"$key"', limitToLast: 5 }));
  assert.equal(url.pathname, "/robots.json");
  assert.equal(url.searchParams.get("ns"), "clmr");
  assert.equal(url.searchParams.get("auth"), "t&k");
  assert.equal(url.searchParams.get("orderBy"), '"$key"');
  assert.equal(url.searchParams.get("limitToLast"), "5");
});

test("isKey: Firebase's key rule", () => {
  for (const good of ["clmr-01", "20261213T061500Z", "0000000042", "é"]) assert.ok(isKey(good), good);
  for (const bad of ["", "a/b", "a.b", "a#", "$x", "[0]", "a\u0001", 5, null]) assert.ok(!isKey(bad), String(bad));
});

test("applyEvent: put replaces, patch merges, null deletes, input untouched", () => {
  assert.deepEqual(splitPath("/a//b/"), ["a", "b"]);
  const t0 = applyEvent(null, "put", "/", { a: 1, b: { c: 2 } });
  const t1 = applyEvent(t0, "patch", "/b", { d: 3 });
  assert.deepEqual(t1, { a: 1, b: { c: 2, d: 3 } });
  assert.deepEqual(t0, { a: 1, b: { c: 2 } });
  const t2 = applyEvent(t1, "put", "/b/c", null);
  assert.deepEqual(t2, { a: 1, b: { d: 3 } });
  assert.equal(applyEvent(t2, "put", "/", null), null);
  assert.deepEqual(applyEvent({ a: 1 }, "put", "/a", null), null); // no empty containers
  assert.deepEqual(applyEvent({ a: 1 }, "keep-alive", "/", {}), { a: 1 });
});

test("cleanSample: mode and reason are numeric fields", () => {
  const { sample, bad } = cleanSample({ ...good(1), mode: RUN_MODE.TRIPPED, reason: reason("SPEED_LIMIT") });
  assert.deepEqual(bad, []);
  assert.equal(sample.mode, RUN_MODE.TRIPPED);
  assert.equal(sample.reason, reason("SPEED_LIMIT"));
  assert.deepEqual(cleanSample({ ...good(1), mode: "tripped" }).bad, ["mode"]);
});

test("cleanSample: keeps finite numbers and booleans, names the rest", () => {
  const { sample, bad } = cleanSample({ ...good(3), v: "fast", omega: null, estop: "no", extra: 1 });
  assert.equal(sample.i, 3);
  assert.equal(sample.v, undefined);
  assert.deepEqual(bad.sort(), ["estop", "omega", "v"]);
  assert.equal(sample.e_pos, 0.5);
  for (const raw of [null, [], "x", { t: 1 }, { i: -1, t: 0 }, { i: 1.5, t: 0 }, { i: 2 }, { i: 2, t: Infinity }]) {
    assert.equal(cleanSample(raw).sample, null, JSON.stringify(raw));
  }
});

test("SampleBuffer: ordered by index, no duplicates, window and count bounds", () => {
  const b = new SampleBuffer({ windowS: 1.0, maxCount: 40 });
  assert.equal(b.addRaw([good(5), good(3), good(4), good(4), { bad: 1 }]), 3);
  assert.deepEqual(b.items.map((s) => s.i), [3, 4, 5]);
  assert.equal(b.rejected, 1);
  b.addRaw(Array.from({ length: 100 }, (_, k) => good(k + 10)));
  assert.ok(b.length <= 40);
  assert.ok(b.last.t - b.items[0].t <= 1.0);
  assert.equal(b.last.i, 109);
  const unbounded = new SampleBuffer();
  unbounded.addRaw(Array.from({ length: 5000 }, (_, k) => good(k)));
  assert.equal(unbounded.length, 5000);
  assert.deepEqual(unbounded.series("battery_v")[0], { x: 0, y: 12.1 });
  assert.deepEqual(unbounded.series("v")[0], { x: 0, y: null }); // missing value: a gap
  assert.deepEqual(unbounded.series("battery_v", 100)[0], { x: 0, y: 1210 }); // scaled (the duties in %)
  assert.deepEqual(unbounded.series("v", 100)[0], { x: 0, y: null });
  assert.equal(rms(unbounded.items, "e_pos"), 0.5);
  assert.ok(Number.isNaN(rms([], "e_pos")));
});

test("sampleKey pads to 10 digits so that $key order is index order", () => {
  assert.equal(sampleKey(42), "0000000042");
  const keys = [9, 10, 100, 2].map(sampleKey).sort();
  assert.deepEqual(keys.map(Number), [2, 9, 10, 100]);
});

test("dataState: disconnected, connecting, no data, stale, live", () => {
  const base = { connection: "open", hasData: true, lastChangeMs: 1000, nowMs: 2000, staleMs: 3000 };
  assert.equal(dataState(base), "live");
  assert.equal(dataState({ ...base, nowMs: 4001 }), "stale");
  assert.equal(dataState({ ...base, lastChangeMs: null }), "stale");
  assert.equal(dataState({ ...base, hasData: false }), "no-data");
  assert.equal(dataState({ ...base, connection: "connecting" }), "connecting");
  assert.equal(dataState({ ...base, connection: "error" }), "disconnected");
  assert.equal(dataState({ ...base, connection: "closed" }), "disconnected");
});

test("changeTime: the first snapshot counts from updated_ms, later changes from arrival", () => {
  assert.equal(changeTime({ initial: false, updatedMs: 5, nowMs: 100 }), 100);
  assert.equal(changeTime({ initial: true, updatedMs: 5, nowMs: 100 }), 5);
  assert.equal(changeTime({ initial: true, updatedMs: 500, nowMs: 100 }), 100); // robot clock ahead
  assert.equal(changeTime({ initial: true, updatedMs: undefined, nowMs: 100 }), null);
});

const reason = (name) => Number(Object.keys(STOP_REASONS).find((v) => STOP_REASONS[v] === name));

test("mode and reason: lower-case names from the protocol table, unknown codes by number", () => {
  assert.equal(modeName(RUN_MODE.TRIPPED), "tripped");
  assert.equal(modeName(RUN_MODE.ESTOP), "estop");
  assert.equal(reasonName(reason("SPEED_LIMIT")), "speed_limit");
  for (const [v, name] of Object.entries(RUN_MODES)) assert.equal(modeName(Number(v)), name.toLowerCase());
  const unknown = Math.max(...Object.keys(STOP_REASONS).map(Number)) + 1;
  assert.equal(reasonName(unknown), `reason ${unknown}`);
  assert.equal(modeName(undefined), null);
  assert.equal(modeName(2.5), null);
});

test("headline: live data from a tripped or e-stopped robot says so, with the reason", () => {
  const tripped = { i: 1, t: 0, mode: RUN_MODE.TRIPPED, reason: reason("SPEED_LIMIT"), estop: false };
  assert.deepEqual(headline("live", tripped), { alarm: "tripped", text: "tripped: speed_limit" });
  assert.deepEqual(headline("live", { ...tripped, reason: reason("NONE") }), { alarm: "tripped", text: "tripped" });
  const estop = { i: 1, t: 0, mode: RUN_MODE.ESTOP, reason: reason("ESTOP"), estop: true };
  assert.deepEqual(headline("live", estop), { alarm: "estop", text: "e-stop" });
  // the MCU's latched e-stop bit alone (a runtime that does not report its mode yet)
  assert.equal(robotAlarm({ i: 1, t: 0, estop: true }), "estop");
  assert.equal(robotAlarm({ ...estop, mode: RUN_MODE.TRIPPED }), "estop"); // the e-stop outranks a trip
  const armed = { i: 1, t: 0, mode: RUN_MODE.ARMED, reason: reason("NONE"), estop: false };
  assert.deepEqual(headline("live", armed), { alarm: "", text: STATE_TEXT.live });
  assert.deepEqual(headline("live", null), { alarm: "", text: STATE_TEXT.live });
  // old data is called stale whatever it said (the Drive card keeps the last mode)
  assert.deepEqual(headline("stale", tripped), { alarm: "", text: STATE_TEXT.stale });
  assert.deepEqual(headline("disconnected", estop), { alarm: "", text: STATE_TEXT.disconnected });
});

test("flags: names from the protocol table, unknown bits by number", () => {
  assert.deepEqual(statusNames(0b11), ["ARMED", "ESTOP"]);
  assert.deepEqual(faultNames(1), ["WATCHDOG"]);
  assert.deepEqual(bitNames(2 ** 31, {}), ["bit 31"]);
  assert.deepEqual(bitNames(-1, {}), []);
  assert.deepEqual(bitNames(1.5, {}), []);
  assert.equal(hex(0x171), "0x0171");
  assert.equal(hex(undefined), "–");
});

test("equalBounds: same metres per pixel on both axes, all points inside", () => {
  const pts = [{ x: 0, y: 0 }, { x: 4, y: 1 }];
  const b = equalBounds(pts, 400, 200);
  const perX = (b.x[1] - b.x[0]) / 400;
  const perY = (b.y[1] - b.y[0]) / 200;
  assert.ok(Math.abs(perX - perY) < 1e-12);
  for (const p of pts) assert.ok(p.x > b.x[0] && p.x < b.x[1] && p.y > b.y[0] && p.y < b.y[1]);
  assert.equal(equalBounds([], 400, 200), null);
  assert.equal(equalBounds(pts, 0, 200), null);
});

test("settings storage: a refusing browser is not fatal", () => {
  const refusing = { getItem() { throw new Error("denied"); }, setItem() { throw new Error("full"); },
    removeItem() { throw new Error("denied"); } };
  assert.equal(remember(refusing, DEFAULTS), false);
  assert.equal(isRemembered(refusing), false);
  forget(refusing);
  const store = new Map();
  const ok = { getItem: (k) => store.get(k) ?? null, setItem: (k, v) => store.set(k, v), removeItem: (k) => store.delete(k) };
  assert.equal(remember(ok, { ...DEFAULTS, robot: "r9" }), true);
  assert.equal(isRemembered(ok), true);
  assert.equal(fromStorage(ok).robot, "r9");
  forget(ok);
  assert.equal(isRemembered(ok), false);
});

/** A stand-in for the browser's EventSource: the test plays the server's side. */
class FakeEventSource {
  static CONNECTING = 0;
  static OPEN = 1;
  static CLOSED = 2;
  static last = null;
  static all = [];
  constructor(url) {
    this.url = url;
    this.readyState = FakeEventSource.CONNECTING;
    this.listeners = {};
    FakeEventSource.last = this;
    FakeEventSource.all.push(this);
  }
  addEventListener(name, fn) {
    this.listeners[name] = fn;
  }
  close() {
    this.readyState = FakeEventSource.CLOSED;
  }
  open() {
    this.readyState = FakeEventSource.OPEN;
    this.onopen();
  }
  send(name, path, data) {
    if (this.listeners[name]) this.listeners[name]({ data: JSON.stringify({ path, data }) }); // else dropped, as by a browser
  }
  drop() {
    this.readyState = FakeEventSource.CONNECTING; // the browser will reconnect by itself
    this.onerror();
  }
}

test("Subscription: events build the tree; the first value after any (re)connection is initial", () => {
  globalThis.EventSource = FakeEventSource;
  const values = [];
  const states = [];
  const sub = new Subscription({ db: "http://h:1", ns: "", auth: "t" }, "robots/r/status", {
    onValue: (tree, { initial }) => values.push([tree, initial]),
    onState: (s) => states.push(s),
  }).start();
  const es = FakeEventSource.last;
  assert.equal(es.url, "http://h:1/robots/r/status.json?auth=t");
  es.open();
  es.send("put", "/", { i: 1, t: 0 });
  es.send("patch", "/", { i: 2 });
  es.send("keep-alive", "/", null);
  es.drop();
  es.open(); // the same EventSource, reconnected: the server sends the whole value again
  es.send("put", "/", { i: 5, t: 1 });
  assert.deepEqual(values, [[{ i: 1, t: 0 }, true], [{ i: 2, t: 0 }, false], [{ i: 5, t: 1 }, true]]);
  assert.deepEqual(states, ["connecting", "open", "error", "open"]);
  es.listeners.put({ data: "{not json" }); // an unreadable event is reported, not thrown
  assert.equal(states.at(-1), "error");
  sub.stop();
  assert.equal(es.readyState, FakeEventSource.CLOSED);
  assert.equal(states.at(-1), "closed");
  delete globalThis.EventSource;
});

/** Runs of samples ({run: {key: sample}}) answering the page's `orderBy="$key"` queries, as a fake fetch. */
function fakeSamplesDb(runs, requests) {
  return async (href) => {
    const url = new URL(href);
    requests.push(url);
    const q = (k) => url.searchParams.get(k);
    assert.equal(q("orderBy"), '"$key"');
    const samples = runs[url.pathname.match(/\/runs\/([^/]+)\/samples\.json$/)[1]] || {};
    let keys = Object.keys(samples).sort();
    if (q("startAt")) keys = keys.filter((k) => k >= JSON.parse(q("startAt")));
    if (q("limitToFirst")) keys = keys.slice(0, Number(q("limitToFirst")));
    if (q("limitToLast")) keys = keys.slice(-Number(q("limitToLast")));
    const body = keys.length ? Object.fromEntries(keys.map((k) => [k, samples[k]])) : null;
    return { ok: true, status: 200, text: async () => JSON.stringify(body) };
  };
}

const flush = async () => {
  for (let k = 0; k < 20; k++) await new Promise((r) => setImmediate(r));
};

test("LiveFeed: backfill, catch-up of skipped samples, retry when they land late, new run", async () => {
  mock.timers.enable({ apis: ["setTimeout"] });
  FakeEventSource.all = [];
  globalThis.EventSource = FakeEventSource;
  const runs = { R: {}, S: {} };
  const requests = [];
  globalThis.fetch = fakeSamplesDb(runs, requests);
  const put = (i, run = "R") => (runs[run][sampleKey(i)] = good(i));
  try {
    for (let i = 0; i <= 4; i++) put(i);
    const feed = new LiveFeed({ db: "http://h:1", ns: "", auth: "", robot: "r", window: 60 }, () => {}).start();
    const [status] = FakeEventSource.all;
    assert.ok(status.url.includes("/robots/r/status.json"));
    status.open();
    status.send("put", "/", { ...good(4), run: "R", updated_ms: Date.now() });
    await flush();
    assert.equal(requests.at(-1).searchParams.get("limitToLast"), "3000"); // backfill on a new run
    assert.deepEqual(feed.buffer.items.map((x) => x.i), [0, 1, 2, 3, 4]);

    const before = requests.length;
    status.send("patch", "/", { ...good(5), updated_ms: Date.now() }); // the next sample: no query needed
    await flush();
    assert.equal(requests.length, before);

    status.send("patch", "/", { ...good(9), updated_ms: Date.now() }); // 6..8 skipped, not stored yet
    await flush();
    assert.equal(requests.at(-1).searchParams.get("startAt"), `"${sampleKey(6)}"`);
    assert.deepEqual(feed.buffer.items.map((x) => x.i), [0, 1, 2, 3, 4, 5, 9]);
    for (let i = 5; i <= 9; i++) put(i); // the writer stores them after the status
    mock.timers.tick(600);
    await flush();
    assert.deepEqual(feed.buffer.items.map((x) => x.i), [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]);
    assert.equal(feed.synced, 9);

    put(0, "S");
    status.send("put", "/", { ...good(0), run: "S", updated_ms: Date.now() });
    await flush();
    assert.equal(feed.run, "S");
    assert.ok(requests.at(-1).pathname.endsWith("/runs/S/samples.json"));
    assert.deepEqual(feed.buffer.items.map((x) => x.i), [0]);
    feed.stop();
  } finally {
    mock.timers.reset();
    delete globalThis.EventSource;
    delete globalThis.fetch;
  }
});

test("settings: remember never stores a token, and a stored one is ignored", () => {
  const box = new Map();
  const storage = { setItem: (k, v) => box.set(k, v), getItem: (k) => box.get(k) ?? null };
  assert.equal(remember(storage, { ...DEFAULTS, auth: "secret-token", apiKey: "k" }), true);
  const kept = fromStorage(storage);
  assert.equal(kept.apiKey, "k");
  assert.ok(!("auth" in kept) && ![...box.values()].join("").includes("secret-token"));
  box.set("clmr-monitor-settings", JSON.stringify({ auth: "old", robot: "r7" }));
  assert.deepEqual(fromStorage(storage), { robot: "r7" });
  assert.ok(resolve({ authUrl: "ftp://x" }).errors.some((e) => e.includes("sign-in URL")));
});

test("session: endpoints are Google's for Firebase, the database's own origin otherwise", () => {
  const google = endpoints({ db: "https://p-default-rtdb.europe-west1.firebasedatabase.app", authUrl: "" });
  assert.equal(google.signIn, "https://identitytoolkit.googleapis.com/v1/accounts:signInWithPassword");
  assert.equal(google.refresh, "https://securetoken.googleapis.com/v1/token");
  assert.equal(endpoints({ db: "http://127.0.0.1:9000", authUrl: "" }).refresh, "http://127.0.0.1:9000/v1/token");
  assert.equal(endpoints({ db: "https://x.firebaseio.com", authUrl: "http://127.0.0.1:9099/" }).signIn,
    "http://127.0.0.1:9099/v1/accounts:signInWithPassword");
  assert.equal(refreshMargin(3600), 300);
  assert.equal(refreshMargin(6), 3);
  assert.equal(explain("INVALID_LOGIN_CREDENTIALS"), "wrong email or password");
});

test("session: signs in, refreshes before expiry by form post, keeps no password", async () => {
  let now = 1_000_000;
  const timers = { pending: null, setTimeout: (fn, ms) => ((timers.pending = { fn, at: now + ms }), 1), clearTimeout: () => {} };
  const box = new Map();
  const storage = { setItem: (k, v) => box.set(k, v), getItem: (k) => box.get(k) ?? null, removeItem: (k) => box.delete(k) };
  const calls = [];
  const realFetch = globalThis.fetch;
  globalThis.fetch = async (url, init) => {
    calls.push({ url, init });
    const refresh = url.includes("/v1/token");
    const body = refresh
      ? { id_token: `id-${calls.length}`, refresh_token: "r-2", expires_in: "3600", user_id: "u" }
      : init.body.includes('"pw"')
        ? { localId: "u", idToken: "id-1", refreshToken: "r-1", expiresIn: "3600" }
        : null;
    return { ok: Boolean(body), status: body ? 200 : 400, json: async () => body || { error: { message: "INVALID_LOGIN_CREDENTIALS" } } };
  };
  try {
    const tokens = [];
    const s = new Session({ db: "http://127.0.0.1:9000", authUrl: "", apiKey: "K" },
      { storage, timers, now: () => now, onToken: (t) => tokens.push(t) });
    await assert.rejects(s.signIn("a@b", "wrong"), /wrong email or password/);
    await s.signIn("a@b", "pw");
    assert.equal(calls[1].url, "http://127.0.0.1:9000/v1/accounts:signInWithPassword?key=K");
    assert.deepEqual(tokens, ["id-1"]);
    assert.equal(timers.pending.at, now + 3300 * 1000); // five minutes before the hour is up
    assert.ok(![...box.values()].join("").includes("pw") && ![...box.values()].join("").includes("id-1"));
    now = timers.pending.at;
    await timers.pending.fn();
    const refresh = calls[2];
    assert.equal(refresh.init.headers["Content-Type"], "application/x-www-form-urlencoded");
    assert.equal(refresh.init.body, "grant_type=refresh_token&refresh_token=r-1");
    assert.deepEqual(tokens, ["id-1", "id-3"]);
    assert.ok(s.signedIn && s.refreshes === 1);
    assert.ok([...box.values()].join("").includes("r-2")); // the new refresh token, for this tab
    s.signOut();
    assert.equal(box.size, 0);
  } finally {
    globalThis.fetch = realFetch;
  }
});

// ---- the owner's view (owner.js) ------------------------------------------------------------------

test("owner: angles in degrees, the heading wrapped to (-180, 180]", () => {
  assert.equal(wrapDeg(8.37).toFixed(2), "119.57"); // the unwrapped radians the issue saw
  assert.equal(wrapDeg(Math.PI), 180);
  assert.equal(wrapDeg(-Math.PI), 180);
  assert.equal(wrapDeg(-3 * Math.PI / 2).toFixed(6), "90.000000");
  assert.equal(wrapDeg(-0.5).toFixed(3), (-0.5 * 180 / Math.PI).toFixed(3));
  assert.ok(Number.isNaN(wrapDeg(undefined)) && Number.isNaN(toDeg(Infinity)));
  assert.equal(toDeg(0.1292).toFixed(2), "7.40");
});

test("owner: the pack's linear map, the charge and its trend", () => {
  assert.deepEqual(parsePack("3s"), { emptyV: 10.5, fullV: 12.6, label: "3S LiPo" });
  assert.deepEqual(parsePack(" 2S "), { emptyV: 7, fullV: 8.4, label: "2S LiPo" });
  assert.deepEqual(parsePack("11-12.7"), { emptyV: 11, fullV: 12.7, label: "11–12.7 V" });
  for (const bad of ["", "0s", "12.6-10.5", "lipo", "3s4", null]) assert.equal(parsePack(bad), null, String(bad));
  const pack = parsePack(DEFAULTS.pack);
  assert.equal(batteryPercent(12.6, pack), 100);
  assert.equal(batteryPercent(11.55, pack).toFixed(6), "50.000000");
  assert.equal(batteryPercent(13.1, pack), 100); // clamped
  assert.equal(batteryPercent(9.0, pack), 0);
  assert.ok(Number.isNaN(batteryPercent(0, pack))); // the Mega's "not measured"
  // 12.4 V falling 0.01 V/s: 0.6 V/min of a 2.1 V span = 28.57 %/min
  const items = Array.from({ length: 40 }, (_, k) => ({ i: k, t: k * 0.5, battery_v: 12.4 - 0.01 * k * 0.5 }));
  assert.equal(batteryTrend(items, pack).toFixed(2), "-28.57");
  assert.equal(batteryTrend(items.slice(0, 3), pack), null); // 1 s of readings: too short
  assert.equal(batteryTrend(items.map((s) => ({ ...s, battery_v: 0 })), pack), null);
  assert.deepEqual(trendText(-28.57), { word: "falling", text: "falling 29 %/min" });
  assert.deepEqual(trendText(1.23), { word: "rising", text: "rising 1.2 %/min" });
  assert.deepEqual(trendText(0.01), { word: "steady", text: "steady" });
  assert.deepEqual(trendText(null), { word: "", text: "–" });
  assert.equal(resolve({ pack: "4s" }).settings.pack, "4s");
  assert.equal(resolve({ pack: "nine" }).errors.length, 1);
});

test("owner: duties as signed percentages", () => {
  assert.equal(dutyText(0.354), "+35 %");
  assert.equal(dutyText(-0.12), "−12 %");
  assert.equal(dutyText(0), "0 %");
  assert.equal(dutyText(undefined), "–");
  assert.equal(dutyText(0.37), "+37 %");                 // as stored: 37 % on the wire
  assert.equal(dutyText(-0.004), "0 %");                 // never "−0 %"
  assert.equal(dutyText(-1), "−100 %");
  const { sample, bad } = cleanSample({ ...good(1), duty_drive: 0.3, duty_steer: "x" });
  assert.equal(sample.duty_drive, 0.3);
  assert.deepEqual(bad, ["duty_steer"]);
});

test("owner: a duty on the Drive card has its direction and a bar from the centre", () => {
  assert.deepEqual(dutyShown(0.37, DUTY_WORDS.drive), { text: "+37 % forward", side: "pos", width: 18.5 });
  assert.deepEqual(dutyShown(-0.12, DUTY_WORDS.steer), { text: "−12 % right", side: "neg", width: 6 });
  assert.deepEqual(dutyShown(0.2, DUTY_WORDS.steer), { text: "+20 % left", side: "pos", width: 10 });
  assert.deepEqual(dutyShown(-1, DUTY_WORDS.drive), { text: "−100 % reverse", side: "neg", width: 50 });
  assert.deepEqual(dutyShown(0.001, DUTY_WORDS.drive), { text: "0 %", side: "", width: 0 });
  assert.deepEqual(dutyShown(1.5, DUTY_WORDS.drive).width, 50);   // never past the bar's end
  assert.deepEqual(dutyShown(undefined, DUTY_WORDS.drive), { text: "–", side: "", width: 0 });
  assert.deepEqual(dutyShown(NaN, DUTY_WORDS.steer), { text: "–", side: "", width: 0 });
});

test("owner: events are the mode, reason and e-stop transitions, kept beyond the live window", () => {
  const m = (name) => RUN_MODE[name];
  const s = (i, mode, why = "NONE", estop = false) => ({ i, t: i * 0.5, mode: m(mode), reason: reason(why), estop });
  const items = [
    s(0, "IDLE", "AWAITING_ARM"), s(1, "IDLE", "AWAITING_ARM"), s(2, "ARMED"), s(3, "ARMED"),
    s(4, "TRIPPED", "SPEED_LIMIT"), s(5, "TRIPPED", "SPEED_LIMIT"), s(6, "ARMED"), s(7, "ESTOP", "ESTOP", true),
    { i: 8, t: 4 }, s(9, "ESTOP", "ESTOP", true),
  ];
  const ev = transitions(items);
  assert.deepEqual(ev.map((e) => [e.i, e.kind, e.text, e.why]), [
    [0, "mode", "idle", "awaiting_arm"], [2, "arm", "armed", ""], [4, "trip", "tripped", "speed_limit"],
    [6, "arm", "armed", ""], [7, "estop", "e-stop", "estop"],
  ]);
  assert.ok(ev[0].first && !ev[1].first);
  assert.deepEqual(transitions(items.slice(1)).map((e) => e.i), [2, 4, 6, 7]); // not the run's start
  // the MCU's e-stop flag while the runtime still says armed
  assert.deepEqual(transitions([s(0, "ARMED"), s(1, "ARMED", "NONE", true)]).map((e) => e.kind), ["arm", "estop"]);
  const log = new EventLog();
  log.update(items.slice(0, 6));
  assert.deepEqual(log.update(items.slice(5)).map((e) => e.i), [0, 2, 4, 6, 7]); // the window moved on
  assert.deepEqual(log.update(items.slice(5)).map((e) => e.i), [0, 2, 4, 6, 7]); // idempotent
  log.clear();
  assert.deepEqual(log.update([]), []);
});

test("owner: a stale feed says whether the runtime stopped, with the time", () => {
  const at = new Date(2026, 11, 24, 22, 41, 7).getTime();
  const base = { lastSampleMs: at, nowMs: at + 10000, staleMs: 3000 };
  assert.equal(clock(at), "22:41");
  assert.equal(clock(at, true), "22:41:07");
  assert.equal(stoppedText({ ...base, forwarderChangeMs: at + 9500 }), "runtime stopped at 22:41");
  assert.equal(stoppedText({ ...base, forwarderChangeMs: at + 5000 }), "no data since 22:41"); // forwarder silent too
  assert.equal(stoppedText({ ...base, forwarderChangeMs: null }), "no data since 22:41");
  // the forwarder's update of the last sample's own batch is no heartbeat
  assert.equal(stoppedText({ ...base, nowMs: at + 3100, forwarderChangeMs: at + 20 }), "no data since 22:41");
  assert.equal(stoppedText({ ...base, nowMs: at + 3100, forwarderChangeMs: at + 2900 }), "runtime stopped at 22:41");
  assert.equal(stoppedText({ ...base, lastSampleMs: null, forwarderChangeMs: null }), "stale");
});

test("owner: axis ticks with the step's decimals, no floating-point dust", () => {
  const labels = (values) => values.map((v, k, all) => tickLabel(v, k, all.map((value) => ({ value }))));
  assert.deepEqual(labels([-0.05, 2.0842025e-17, 0.05, 0.1]), ["-0.05", "0.00", "0.05", "0.10"]);
  assert.deepEqual(labels([0, 0.25, 0.5]), ["0.00", "0.25", "0.50"]);
  assert.deepEqual(labels([-2000, -5.6e-14, 2000]), ["-2000", "0", "2000"]);
  assert.deepEqual(labels([12.3, 12.35, 12.4]), ["12.30", "12.35", "12.40"]);
  assert.equal(tickLabel(0.3, 0, [{ value: 0.3 }]), "0.3");
  for (const l of labels([-0.3, -0.2, -0.1, 5.551115123125783e-17, 0.1])) assert.match(l, /^-?\d+(\.\d+)?$/);
});

test("linkstate: a refused anonymous reader is asked to sign in, a refused token is not", () => {
  const base = { connection: "error", hasData: false, lastChangeMs: null, nowMs: 0, staleMs: 3000 };
  assert.equal(wantsSignIn({ connection: "error", detail: "HTTP 401: Permission denied", token: "" }), true);
  assert.equal(wantsSignIn({ connection: "error", detail: "HTTP 401: Permission denied", token: "t" }), false);
  assert.equal(wantsSignIn({ connection: "error", detail: "database unreachable", token: "" }), false);
  assert.equal(dataState({ ...base, needsSignIn: true }), "signin");
  assert.equal(STATE_TEXT.signin, "Sign in");
  assert.equal(dataState(base), "disconnected");
});
