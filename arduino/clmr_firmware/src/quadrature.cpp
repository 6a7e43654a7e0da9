#include "quadrature.h"

extern "C" const int8_t kQuadStep[16] = {
    0, +1, -1, kQuadInvalid,   // prev 0: A=0 B=0
    -1, 0, kQuadInvalid, +1,   // prev 1: A=1 B=0
    +1, kQuadInvalid, 0, -1,   // prev 2: A=0 B=1
    kQuadInvalid, -1, +1, 0,   // prev 3: A=1 B=1
};
