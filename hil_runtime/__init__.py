"""hil-runtime: a hardware-in-the-loop runtime for electro-pneumatic actuators on CAN."""

__version__ = "0.1.0"
