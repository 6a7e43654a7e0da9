// The sketch's two entry points. The .ino includes only this header, so that the Arduino
// core's <avr/io.h> (register names as macros: PINA, PING, ...) never meets the protocol
// header's names in one translation unit.
#pragma once

void firmware_setup();
void firmware_loop();
