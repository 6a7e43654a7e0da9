// What the page says about its data: one of
//   "disconnected"  no working stream to the database
//   "connecting"    a stream is being opened
//   "no-data"       connected, but the robot has never written a status
//   "stale"         connected, but no new sample for longer than the stale threshold
//   "live"          new samples are arriving

/**
 * Pure classification of the data state.
 * connection: "connecting" | "open" | "error" | "closed"; lastChangeMs: browser-clock time of the
 * last new sample (null if none); staleMs: threshold.
 */
export function dataState({ connection, hasData, lastChangeMs, nowMs, staleMs }) {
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

export const STATE_TEXT = Object.freeze({
  disconnected: "disconnected",
  connecting: "connecting…",
  "no-data": "no data yet",
  stale: "stale",
  live: "live",
});
