// Telemetry samples as the forwarder stores them (`/robots/{robot}/runs/{run}/samples/{key}`):
// validation, sample keys, and an ordered buffer feeding the charts.

/**
 * Numeric sample fields (SI units) in the agreed database layout (the ESP32's record,
 * esp32/telemetry_sample.py; tests/web/test_page_units.py checks they match). `mode` and `reason`
 * are RunMode and StopReason codes, named by flags.js; `duty_drive` and `duty_steer` the duties of
 * the runtime's Command as fractions (-1..1, steps of 0.01: the wire's whole percent; protocol v5,
 * so a run stored before has none and the page shows "–").
 */
export const NUMBER_KEYS = Object.freeze([
  "i", "t", "x", "y", "theta", "v", "omega", "delta", "x_r", "y_r", "v_r", "omega_r", "duty_drive", "duty_steer",
  "e_v", "e_omega", "torque_drive", "torque_steer", "k1_v", "k1_omega", "k2_v", "k2_omega", "eps_hat",
  "period_error_us", "compute_us", "deadline_misses", "battery_v", "status", "faults", "mode", "reason",
]);
export const BOOL_KEYS = Object.freeze(["armed", "estop"]);

/** Database key of sample index i: zero-padded (protocol/database.py) so that `orderBy="$key"` sorts it. */
export { sampleKey } from "./protocol_flags.js";

/**
 * Validates one raw sample. Returns {sample, bad} where sample is null when the sample cannot be
 * placed (no integer index i >= 0 or no finite time t); other non-finite or missing fields are
 * left out of the sample (their charts show a gap) and named in bad.
 */
export function cleanSample(raw) {
  if (!raw || typeof raw !== "object" || Array.isArray(raw)) return { sample: null, bad: ["not an object"] };
  const sample = {};
  const bad = [];
  for (const key of NUMBER_KEYS) {
    const v = raw[key];
    if (typeof v === "number" && Number.isFinite(v)) sample[key] = v;
    else if (v !== undefined) bad.push(key);
  }
  for (const key of BOOL_KEYS) {
    if (typeof raw[key] === "boolean") sample[key] = raw[key];
    else if (raw[key] !== undefined) bad.push(key);
  }
  if (!Number.isInteger(sample.i) || sample.i < 0 || sample.t === undefined) {
    return { sample: null, bad: bad.length ? bad : ["i/t missing"] };
  }
  if ("x" in sample && "x_r" in sample && "y" in sample && "y_r" in sample) {
    sample.e_pos = Math.hypot(sample.x - sample.x_r, sample.y - sample.y_r); // position error (display only)
  }
  return { sample, bad };
}

/**
 * Samples ordered by index, without duplicates. `windowS` (seconds of t) and `maxCount` bound the
 * live view; a history view uses an unbounded buffer.
 */
export class SampleBuffer {
  constructor({ windowS = Infinity, maxCount = Infinity } = {}) {
    this.windowS = windowS;
    this.maxCount = maxCount;
    this.items = [];
    this.version = 0; // bumps on every change, so views know when to redraw
    this.received = 0; // accepted samples since the last clear (including ones later trimmed)
    this.rejected = 0; // samples that could not be placed
  }

  clear() {
    this.items = [];
    this.received = 0;
    this.rejected = 0;
    this.version++;
  }

  get length() {
    return this.items.length;
  }

  get last() {
    return this.items.length ? this.items[this.items.length - 1] : null;
  }

  /** Adds raw samples (any order); returns how many were new. */
  addRaw(raws) {
    let added = 0;
    for (const raw of raws) {
      const { sample } = cleanSample(raw);
      if (!sample) {
        this.rejected++;
        continue;
      }
      if (this._insert(sample)) added++;
    }
    if (added) {
      this.received += added;
      this._trim();
      this.version++;
    }
    return added;
  }

  _insert(sample) {
    const items = this.items;
    const n = items.length;
    if (n === 0 || items[n - 1].i < sample.i) {
      items.push(sample);
      return true;
    }
    // binary search for the insertion point (late or backfilled samples)
    let lo = 0;
    let hi = n;
    while (lo < hi) {
      const mid = (lo + hi) >> 1;
      if (items[mid].i < sample.i) lo = mid + 1;
      else hi = mid;
    }
    if (lo < n && items[lo].i === sample.i) return false;
    items.splice(lo, 0, sample);
    return true;
  }

  _trim() {
    const items = this.items;
    let drop = Math.max(0, items.length - this.maxCount);
    if (Number.isFinite(this.windowS) && items.length) {
      const tMin = items[items.length - 1].t - this.windowS;
      while (drop < items.length && items[drop].t < tMin) drop++;
    }
    if (drop) items.splice(0, drop);
  }

  /** Points {x: t, y: sample[key] * scale} for a time chart; missing values become gaps (null). */
  series(key, scale = 1) {
    return this.items.map((s) => ({ x: s.t, y: key in s ? s[key] * scale : null }));
  }

  /** Points {x: sample[xKey], y: sample[yKey]} for the x-y plane. */
  path(xKey, yKey) {
    return this.items.filter((s) => xKey in s && yKey in s).map((s) => ({ x: s[xKey], y: s[yKey] }));
  }
}

/** Root mean square of sample[key] over the buffer (NaN when empty). */
export function rms(items, key) {
  let sum = 0;
  let n = 0;
  for (const s of items) {
    if (key in s) {
      sum += s[key] * s[key];
      n++;
    }
  }
  return n ? Math.sqrt(sum / n) : NaN;
}
