// Quadrature decoding (4x): a 16-entry transition table over the 2-bit state s = (B << 1) | A.
//
// Both channels of an encoder sit on external-interrupt pins that fire on any edge; the
// handler reads A and B and calls quad_update(). Forward (A leads B) runs the Gray sequence
// (A, B) = 00 -> 10 -> 11 -> 01, that is s = 0 -> 1 -> 3 -> 2 -> 0, and counts +1 per edge.
// A transition that changes both channels at once (an edge lost to a too-fast encoder or to
// noise) counts nothing and increments errors.
#pragma once

#include <stdint.h>

struct QuadDecoder {
  uint8_t index;     // last state << 2 (the row of the table)
  int32_t count;     // signed edge count
  uint16_t errors;   // invalid transitions (wraps)
};

// kQuadStep[(prev << 2) | next]: +1, -1, 0 (no change), 2 (invalid: both changed)
static const int8_t kQuadInvalid = 2;
static const int8_t kQuadStep[16] = {
    0, +1, -1, kQuadInvalid,   // prev 0: A=0 B=0
    -1, 0, kQuadInvalid, +1,   // prev 1: A=1 B=0
    +1, kQuadInvalid, 0, -1,   // prev 2: A=0 B=1
    kQuadInvalid, -1, +1, 0,   // prev 3: A=1 B=1
};

inline uint8_t quad_state(uint8_t a, uint8_t b) { return (uint8_t)(((b ? 1 : 0) << 1) | (a ? 1 : 0)); }

inline void quad_reset(volatile QuadDecoder& d, uint8_t state) {
  d.index = (uint8_t)(state << 2);
  d.count = 0;
  d.errors = 0;
}

// Called from the interrupt handler with the state just read. Inlined into the handler: a
// call would make it save every call-clobbered register.
inline __attribute__((always_inline)) void quad_update(volatile QuadDecoder& d, uint8_t state) {
  int8_t step = kQuadStep[d.index | state];
  if (step == kQuadInvalid) {
    d.errors = d.errors + 1;
  } else if (step != 0) {
    d.count = d.count + step;
  }
  d.index = (uint8_t)(state << 2);
}
