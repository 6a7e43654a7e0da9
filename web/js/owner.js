// What an owner reads off the page, as pure functions: angles in degrees, the battery's charge and
// its trend, the events timeline (arm, trips, e-stops) from the samples' mode and reason, the
// "runtime stopped" headline, and axis tick labels. No DOM here (tests/web/js/units.test.mjs).
import { modeName, reasonName, RUN_MODE } from "./flags.js";

const DEG = 180 / Math.PI;

/** An angle (rad) wrapped to (-180°, 180°], in degrees. */
export function wrapDeg(rad) {
  if (typeof rad !== "number" || !Number.isFinite(rad)) return NaN;
  let d = (rad * DEG) % 360; // (-360, 360)
  if (d > 180) d -= 360;
  if (d <= -180) d += 360;
  return d;
}

export const toDeg = (rad) => (typeof rad === "number" && Number.isFinite(rad) ? rad * DEG : NaN);

// ---- battery -------------------------------------------------------------------------------------

/** LiPo cell voltages of the linear map: empty at 3.5 V/cell (jetson/runtime/README.md, *Battery*:
 *  the `min_battery_v` it suggests), full at 4.2 V/cell. 3S: 10.5–12.6 V, the SIL device's pack
 *  ([device.battery] empty_v, full_v) and the runtime's full pack (FULL_PACK_V). */
export const LIPO_EMPTY_V = 3.5;
export const LIPO_FULL_V = 4.2;

/**
 * The pack setting: "3s" (N LiPo cells: N × 3.5 to N × 4.2 V) or "EMPTY-FULL" in volts ("10.5-12.6").
 * Returns {emptyV, fullV, label} or null when it cannot be read.
 */
export function parsePack(text) {
  const s = String(text ?? "").trim().toLowerCase();
  let m = /^(\d{1,2})s$/.exec(s);
  if (m) {
    const n = Number(m[1]);
    if (n < 1) return null;
    return { emptyV: round3(n * LIPO_EMPTY_V), fullV: round3(n * LIPO_FULL_V), label: `${n}S LiPo` };
  }
  m = /^(\d+(?:\.\d+)?)\s*-\s*(\d+(?:\.\d+)?)$/.exec(s);
  if (m) {
    const [emptyV, fullV] = [Number(m[1]), Number(m[2])];
    if (!(fullV > emptyV) || fullV > 100) return null;
    return { emptyV, fullV, label: `${emptyV}–${fullV} V` };
  }
  return null;
}

const round3 = (x) => Math.round(x * 1000) / 1000;

/** Charge in percent (0–100) of a pack at voltage v: linear between its empty and full voltages.
 *  NaN without a reading (0 V is the Mega's "not measured"). */
export function batteryPercent(v, pack) {
  if (!pack || typeof v !== "number" || !Number.isFinite(v) || v <= 0) return NaN;
  const p = ((v - pack.emptyV) / (pack.fullV - pack.emptyV)) * 100;
  return Math.min(100, Math.max(0, p));
}

/**
 * Trend of the charge: the least-squares slope of the unclamped percentage over the samples of the
 * last `spanS` seconds, in percent per minute. null when fewer than 3 readings or less than
 * `minSpanS` seconds are at hand.
 */
export function batteryTrend(items, pack, { spanS = 60, minSpanS = 2 } = {}) {
  if (!pack || !items.length) return null;
  const tEnd = items[items.length - 1].t;
  let [n, st, sp, stt, stp] = [0, 0, 0, 0, 0];
  let tFirst = tEnd;
  for (let k = items.length - 1; k >= 0; k--) {
    const s = items[k];
    if (s.t < tEnd - spanS) break;
    if (!(s.battery_v > 0)) continue;
    const t = s.t - tEnd;
    const p = ((s.battery_v - pack.emptyV) / (pack.fullV - pack.emptyV)) * 100;
    n++;
    st += t;
    sp += p;
    stt += t * t;
    stp += t * p;
    tFirst = s.t;
  }
  if (n < 3 || tEnd - tFirst < minSpanS) return null;
  const den = n * stt - st * st;
  if (!(den > 0)) return null;
  return ((n * stp - st * sp) / den) * 60;
}

/** The trend in words: {word: "falling" | "steady" | "rising", text}. */
export function trendText(perMin) {
  if (perMin === null || !Number.isFinite(perMin)) return { word: "", text: "–" };
  const mag = Math.abs(perMin);
  if (mag < 0.05) return { word: "steady", text: "steady" };
  const word = perMin < 0 ? "falling" : "rising";
  return { word, text: `${word} ${mag.toFixed(mag < 10 ? 1 : 0)} %/min` };
}

// ---- duty ----------------------------------------------------------------------------------------

/** A duty (fraction, -1..1) as a signed whole percentage, "–" when not reported. */
export function dutyText(d) {
  if (typeof d !== "number" || !Number.isFinite(d)) return "–";
  const p = Math.round(d * 100) || 0; // || 0: no "−0 %"
  return `${p > 0 ? "+" : p < 0 ? "−" : ""}${Math.abs(p)} %`;
}

/** The direction words of a positive and a negative duty (jetson/runtime/README.md, *Signs*: a
 *  positive duty drives forward and steers left). */
export const DUTY_WORDS = Object.freeze({ drive: ["forward", "reverse"], steer: ["left", "right"] });

/**
 * A duty as the Drive card shows it: `text` the signed percentage and its direction ("+37 %
 * forward", "0 %", "–"), `side` "pos" | "neg" | "" (zero or not reported) and `width` the bar's
 * length from its centre, 0..50 (% of the bar; a duty beyond full scale is drawn at full scale).
 */
export function dutyShown(d, [pos, neg]) {
  const text = dutyText(d);
  if (text === "–") return { text, side: "", width: 0 };
  const p = Math.round(d * 100) || 0;
  const side = p > 0 ? "pos" : p < 0 ? "neg" : "";
  return { text: side ? `${text} ${side === "pos" ? pos : neg}` : text, side, width: Math.min(Math.abs(p), 100) / 2 };
}

// ---- events --------------------------------------------------------------------------------------

const KIND = Object.freeze({
  [RUN_MODE.ARMED]: "arm", [RUN_MODE.TRIPPED]: "trip", [RUN_MODE.ESTOP]: "estop",
});

const WORD = Object.freeze({ arm: "armed", trip: "tripped", estop: "e-stop" });

function eventOf(s, first) {
  const kind = s.estop === true ? "estop" : KIND[s.mode] || "mode"; // the MCU's latched e-stop wins
  const reason = reasonName(s.reason);
  return {
    i: s.i, t: s.t, kind, mode: s.mode, reason: s.reason, first,
    text: kind === "mode" ? modeName(s.mode) : WORD[kind],
    why: reason === null || reason === "none" ? "" : reason,
  };
}

const stateOf = (s) => `${s.mode}|${s.reason}|${s.estop === true}`;

/**
 * The mode/reason transitions in samples ordered by index: an event where the runtime's mode, its
 * stop reason or the MCU's e-stop flag changes from one sample to the next; the run's first sample
 * (index 0) opens the list. Samples without a mode are skipped.
 */
export function transitions(items) {
  const out = [];
  let prev = null;
  for (const s of items) {
    if (!Number.isInteger(s.mode)) continue;
    if (prev === null) {
      if (s.i === 0) out.push(eventOf(s, true));
    } else if (stateOf(s) !== stateOf(prev)) {
      out.push(eventOf(s, false));
    }
    prev = s;
  }
  return out;
}

/**
 * The live timeline: the transitions of a windowed buffer, keeping the events of samples the
 * window has since dropped. `update(items)` rescans the buffer (idempotent: events are keyed by
 * their sample index); `clear()` for a new run.
 */
export class EventLog {
  constructor(max = 200) {
    this.max = max;
    this.kept = []; // events before the buffer's first sample
    this.events = [];
  }

  clear() {
    this.kept = [];
    this.events = [];
  }

  update(items) {
    const start = items.length ? items[0].i : Infinity;
    const older = this.events.filter((e) => e.i < start);
    this.kept = older.length ? older : this.kept.filter((e) => e.i < start);
    const events = [...this.kept, ...transitions(items)];
    this.events = events.slice(-this.max);
    return this.events;
  }
}

// ---- times and headlines -------------------------------------------------------------------------

const pad = (n) => String(n).padStart(2, "0");

/** Browser-local wall-clock time of ms since the epoch: "HH:MM" (seconds too with `seconds`). */
export function clock(ms, seconds = false) {
  if (typeof ms !== "number" || !Number.isFinite(ms)) return "–";
  const d = new Date(ms);
  return `${pad(d.getHours())}:${pad(d.getMinutes())}` + (seconds ? `:${pad(d.getSeconds())}` : "");
}

/**
 * What a stale feed says instead of "stale". The forwarder writes its counters every second even
 * without samples (esp32 `heartbeat_ms`): when its node changed lately (browser clock) but no sample
 * came, the runtime has stopped; when it is silent too, nothing is known but the last sample's time.
 */
export function stoppedText({ lastSampleMs, forwarderChangeMs, nowMs, staleMs }) {
  const at = clock(lastSampleMs);
  // a change well after the last sample: the batch that carried that sample also updated the
  // forwarder's node (a few ms apart on the two streams), which says nothing about later
  const after = Math.min(500, staleMs / 2);
  const forwarderAlive = forwarderChangeMs !== null && nowMs - forwarderChangeMs <= staleMs &&
    (lastSampleMs === null || forwarderChangeMs > lastSampleMs + after);
  if (at === "–") return forwarderAlive ? "runtime stopped" : "stale";
  return forwarderAlive ? `runtime stopped at ${at}` : `no data since ${at}`;
}

// ---- axis ticks ----------------------------------------------------------------------------------

/**
 * An axis tick label: as many decimals as the tick step needs (at most 6), and values that are zero
 * but for rounding (2.08e-17 between -0.05 and 0.05) written as 0. `ticks`: Chart.js's tick list.
 */
export function tickLabel(value, index, ticks) {
  if (typeof value !== "number" || !Number.isFinite(value)) return "";
  let step = 0;
  if (ticks && ticks.length > 1) {
    const k = Math.min(Math.max(index, 1), ticks.length - 1);
    step = Math.abs(ticks[k].value - ticks[k - 1].value);
  }
  if (!(step > 0)) step = Math.abs(value) || 1;
  let v = value;
  if (Math.abs(v) < step * 1e-6) v = 0;
  const digits = Math.min(6, Math.max(0, Math.ceil(-Math.log10(step) - 1e-9)));
  let out = v.toFixed(digits);
  if (digits > 0 && !Number.isInteger(Math.round(step * 10 ** digits * 1000) / 1000)) out = v.toFixed(digits + 1);
  if (/^-0(\.0*)?$/.test(out)) out = out.slice(1);
  return out;
}
