// Entry point: settings -> live feed + history -> charts and cards.
import { Session } from "./session.js";
import { ChartSet } from "./charts.js";
import { listRuns, loadRun, summary } from "./history.js";
import { dataState, wantsSignIn } from "./linkstate.js";
import { LiveFeed } from "./live.js";
import { batteryTrend, EventLog, parsePack, stoppedText, transitions } from "./owner.js";
import { forget, fromAddress, fromStorage, isRemembered, remember, resolve, withoutToken } from "./settings.js";
import * as view from "./view.js";

const $ = (id) => document.getElementById(id);

const app = {
  settings: null,
  feed: null,
  charts: null,
  history: null, // {run, buffer, events, startedMs} while a past run is shown
  events: new EventLog(), // the live run's timeline
  eventsRun: null,
  listing: false, // a run-list query is in flight
  timer: null,
  session: null, // the signed-in user (session.js), or null
  givenToken: "", // a token handed over in the address (the local database's reader token)
};

function buffer() {
  return app.history ? app.history.buffer : app.feed ? app.feed.buffer : null;
}

function redraw() {
  const b = buffer();
  if (b) app.charts.render(b);
}

function tick() {
  const feed = app.feed;
  if (!feed) return;
  const now = Date.now();
  const staleMs = app.settings.stale * 1000;
  const needsSignIn = wantsSignIn({ connection: feed.connection, detail: feed.detail, token: app.settings.auth });
  const state = dataState({
    connection: feed.connection,
    hasData: feed.hasData,
    lastChangeMs: feed.lastChangeMs,
    nowMs: now,
    staleMs,
    needsSignIn,
  });
  const stopped = state === "stale"
    ? stoppedText({ lastSampleMs: feed.lastChangeMs, forwarderChangeMs: feed.forwarderChangeMs, nowMs: now, staleMs })
    : "";
  view.showBadges(feed.connection, feed.detail || feed.error, state, feed.sample, stopped);
  view.showMode(feed.sample, !stopped ? "" : stopped.startsWith("runtime stopped") ? "runtime stopped" : "no new data");
  const pack = parsePack(app.settings.pack);
  view.showBattery(feed.sample, pack, batteryTrend(feed.buffer.items, pack));
  showTimeline(feed);
  view.showAge(feed.lastChangeMs, now);
  view.showForwarder(feed.forwarder, now);
  view.showCounts(feed.buffer, buffer(), app.charts.points);
}

/** The events timeline of the view shown: the live run's (wall-clock times from the status's
 *  `updated_ms`, the forwarder's clock), or a past run's (from its meta `started_ms`). */
function showTimeline(feed) {
  if (app.history) {
    const { events, startedMs, t0 } = app.history;
    view.showEvents(events, (t) => (Number.isFinite(startedMs) ? startedMs + (t - t0) * 1000 : null));
    return;
  }
  if (feed.run !== app.eventsRun) {
    app.events.clear();
    app.eventsRun = feed.run;
  }
  const events = app.events.update(feed.buffer.items);
  const status = feed.status;
  const anchor = status && Number.isFinite(status.updated_ms) && feed.sample ? [status.updated_ms, feed.sample.t] : null;
  view.showEvents(events, (t) => (anchor ? anchor[0] - (anchor[1] - t) * 1000 : null));
}

function onFeed(feed, what) {
  if (feed !== app.feed) return; // a late answer to a feed replaced by a new connection
  if (what === "status") {
    view.showSample(feed.sample, feed.run);
    if (feed.run && !runListHas(feed.run)) refreshRuns();
  }
  if (!app.history) redraw();
  tick();
}

function fillForm(settings) {
  const form = $("settings");
  for (const key of Object.keys(settings)) if (form.elements[key]) form.elements[key].value = settings[key];
  form.elements.remember.checked = isRemembered(window.localStorage);
  $("settings-summary").textContent = `${settings.db}${settings.ns ? ` (ns ${settings.ns})` : ""} · ${settings.robot}`;
  $("robot-name").textContent = settings.robot;
}

function connect(settings) {
  if (app.feed) app.feed.stop();
  if (app.session && app.session.settings.db !== settings.db) signOut(); // another project's token
  if (app.session) app.session.settings = settings;
  settings.auth = app.session && app.session.signedIn ? app.session.idToken : app.givenToken;
  app.settings = settings;
  app.history = null;
  setHistoryMode(null);
  fillForm(settings);
  app.feed = new LiveFeed(settings, onFeed).start();
  view.showSample(null, null);
  refreshRuns();
  tick();
}

// ---- history -------------------------------------------------------------------------------------

function runListHas(run) {
  return [...$("run-list").options].some((o) => o.value === run);
}

async function refreshRuns() {
  if (app.listing) return; // one run-list query at a time
  app.listing = true;
  const select = $("run-list");
  try {
    const runs = await listRuns(app.settings);
    const keep = select.dataset.chosen; // a run the user picked stays picked; else the newest
    select.replaceChildren(...(runs.length ? runs : [""]).map((r) => new Option(r || "(no runs)", r)));
    if (runs.includes(keep)) select.value = keep;
    if (!app.history) $("history-info").textContent = "";
  } catch (err) {
    const signIn = (err.status === 401 || err.status === 403) && !app.settings.auth;
    $("history-info").textContent = signIn ? "sign in to list the runs" : `run list unavailable (${err.message})`;
  } finally {
    app.listing = false;
  }
}

function setHistoryMode(run) {
  $("view-title").textContent = run ? `History: run ${run}` : "Live";
  $("history-live").disabled = !run;
}

async function showRun() {
  const run = $("run-list").value;
  if (!run) return;
  const info = $("history-info");
  info.textContent = "loading…";
  try {
    const { meta, buffer } = await loadRun(app.settings, run, (n) => (info.textContent = `loading… ${n} samples`));
    const startedMs = Number.isFinite(meta.started_ms) ? meta.started_ms : null;
    const t0 = buffer.length ? buffer.items[0].t : 0;
    app.history = { run, buffer, events: transitions(buffer.items), startedMs, t0 };
    setHistoryMode(run);
    const started = Number.isFinite(meta.started_ms) ? ` · started ${new Date(meta.started_ms).toISOString()}` : "";
    info.textContent = summary(buffer) + started;
    redraw();
    tick();
  } catch (err) {
    info.textContent = `could not load run ${run}: ${err.message}`;
  }
}

function backToLive() {
  app.history = null;
  setHistoryMode(null);
  $("history-info").textContent = "";
  redraw();
  tick();
}

// ---- sign-in -------------------------------------------------------------------------------------

function showAccount(message = "", error = false) {
  const session = app.session;
  const signedIn = Boolean(session && session.signedIn);
  const account = $("account");
  account.dataset.signedIn = signedIn ? "1" : "";
  account.textContent = signedIn ? `signed in as ${session.email}` : app.givenToken ? "token from the address" : "not signed in";
  const state = $("signin-state");
  const renews = signedIn
    ? `signed in as ${session.email}; the token renews at ${new Date(session.refreshAt).toLocaleTimeString()}`
    : app.givenToken ? "" : "sign in with your account to read the robot's data";
  state.textContent = message || renews;
  state.dataset.error = error ? "1" : "";
  state.dataset.refreshes = String(session ? session.refreshes : 0);
  $("signout").disabled = !signedIn;
}

function newSession(settings) {
  app.session = new Session(settings, {
    storage: window.sessionStorage,
    onToken: (token) => {
      app.settings.auth = token;
      if (app.feed) app.feed.renew(); // the streams carry the new token before the old one expires
      showAccount();
    },
    onState: (message) => showAccount(message, Boolean(message)),
  });
  return app.session;
}

async function signIn(ev) {
  ev.preventDefault();
  const form = ev.target;
  const email = form.elements.email.value.trim();
  const password = form.elements.password.value;
  form.elements.password.value = ""; // the password lives no longer than this request
  if (!app.settings.apiKey) {
    showAccount("enter the project's Web API key under the connection settings first", true);
    return;
  }
  const session = app.session && app.session.settings.db === app.settings.db ? app.session : newSession(app.settings);
  showAccount("signing in…");
  try {
    await session.signIn(email, password);
    app.givenToken = "";
    connect(app.settings);
    showAccount();
  } catch (err) {
    showAccount(`sign-in failed: ${err.message}`, true);
  }
}

function signOut() {
  if (app.session) app.session.signOut();
  app.session = null;
}

/** A session this tab kept across a reload (the refresh token in sessionStorage). */
async function resumeSession(settings) {
  if (app.givenToken || !settings.apiKey) return;
  if (await newSession(settings).restore()) connect(app.settings);
  else app.session = null;
  showAccount();
}

// ---- start ---------------------------------------------------------------------------------------

/** Settings from storage and the page address; the token is then removed from the address. */
function addressSettings() {
  const address = fromAddress(window.location.search, window.location.hash);
  if ("auth" in address) app.givenToken = address.auth;
  if ("auth" in address) {
    // keep the token out of the address bar, bookmarks and screenshots
    window.history.replaceState(null, "", withoutToken(window.location.href));
  }
  const resolved = resolve(fromStorage(window.localStorage), address);
  view.showBanner(resolved.errors.join("; "));
  return resolved;
}

/** A connection the page's Content-Security-Policy refused (a database or sign-in origin it does
 *  not list) is named in the banner: otherwise it would only look unreachable. */
function reportBlockedConnection(ev) {
  if (ev.effectiveDirective !== "connect-src") return;
  let origin = ev.blockedURI;
  try {
    origin = new URL(ev.blockedURI).origin;
  } catch {
    /* not a URL: shown as given */
  }
  view.showBanner(`this page's Content-Security-Policy does not allow connections to ${origin} ` +
    "(connect-src: see web/README.md)");
}

function start() {
  document.addEventListener("securitypolicyviolation", reportBlockedConnection);
  app.charts = new ChartSet($("charts"));
  const { settings, errors } = addressSettings();
  $("settings").addEventListener("submit", (ev) => {
    ev.preventDefault();
    const form = ev.target;
    const values = Object.fromEntries(new FormData(form).entries());
    const { settings: next, errors: errs } = resolve(values, { auth: app.givenToken });
    view.showBanner(errs.join("; "));
    if (errs.length) return;
    if (!form.elements.remember.checked) forget(window.localStorage);
    else if (!remember(window.localStorage, next)) view.showBanner("this browser refused to store the settings");
    connect(next);
  });
  $("signin").addEventListener("submit", signIn);
  $("signout").addEventListener("click", () => {
    signOut();
    app.givenToken = "";
    connect(app.settings);
    showAccount("signed out");
  });
  $("forget").addEventListener("click", () => {
    forget(window.localStorage);
    $("settings").elements.remember.checked = false;
  });
  $("runs-refresh").addEventListener("click", refreshRuns);
  $("run-list").addEventListener("change", (ev) => (ev.target.dataset.chosen = ev.target.value));
  $("history-load").addEventListener("click", showRun);
  $("history-live").addEventListener("click", backToLive);
  if (errors.length) $("settings-panel").open = true;
  $("data-state").addEventListener("click", () => {
    if ($("data-state").dataset.state !== "signin") return;
    $("settings-panel").open = true;
    $("signin").elements.email.focus();
  });
  // a new fragment (a link to another database or robot) reconnects without a reload
  window.addEventListener("hashchange", () => {
    if (window.location.hash.length > 1) connect(addressSettings().settings);
  });
  connect(settings);
  showAccount();
  if (!app.givenToken) $("settings-panel").open = true; // nothing to read with until signed in
  resumeSession(settings);
  app.timer = setInterval(tick, 250);
}

start();
