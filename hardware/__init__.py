"""Drivers for the rig's real devices: cameras over V4L2, the DMD projector's image output
(DRM/KMS, fbdev) and its DLPC347x controller over I2C.

Protocol encodings (DLPC347x commands, Lepton telemetry, kernel ioctl structures) are pure
functions tested byte for byte; the transports (OpenCV capture objects, i2c-dev, DRM and
fbdev file descriptors) are injected, so every driver runs against faithful fakes in the
tests. ``hardware.rig`` builds the devices a rig file asks for; ``hardware.discovery`` lists
the devices a machine has. See ``docs/hardware.md`` for what was verified on real devices.
"""
