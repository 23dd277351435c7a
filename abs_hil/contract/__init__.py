"""The bus contract: the DBC (shipped as package data), AUTOSAR E2E profile 2, the message
types the controllers exchange (``Measurement``, ``BrakeCommand``), the sensor-cycle
assembler and the bus load. Above the core; the controllers and the nodes build on it."""
