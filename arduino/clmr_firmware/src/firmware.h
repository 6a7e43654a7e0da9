// The sketch's two entry points. The .ino includes only this header: the Arduino core's
// <avr/io.h> defines register names as macros (PING is port G's input register), which must
// not meet the protocol header's enumerators in one translation unit.
#pragma once

void firmware_setup();
void firmware_loop();
