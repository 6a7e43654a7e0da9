// Writes the status cards and badges. DOM only: every value arrives already validated.
import { faultNames, hex, modeName, reasonName, statusNames } from "./flags.js";
import { headline, robotAlarm, STATE_TEXT } from "./linkstate.js";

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

function showMode(s) {
  const mode = modeName(s.mode);
  const state = mode === null ? "unknown" : robotAlarm(s) ? "alarm" : MODE_FLAG[mode] || "off";
  flag("run-mode", s.mode, mode ?? "–", state);
  const reason = reasonName(s.reason);
  flag("stop-reason", s.reason, reason ?? "–", reason === null ? "unknown" : reason === "none" ? "off" : state);
}

const num = (v, digits, unit = "") => (typeof v === "number" ? `${v.toFixed(digits)}${unit}` : "–");

export function ageText(ms) {
  if (ms === null || !Number.isFinite(ms)) return "–";
  if (ms < 1000) return "just now";
  if (ms < 120000) return `${(ms / 1000).toFixed(1)} s ago`;
  return `${Math.round(ms / 60000)} min ago`;
}

/** The two header badges; sample (the latest, or null) turns a live "live" into "tripped"/"e-stop". */
export function showBadges(connection, detail, state, sample) {
  const conn = $("conn-state");
  conn.dataset.state = connection;
  const words = { open: "connected", connecting: "connecting…", error: "not connected", closed: "closed" };
  text("conn-state", `database: ${words[connection] || connection}`);
  conn.title = detail || "stream to the database";
  const data = $("data-state");
  const head = headline(state, sample);
  data.dataset.state = state;
  data.dataset.alarm = head.alarm;
  text("data-state", head.text);
  document.body.dataset.dataState = state;
  document.body.dataset.alarm = head.alarm;
  text("link-data", detail ? `${STATE_TEXT[state]} (${detail})` : STATE_TEXT[state]);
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

/** Status cards from the latest cleaned sample (null: nothing yet). */
export function showSample(s, run) {
  if (!s) {
    for (const id of ["battery", "period-error", "compute", "deadline-misses", "sample-index", "sample-time",
      "pose-xy", "pose-angles", "pose-vel", "status-bits"]) text(id, "–");
    flag("armed", undefined, "–", "unknown");
    flag("estop", undefined, "–", "unknown");
    flag("faults", undefined, "–", "unknown");
    showMode({});
    text("run-id", run || "–");
    return;
  }
  showMode(s);
  flag("armed", s.armed, s.armed === undefined ? "–" : s.armed ? "ARMED" : "disarmed", s.armed ? "on" : "off");
  flag("estop", s.estop, s.estop === undefined ? "–" : s.estop ? "E-STOP" : "released", s.estop ? "alarm" : "off");
  text("battery", num(s.battery_v, 2, " V"));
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
  text("pose-angles", `${num(s.theta, 3)}, ${num(s.delta, 3)} rad`);
  text("pose-vel", `${num(s.v, 3)} m/s, ${num(s.omega, 3)} rad/s`);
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
