"""``labctl devices``: list the cameras, thermal cameras, DRM outputs, framebuffers and I2C
buses this machine has, with their modes. Read-only: nothing is streamed, lit or written."""

from __future__ import annotations

import argparse
import json

ORDER = 60


def register(subparsers) -> None:
    p = subparsers.add_parser("devices", help="list the cameras, projector outputs and I2C buses this machine has",
                              description=__doc__)
    p.add_argument("--json", action="store_true", help="print the inventory as JSON")
    # A fake sysfs/dev tree for tests and for inspecting a copied tree; not for operators.
    p.add_argument("--root", default="/", help=argparse.SUPPRESS)
    p.set_defaults(handler=run)


def _section(title: str, rows: list[str]) -> list[str]:
    return [f"{title}:"] + [f"  {r}" for r in rows] if rows else []


def format_inventory(inv) -> str:
    if inv.empty:
        return ("No cameras, thermal cameras, DRM outputs, framebuffers or I2C buses found"
                + ("" if inv.root == "/" else f" under {inv.root}") + ".")

    def camera(c) -> list[str]:
        ident = " ".join(x for x in (f'"{c.name}"' if c.name else "", f"usb {c.usb_id}" if c.usb_id else "",
                                     f"bus {c.usb_bus}" if c.usb_bus is not None else "") if x)
        lines = [f"{c.device}  {ident}".rstrip()]
        if c.modes_error:
            lines.append(f"    modes: unavailable: {c.modes_error}")
        lines += [f"    {m}" for m in c.modes] or ([] if c.modes_error else ["    modes: none reported"])
        return lines

    out: list[str] = []
    out += _section("Cameras (V4L2)", [line for c in inv.cameras for line in camera(c)])
    out += _section("Thermal cameras (PureThermal, USB 1e4e:0100)",
                    [line for c in inv.thermal_cameras for line in camera(c)])
    out += _section("DRM outputs", [f"{o.card} {o.connector}  {o.status or '?'}"
                                    + (f"  driver {o.driver}" if o.driver else "")
                                    + (f"  modes: {' '.join(o.modes)}" if o.modes else "") for o in inv.drm_outputs])
    out += _section("Framebuffers", [f"{f.device}  {f.name or ''}  {f.virtual_size or '?'} "
                                     f"{f.bits_per_pixel or '?'} bpp" for f in inv.framebuffers])
    out += _section("I2C buses", [f"{b.device}  {b.name or ''}".rstrip() for b in inv.i2c_buses])
    return "\n".join(out)


def run(args) -> int:
    import os

    from hardware.discovery import discover
    from labctl.errors import UsageError

    if not os.path.isdir(args.root):
        raise UsageError(f"labctl devices: --root {args.root!r} is not a directory")
    inv = discover(args.root)
    if args.json:
        print(json.dumps(inv.to_dict(), indent=2))
    else:
        print(format_inventory(inv))
    return 0
