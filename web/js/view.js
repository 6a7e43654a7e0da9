// Writes the status cards and badges. DOM only: every value arrives already validated.
import { faultNames, hex, modeName, reasonName, statusNames } from "./flags.js";
import { headline, robotAlarm, STATE_TEXT } from "./linkstate.js";
import { batteryPercent, clock, DUTY_WORDS, dutyShown, toDeg, trendText, wrapDeg } from "./owner.js";

const $ = (id) => document.getElementById(id);

function text(id, value) {
  const el = $(id);
  if (el && el.textContent !== value) el.textContent = value;
}

function flag(id, value, label, state) {
  const el = $(id);
  el.dataset.flag = state;
  if (el.textContent !== label) el.textContent = label;
  el.title = value === undefined ? "not reported" : String(value);
}

const MODE_FLAG = Object.freeze({ armed: "on", estop: "alarm", tripped: "alarm" });

/**
 * The Drive card's mode and reason from the latest sample (null: none). `stopped` (e.g. "runtime
 * stopped") when no sample comes any more: the mode then says so, with the last one it reported,
 * instead of a stale "estop", and the card is dimmed.
 */
export function showMode(sample, stopped = "") {
  const s = sample || {};
  const mode = modeName(s.mode);
  const state = mode === null ? "unknown" : robotAlarm(s) ? "alarm" : MODE_FLAG[mode] || "off";
  if (stopped && mode !== null) flag("run-mode", s.mode, `${stopped} (last: ${mode})`, "off");
  else flag("run-mode", s.mode, mode ?? "–", state);
  const reason = reasonName(s.reason);
  const reasonState = reason === null ? "unknown" : reason === "none" || stopped ? "off" : state;
  flag("stop-reason", s.reason, reason ?? "–", reasonState);
  $("card-mode").dataset.stale = stopped && sample ? "1" : "";
}

const num = (v, digits, unit = "") => (typeof v === "number" && !Number.isNaN(v) ? `${v.toFixed(digits)}${unit}` : "–");

export function ageText(ms) {
  if (ms === null || !Number.isFinite(ms)) return "–";
  if (ms < 1000) return "just now";
  if (ms < 120000) return `${(ms / 1000).toFixed(1)} s ago`;
  return `${Math.round(ms / 60000)} min ago`;
}

/** The two header badges; sample (the latest, or null) turns a live "live" into "tripped"/"e-stop";
 *  `stopped` is what a stale feed says ("runtime stopped at 22:41", owner.js stoppedText). */
export function showBadges(connection, detail, state, sample, stopped = "") {
  const conn = $("conn-state");
  conn.dataset.state = state === "signin" ? "signin" : connection;
  const words = { open: "connected", connecting: "connecting…", error: "not connected", closed: "closed" };
  text("conn-state", `database: ${state === "signin" ? "sign-in needed" : words[connection] || connection}`);
  conn.title = detail || "stream to the database";
  const data = $("data-state");
  const head = state === "stale" && stopped ? { alarm: "", text: stopped } : headline(state, sample);
  data.dataset.state = state;
  data.dataset.alarm = head.alarm;
  text("data-state", head.text);
  document.body.dataset.dataState = state;
  document.body.dataset.alarm = head.alarm;
  data.title = state === "signin" ? "open the sign-in form" : "robot data";
  const said = state === "signin" ? "not signed in" : STATE_TEXT[state];
  text("link-data", detail ? `${said} (${detail})` : said);
}

export function showAge(lastChangeMs, nowMs) {
  text("link-age", lastChangeMs === null ? "–" : ageText(nowMs - lastChangeMs));
}

export function showForwarder(fwd, nowMs) {
  if (!fwd) return text("link-forwarder", "–");
  const n = (k) => (Number.isFinite(fwd[k]) ? fwd[k] : "–");
  const age = Number.isFinite(fwd.updated_ms) ? `, ${ageText(nowMs - fwd.updated_ms)}` : "";
  text("link-forwarder", `sent ${n("sent")} · dropped ${n("dropped")} · backlog ${n("backlog")}${age}`);
}

/**
 * One duty of the Drive card (`key` duty_drive | duty_steer; its <dd> is duty-drive | duty-steer): the
 * signed percentage with its direction, and a bar from the centre, to the right for a positive duty,
 * to the left for a negative one (owner.js dutyShown). A sample without it (a run stored before
 * protocol v5) shows "–".
 */
function showDuty(key, d, words, what) {
  const el = $(key.replace("_", "-"));
  const shown = dutyShown(d, words);
  const value = el.querySelector(".duty-value");
  if (value.textContent !== shown.text) value.textContent = shown.text;
  el.dataset.side = shown.side;
  el.querySelector(".duty-fill").style.width = `${shown.width}%`;
  el.title = shown.text === "–" ? `not reported (the sample has no ${key}: telemetry before protocol v5)`
    : `the ${what}'s PWM duty the runtime commands, % of full scale`;
}

/** Status cards from the latest cleaned sample (null: nothing yet). */
export function showSample(s, run) {
  if (!s) {
    showDuty("duty_drive", undefined, DUTY_WORDS.drive, "drive");
    showDuty("duty_steer", undefined, DUTY_WORDS.steer, "steering");
    for (const id of ["battery", "pose-heading", "pose-steering", "period-error", "compute", "deadline-misses", "sample-index", "sample-time",
      "pose-xy", "pose-vel", "status-bits"]) text(id, "–");
    flag("armed", undefined, "–", "unknown");
    flag("estop", undefined, "–", "unknown");
    flag("faults", undefined, "–", "unknown");
    text("run-id", run || "–");
    return;
  }
  flag("armed", s.armed, s.armed === undefined ? "–" : s.armed ? "ARMED" : "disarmed", s.armed ? "on" : "off");
  flag("estop", s.estop, s.estop === undefined ? "–" : s.estop ? "E-STOP" : "released", s.estop ? "alarm" : "off");
  text("battery", num(s.battery_v, 2, " V"));
  showDuty("duty_drive", s.duty_drive, DUTY_WORDS.drive, "drive");
  showDuty("duty_steer", s.duty_steer, DUTY_WORDS.steer, "steering");
  if (Number.isInteger(s.faults)) {
    const names = faultNames(s.faults);
    flag("faults", s.faults, names.length ? `${hex(s.faults)} ${names.join(", ")}` : "none", names.length ? "alarm" : "off");
  } else {
    flag("faults", undefined, "–", "unknown");
  }
  text("status-bits", Number.isInteger(s.status) ? `${hex(s.status)} ${statusNames(s.status).join(", ")}`.trim() : "–");
  text("period-error", num(s.period_error_us, 0, " µs"));
  text("compute", num(s.compute_us, 0, " µs"));
  text("deadline-misses", num(s.deadline_misses, 0));
  text("run-id", run || "–");
  text("sample-index", String(s.i));
  text("sample-time", num(s.t, 2, " s"));
  text("pose-xy", `${num(s.x, 3)}, ${num(s.y, 3)} m`);
  text("pose-heading", num(wrapDeg(s.theta), 1, "°"));
  text("pose-steering", num(toDeg(s.delta), 1, "°"));
  text("pose-vel", `${num(s.v, 3)} m/s, ${num(toDeg(s.omega), 1)} °/s`);
}

/** live: the live feed's buffer (the Sample card); shown: the buffer the charts draw. */
export function showCounts(live, shown, points) {
  text("samples-received", String(live.received));
  text("samples-rejected", String(shown.rejected));
  text("chart-points", String(points));
}

export function showBanner(message) {
  const el = $("banner");
  el.hidden = !message;
  text("banner", message || "");
}

/** Charge and trend of the battery: the latest sample's voltage on the pack's map, and the slope
 *  over the live buffer (owner.js). */
export function showBattery(sample, pack, trendPerMin) {
  const pct = batteryPercent(sample ? sample.battery_v : undefined, pack);
  text("battery-charge", Number.isNaN(pct) ? "–" : `${pct.toFixed(0)} % (${pack.label})`);
  const trend = Number.isNaN(pct) ? trendText(null) : trendText(trendPerMin);
  $("battery-trend").dataset.trend = trend.word;
  text("battery-trend", trend.text);
}

let shownEvents = "";

/**
 * The events timeline, newest first. wallMs(t) gives the wall-clock time of run time t (null when
 * unknown: then only the run time is shown).
 */
export function showEvents(events, wallMs) {
  const list = events.slice(-50).reverse();
  const times = list.map((e) => clock(wallMs(e.t), true));
  const key = list.map((e, k) => `${e.i}:${e.kind}:${e.text}:${e.why}:${times[k]}`).join("|");
  if (key === shownEvents) return;
  shownEvents = key;
  $("events-empty").hidden = list.length > 0;
  $("events").replaceChildren(...list.map((e, k) => {
    const li = document.createElement("li");
    li.dataset.kind = e.kind;
    li.dataset.i = String(e.i);
    const part = (tag, cls, value) => {
      const el = document.createElement(tag);
      el.className = cls;
      el.textContent = value;
      return el;
    };
    const time = part("time", "clock", times[k]);
    const ms = wallMs(e.t);
    if (Number.isFinite(ms)) time.dateTime = new Date(ms).toISOString();
    li.append(time, part("span", "what", e.text));
    if (e.why) li.append(part("span", "why", e.why));
    li.append(part("span", "muted", `t ${e.t.toFixed(2)} s${e.first ? " · run start" : ""}`));
    return li;
  }));
}
