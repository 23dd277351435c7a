"""abs-hil: ABS controller development and test over CAN."""

__version__ = "0.1.0"
