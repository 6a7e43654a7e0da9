# Mega 2560 firmware build over Debian's Arduino AVR core (arduino-core-avr + gcc-avr).
#
#   make                 firmware ELF + HEX in build/, prints avr-size
#   make host-test       g++ unit tests of the firmware logic against the host shim, and runs them
#   make harness         the simavr processor-in-the-loop harness (build/pil_harness)
#   make flash PORT=/dev/ttyACM0   write the HEX with avrdude (Mega's stk500v2 bootloader)
#   make fuse-bod ISP=usbasp [ISP_PORT=usb]   brown-out detector at 4.3 V (extended fuse 0xFC);
#                        needs an ISP programmer on the ICSP header (the bootloader cannot write fuses)
#
# Variables: CORE (Arduino AVR core), BUILD (output folder), PORT, BAUD (upload speed), ISP, ISP_PORT,
# EXTRA_DEFS (test-only builds, e.g. BUILD=build/hang EXTRA_DEFS=-DCLMR_TEST_HANG: see app.cpp).

CORE ?= /usr/share/arduino/hardware/arduino/avr
BUILD ?= build
PORT ?= /dev/ttyACM0
ISP ?= usbasp
ISP_PORT ?= usb
EFUSE_BOD_4V3 := 0xFC
SKETCH := clmr_firmware
SRC := $(SKETCH)/src

CC := avr-gcc
CXX := avr-g++
AR := avr-gcc-ar
OBJCOPY := avr-objcopy
SIZE := avr-size

BUILD_ID := $(shell git rev-parse --short=8 HEAD 2>/dev/null || echo 0)
# rewritten only when the commit changes, so that the objects that embed it are rebuilt then
BUILD_ID_FILE := $(BUILD)/build_id
$(shell mkdir -p $(BUILD) && (echo $(BUILD_ID) | cmp -s - $(BUILD_ID_FILE) || echo $(BUILD_ID) > $(BUILD_ID_FILE)))
MCU_FLAGS := -mmcu=atmega2560 -DF_CPU=16000000L -DARDUINO=10819 -DARDUINO_AVR_MEGA2560 -DARDUINO_ARCH_AVR
OPT := -Os -flto -ffunction-sections -fdata-sections
INCLUDES := -I$(CORE)/cores/arduino -I$(CORE)/variants/mega
# DECIMAL_DIG: core 1.8.7's WString.cpp with gcc-avr 5.4
EXTRA_DEFS ?=
COMMON := $(MCU_FLAGS) $(OPT) $(INCLUDES) -DDECIMAL_DIG=__DECIMAL_DIG__ -DCLMR_BUILD_ID=0x$(BUILD_ID)UL $(EXTRA_DEFS)
CFLAGS := $(COMMON) -std=gnu11
CXXFLAGS := $(COMMON) -std=gnu++11 -fno-exceptions -fno-threadsafe-statics -fno-rtti
WARN := -Wall -Wextra -Werror
LDFLAGS := -mmcu=atmega2560 -Os -flto -fuse-linker-plugin -Wl,--gc-sections

CORE_SRCS := $(wildcard $(CORE)/cores/arduino/*.c $(CORE)/cores/arduino/*.cpp $(CORE)/cores/arduino/*.S)
CORE_OBJS := $(patsubst $(CORE)/cores/arduino/%,$(BUILD)/core/%.o,$(CORE_SRCS))
FW_SRCS := $(wildcard $(SRC)/*.cpp $(SRC)/protocol/*.cpp)
FW_OBJS := $(patsubst %,$(BUILD)/fw/%.o,$(FW_SRCS)) $(BUILD)/fw/$(SKETCH).ino.o
FW_HDRS := $(wildcard $(SRC)/*.h $(SRC)/protocol/*.h)
ELF := $(BUILD)/$(SKETCH).elf
HEX := $(BUILD)/$(SKETCH).hex

.PHONY: all size host-test harness flash fuse-bod clean
all: $(HEX) size

$(BUILD)/core/%.c.o: $(CORE)/cores/arduino/%.c
	@mkdir -p $(@D)
	$(CC) $(CFLAGS) -c $< -o $@
$(BUILD)/core/%.cpp.o: $(CORE)/cores/arduino/%.cpp
	@mkdir -p $(@D)
	$(CXX) $(CXXFLAGS) -c $< -o $@
$(BUILD)/core/%.S.o: $(CORE)/cores/arduino/%.S
	@mkdir -p $(@D)
	$(CC) $(MCU_FLAGS) -x assembler-with-cpp $(INCLUDES) -c $< -o $@
# an archive, as the IDE links it: only the core objects the sketch needs are pulled in
$(BUILD)/core.a: $(CORE_OBJS)
	@rm -f $@
	$(AR) rcs $@ $^

$(BUILD)/fw/%.cpp.o: %.cpp $(FW_HDRS) $(BUILD_ID_FILE)
	@mkdir -p $(@D)
	$(CXX) $(CXXFLAGS) $(WARN) -c $< -o $@
$(BUILD)/fw/$(SKETCH).ino.o: $(SKETCH)/$(SKETCH).ino $(FW_HDRS) $(BUILD_ID_FILE)
	@mkdir -p $(@D)
	$(CXX) $(CXXFLAGS) $(WARN) -x c++ -c $< -o $@

$(ELF): $(FW_OBJS) $(BUILD)/core.a
	$(CC) $(LDFLAGS) -o $@ $(FW_OBJS) $(BUILD)/core.a -lm
$(HEX): $(ELF)
	$(OBJCOPY) -O ihex -R .eeprom $< $@

size: $(ELF)
	$(SIZE) -C --mcu=atmega2560 $(ELF)

# ---- host unit tests: the logic units (not the *_avr.cpp drivers, not the loop) + the shim ----
HOST_CXX ?= g++
HOST_TESTS := ../tests/firmware/host
HOST_SRCS := $(filter-out $(SRC)/%_avr.cpp $(SRC)/firmware.cpp,$(wildcard $(SRC)/*.cpp)) $(wildcard $(HOST_TESTS)/*.cpp)
HOST_BIN := $(BUILD)/host/firmware_tests
$(HOST_BIN): $(HOST_SRCS) $(FW_HDRS) $(wildcard $(HOST_TESTS)/*.h)
	@mkdir -p $(@D)
	$(HOST_CXX) -std=c++11 -O1 -g -Wall -Wextra -Werror -fsanitize=address,undefined \
	  -DCLMR_BUILD_ID=0x$(BUILD_ID)UL -I$(SRC) -I$(HOST_TESTS) $(HOST_SRCS) -o $@
host-test: $(HOST_BIN)
	./$(HOST_BIN)

# ---- simavr harness ----
HARNESS := $(BUILD)/pil_harness
$(HARNESS): harness/pil_harness.c $(SRC)/pins.h $(SRC)/imu_regs.h
	@mkdir -p $(@D)
	gcc -std=gnu11 -O2 -Wall -Wextra -Werror $$(pkg-config --cflags simavr simavrparts) $< -o $@ \
	  $$(pkg-config --libs simavr simavrparts) -lelf -lpthread -lutil
harness: $(HARNESS)

flash: $(HEX)
	avrdude -p atmega2560 -c wiring -P $(PORT) -b 115200 -D -U flash:w:$(HEX):i

# BODLEVEL = 100: reset below 4.3 V (the Mega ships with 0xFD, 2.7 V: out of spec at 16 MHz);
# prints the fuses before and after
fuse-bod:
	avrdude -p atmega2560 -c $(ISP) -P $(ISP_PORT) -U efuse:r:-:h
	avrdude -p atmega2560 -c $(ISP) -P $(ISP_PORT) -U efuse:w:$(EFUSE_BOD_4V3):m -U efuse:r:-:h

clean:
	rm -rf $(BUILD)
