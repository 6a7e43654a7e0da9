// Quadrature decoding (4x): a 16-entry transition table over the 2-bit state s = (B << 1) | A.
//
// Both channels of an encoder sit on external-interrupt pins that fire on any edge; the
// handler reads A and B and calls quad_update(). Forward (A leads B) runs the Gray sequence
// (A, B) = 00 -> 10 -> 11 -> 01, that is s = 0 -> 1 -> 3 -> 2 -> 0, and counts +1 per edge.
// A transition that changes both channels at once (an edge lost to a too-fast encoder or to
// noise) counts nothing and increments errors.
//
// The handler only touches 8- and 16-bit fields (a short interrupt: fewer registers to save);
// the main loop folds the 16-bit delta into the 32-bit count with quad_fold(), with interrupts
// off, at least every few milliseconds (32767 edges: 160 ms at 200 k edges/s).
#pragma once

#include <stdint.h>

struct QuadDecoder {
  uint8_t index;    // last state << 2 (the row of the table)
  int16_t delta;    // edges since the last fold
  uint8_t errors;   // invalid transitions since the last fold
};

struct QuadCount {
  int32_t count;    // signed edges since reset
  uint16_t errors;  // invalid transitions since reset (wraps)
};

// kQuadStep[(prev << 2) | next]: +1, -1, 0 (no change), 2 (invalid: both channels changed)
static const int8_t kQuadInvalid = 2;
extern "C" const int8_t kQuadStep[16];  // defined in quadrature.cpp (the handlers' assembly reads it)

inline uint8_t quad_state(uint8_t a, uint8_t b) { return (uint8_t)(((b ? 1 : 0) << 1) | (a ? 1 : 0)); }

inline void quad_reset(volatile QuadDecoder& d, uint8_t state) {
  d.index = (uint8_t)(state << 2);
  d.delta = 0;
  d.errors = 0;
}

// One edge: the state just read. The Mega's interrupt handlers (hal_avr.cpp) are this function
// transcribed to assembly; the host tests run this one.
inline void quad_update(volatile QuadDecoder& d, uint8_t state) {
  const int8_t step = kQuadStep[d.index | state];
  d.index = (uint8_t)(state << 2);
  if (step == kQuadInvalid) d.errors = (uint8_t)(d.errors + 1);
  else d.delta = (int16_t)(d.delta + step);
}

// Moves the decoder's delta and errors into the total (call with the interrupt masked).
inline void quad_fold(volatile QuadDecoder& d, QuadCount& total) {
  total.count += d.delta;
  total.errors = (uint16_t)(total.errors + d.errors);
  d.delta = 0;
  d.errors = 0;
}
