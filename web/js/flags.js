// Decoding of the status and fault bit fields and of the run mode and stop reason codes. The names
// come from the protocol's one table, exported to protocol_flags.js by `python -m protocol.gen` (never
// edited by hand).
import { FAULT_BITS, RUN_MODES, STATUS_BITS, STOP_REASONS } from "./protocol_flags.js";

/** Names of the bits set in value; unknown bits appear as "bit N". */
export function bitNames(value, table) {
  if (!Number.isInteger(value) || value < 0) return [];
  const names = [];
  for (let bit = 0; bit < 32; bit++) {
    const mask = 2 ** bit;
    if (Math.floor(value / mask) % 2 === 1) names.push(table[mask] || `bit ${bit}`);
  }
  return names;
}

export const statusNames = (value) => bitNames(value, STATUS_BITS);
export const faultNames = (value) => bitNames(value, FAULT_BITS);

/** Lower-case name of a code (e.g. "tripped", "speed_limit"); an unknown code as "<what> N"; null if none. */
export function codeName(value, table, what) {
  if (!Number.isInteger(value)) return null;
  const name = table[value];
  return name ? name.toLowerCase() : `${what} ${value}`;
}

export const modeName = (value) => codeName(value, RUN_MODES, "mode");
export const reasonName = (value) => codeName(value, STOP_REASONS, "reason");

/** RunMode codes by name (RUN_MODE.TRIPPED === 4), from the same table. */
export const RUN_MODE = Object.freeze(Object.fromEntries(Object.entries(RUN_MODES).map(([v, n]) => [n, Number(v)])));

export function hex(value, digits = 4) {
  return Number.isInteger(value) ? `0x${value.toString(16).toUpperCase().padStart(digits, "0")}` : "–";
}
