# Metronome firmware (ATmega328P, 16 MHz, avr-libc, no Arduino core) and its simavr harness.
#
#   make                         build/metronome.elf and .hex, then print flash/RAM use
#   make START_US=4294960000     counter starts 7.3 s before the 32-bit wrap (for tests)
#   make BUILD=/tmp/fw ...       build somewhere else (the tests do)
#   make harness                 build/simavr-harness (needs libsimavr-dev, libelf-dev)
#   make flash PORT=/dev/ttyACM0 upload with avrdude through the Uno/Nano bootloader
MCU ?= atmega328p
F_CPU ?= 16000000UL
START_US ?= 0
FW_VERSION ?= avr-1.2
BUILD ?= build
PORT ?= /dev/ttyACM0
AVRDUDE_PROGRAMMER ?= arduino
AVRDUDE_BAUD ?= 115200

CC := avr-gcc
OBJCOPY := avr-objcopy
SIZE := avr-size
HOSTCC ?= cc

CFLAGS := -mmcu=$(MCU) -DF_CPU=$(F_CPU) -DSTART_US=$(START_US)UL -DFW_VERSION='"$(FW_VERSION)"' \
          -std=gnu11 -Os -Wall -Wextra -Werror -ffunction-sections -fdata-sections
LDFLAGS := -mmcu=$(MCU) -Wl,--gc-sections
SRCS := main.c clock.c beats.c trigger.c click.c uart.c protocol.c
OBJS := $(SRCS:%.c=$(BUILD)/%.o)
HARNESS_SRC := ../simavr/harness.c
HARNESS_LIBS := -lsimavr -lelf -lutil

.PHONY: all size harness flash clean FORCE

all: $(BUILD)/metronome.hex size

# Rebuild when a build option changes (START_US, FW_VERSION, ...), not only when a file does.
$(BUILD)/options: FORCE
	@mkdir -p $(BUILD)
	@echo '$(CFLAGS)' | cmp -s - $@ || echo '$(CFLAGS)' > $@

$(BUILD)/%.o: %.c *.h $(BUILD)/options
	$(CC) $(CFLAGS) -c $< -o $@

$(BUILD)/metronome.elf: $(OBJS)
	$(CC) $(LDFLAGS) $(OBJS) -o $@

$(BUILD)/metronome.hex: $(BUILD)/metronome.elf
	$(OBJCOPY) -O ihex -R .eeprom $< $@

size: $(BUILD)/metronome.elf
	@$(SIZE) --format=avr --mcu=$(MCU) $< | grep -E '^(Program|Data):'

harness: $(BUILD)/simavr-harness

$(BUILD)/simavr-harness: $(HARNESS_SRC)
	@mkdir -p $(BUILD)
	$(HOSTCC) -std=gnu11 -O2 -Wall -Wextra -I/usr/include/simavr \
	    $< -o $@ $(HARNESS_LIBS)

flash: $(BUILD)/metronome.hex
	avrdude -p $(MCU) -c $(AVRDUDE_PROGRAMMER) -P $(PORT) -b $(AVRDUDE_BAUD) -D -U flash:w:$<:i

clean:
	rm -rf $(BUILD)
