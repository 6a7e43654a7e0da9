import { reasonName, RUN_MODE } from "./flags.js";

// What the page says about its data: one of
//   "signin"        the database refused an anonymous reader: nobody has signed in yet
//   "disconnected"  no working stream to the database
//   "connecting"    a stream is being opened
//   "no-data"       connected, but the robot has never written a status
//   "stale"         connected, but no new sample for longer than the stale threshold
//   "live"          new samples are arriving

/**
 * Pure classification of the data state.
 * connection: "connecting" | "open" | "error" | "closed"; lastChangeMs: browser-clock time of the
 * last new sample (null if none); staleMs: threshold; needsSignIn: the stream was refused (HTTP 401/403)
 * and the page has no token to read with.
 */
export function dataState({ connection, hasData, lastChangeMs, nowMs, staleMs, needsSignIn = false }) {
  if (connection === "error" && needsSignIn) return "signin";
  if (connection === "error" || connection === "closed") return "disconnected";
  if (connection === "connecting") return "connecting";
  if (!hasData) return "no-data";
  if (lastChangeMs === null || nowMs - lastChangeMs > staleMs) return "stale";
  return "live";
}

/**
 * Browser-clock time to credit a status with. A change seen on the live stream counts from when it
 * arrived; the first snapshot after connecting counts from the robot's `updated_ms` (clamped to now),
 * so that a page opened after the run ended says "stale" at once.
 */
export function changeTime({ initial, updatedMs, nowMs }) {
  if (!initial) return nowMs;
  if (typeof updatedMs !== "number" || !Number.isFinite(updatedMs)) return null;
  return Math.min(updatedMs, nowMs);
}

/** Whether a refused stream only wants a sign-in: no token was sent and the database said 401/403. */
export function wantsSignIn({ connection, detail, token }) {
  return connection === "error" && !token && /^HTTP 40[13]\b/.test(String(detail || ""));
}

export const STATE_TEXT = Object.freeze({
  signin: "Sign in",
  disconnected: "disconnected",
  connecting: "connecting…",
  "no-data": "no data yet",
  stale: "stale",
  live: "live",
});

const ALARM_TEXT = Object.freeze({ estop: "e-stop", tripped: "tripped" });

/**
 * Whether the robot's latest sample says it is stopped by an e-stop ("estop": the runtime's mode
 * or the MCU's latched ESTOP bit) or by a latched supervisor trip ("tripped"); "" otherwise.
 */
export function robotAlarm(sample) {
  if (!sample) return "";
  if (sample.mode === RUN_MODE.ESTOP || sample.estop === true) return "estop";
  if (sample.mode === RUN_MODE.TRIPPED) return "tripped";
  return "";
}

/**
 * What the header's data badge says: the data state's text, except that live data from a robot
 * that is e-stopped or tripped says so, with the stop reason ("tripped: speed_limit").
 * Returns {alarm, text}; alarm is "estop" | "tripped" | "".
 */
export function headline(state, sample) {
  const alarm = state === "live" ? robotAlarm(sample) : "";
  if (!alarm) return { alarm, text: STATE_TEXT[state] };
  const why = reasonName(sample.reason);
  const said = why === null || why === "none" || why === alarm; // "e-stop: estop" says nothing more
  return { alarm, text: said ? ALARM_TEXT[alarm] : `${ALARM_TEXT[alarm]}: ${why}` };
}
