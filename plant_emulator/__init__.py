"""Plant emulator: the vehicle, tire, actuators, road and scenarios that abs-hil brakes."""
