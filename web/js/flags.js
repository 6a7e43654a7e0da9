// Decoding of the status and fault bit fields. The bit names come from the protocol's one table,
// exported to protocol_flags.js by tools/export_flags.py (never edited by hand).
import { STATUS_BITS, FAULT_BITS } from "./protocol_flags.js";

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

export function hex(value, digits = 4) {
  return Number.isInteger(value) ? `0x${value.toString(16).toUpperCase().padStart(digits, "0")}` : "–";
}
