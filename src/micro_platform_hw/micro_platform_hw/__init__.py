"""Hardware bridge node (piezo DAC volts out, linear scale counts in), its drivers and a device
emulator for the micro positioning platform."""
