//! Hardware driver for the pneumatic arm: Modbus RTU valve bus, UDP tracker, safety supervisor, emulated device.
