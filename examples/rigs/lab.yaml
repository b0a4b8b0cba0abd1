# The lab bench's real rig: a UVC mono camera for the shape, a FLIR Lepton 3.5 on a
# PureThermal board for the temperature, a DLPC3478 light engine on HDMI + I2C for the heat.
# Check what this machine sees first:  labctl devices
# Fields and defaults: docs/hardware.md ("Rig file"). Relative paths in a rig file (scene,
# calibration.dir) are relative to this file's folder, not to where labctl is started.
rig: lab-bench-1
backend: hardware            # or: sim (then `scene: path.yaml`)
devices:
  visible:
    driver: v4l2
    device: /dev/video0
    fourcc: GREY               # GREY, Y16, YUYV or MJPG; read back and checked at open
    width: 1920
    height: 1080
    fps: 50
  thermal:
    driver: purethermal        # Y16 160x120 (+2 telemetry rows), T = (v - 27315) / 100
    device: /dev/video2
    telemetry: footer          # footer (PureThermal default), header, or off; with telemetry every
                               # frame must say TLinear on at resolution_k (default 0.01 K)
  projector:
    output: {kind: kms, card: /dev/dri/card0, connector: HDMI-A-1, width: 1920, height: 1080, refresh_hz: 60}
    control: {bus: /dev/i2c-1, address: 0x1B}
    led_current: [0, 0, 1000]  # 10-bit DAC codes R, G, B, 0..1023 (not mA); LEDs with code 0 stay off
strip: {length_mm: 40.0, thickness_mm: 0.6, width_mm: 3.5, eps: 0.012}
ambient_c: 22.0
# examples/rigs/calibration/ (beside this file); `labctl calibrate all --rig examples/rigs/lab.yaml
# --card CARD.yaml` (the dot card's layout: docs/calibration.md)
# writes it there (calibrate's --out defaults to this dir; an --out DIR is relative to the shell's folder)
calibration: {dir: calibration/}
