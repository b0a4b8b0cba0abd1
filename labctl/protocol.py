"""Experiment protocols: what to do to the arch, read and validated from YAML.

A protocol file says which boundary conditions the rig has, which stimulation profile(s) to
use, the amplitude programme alpha(t) (see :mod:`labctl.program`), the safety limits, the
controller settings and what to record. Every field is validated on load; an error names
the file, the field and the value. Example (``examples/protocols/central70_hysteresis.yaml``):

    protocol: central-70-hysteresis
    bc: clamped
    eps: 0.012
    profiles:
      - {name: rect, width: 0.7}
    program:
      - {hold: 5}
      - {ramp_to: 3.5, rate: 0.02, until: snap-down}
      - {hold: 5}
      - {ramp_to: -3.5, rate: 0.02, until: snap-up}
      - {hold: 5}
    limits: {max_temp_c: 85, max_on_time_s: 600}
    control: {controller: bang-bang, hysteresis_k: 0.1}
    recording: {frames: true}

Profiles are kept as :class:`ProfileSpec` (a name and its parameters), turned into a function
p(s) by :func:`labctl.profiles.resolve` when the arrays at the stations are made.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from labctl.bc import BC
from labctl.config import Section, load_yaml
from labctl.profiles import NAMES, profile_label
from labctl.program import Program, State, parse_program
from labctl.recording.schema import COMPRESSIONS, DEFAULT_FRAME_COMPRESSION

BC_NAMES = tuple(b.value for b in BC)
CONTROLLERS = ("bang-bang",)



@dataclass(frozen=True)
class ProfileSpec:
    """One stimulation profile as the protocol names it.

    name: one of :data:`labctl.profiles.NAMES`. params: its parameters (``width``, ``offset`` for rect).
    file: samples of p(s) for name "file" (YAML or CSV), resolved against the protocol's folder.
    mirrored: use p(-s). inverted: use 1 - p (the complementary pattern: on clamped ends it
    acts as -p, e.g. the "mirrored" mode-0 pattern of the continuous-switching programme).
    field: where it stands in the file (for messages).
    """

    name: str
    params: dict[str, float] = field(default_factory=dict)
    file: Path | None = None
    mirrored: bool = False
    inverted: bool = False
    field: str = ""

    @property
    def label(self) -> str:
        """The profile's name, as :func:`labctl.profiles.resolve` names it."""
        return profile_label(self.name, self.params, self.file, self.mirrored, self.inverted)


@dataclass(frozen=True)
class Limits:
    """Safety limits, evaluated every tick.

    max_temp_c: over-temperature anywhere on the strip -> projector dark, C.
    max_on_time_s: longest time any station may stay illuminated without a break, s.
    max_run_s: the run is aborted after this long (None: programme duration + margin).
    ffc_hold_s: through a flat-field correction the thermal camera announced, the decisions
        of the last cycle are shown again for at most this long, with the over-temperature
        interlock on a conservative prediction (labctl.pipeline.PipelineSettings.ffc_hold_s,
        docs/loop.md "Through the flat-field correction"), s; 0: dark through every FFC.
    """

    max_temp_c: float = 85.0
    max_on_time_s: float = 600.0
    max_run_s: float | None = None
    ffc_hold_s: float = 3.0


@dataclass(frozen=True)
class ControlSpec:
    """Controller and mask settings.

    controller: "bang-bang". hysteresis_k: full width of the on/off band around T*, K
    (0: plain bang-bang). mask_margin_mm: how far the lit band extends beyond the strip's
    apparent width on each side, mm. clamp_keepout_mm: stations this close to a clamp are
    never lit, mm (measured along the strip). power: the projector level of a lit station as
    a fraction of full power (the image value is round(255 power)); below 1 it slows the
    heating so the loop's one-to-two-tick sensing delay overshoots the target less.
    mirror: decide mirror-image stations together (labctl.control.BangBang.mirror).
    clamp_power, clamp_zone_mm: stations within clamp_zone_mm of a clamp are lit at
    max(power, clamp_power) instead (fraction of full power): the clamps are a heat sink that holds
    the strip's last millimetres near their temperature, and light at the centre's level
    leaves those stations short of their target where a clamped arch's shape is most
    sensitive to kbar (docs/loop.md). end_zones: "open-loop" lights the stations next to the
    clamps that thermal sampling cannot measure (the last ~1 mm, where the band meets the
    clamp) as their nearest measured neighbour is lit; "dark" never lights them.
    switch_spread_k: full width of fixed per-station offsets of the switching thresholds, K
    (labctl.control.BangBang.spread_k: spreads the stations' switching phases; 0: none).
    mode0_trim_s: with hold_mode0, the time constant (s) of an integral trim of the target's
    mode-0 content on the content the rig is measured to realise (labctl.targets.trim_mode0:
    it takes up what the hold's model misses, e.g. stations that full "on" leaves short of
    their target); 0: no trim.
    """

    controller: str = "bang-bang"
    hysteresis_k: float = 0.0
    mask_margin_mm: float = 0.15
    clamp_keepout_mm: float = 1.0
    power: float = 1.0
    mirror: bool = False
    clamp_power: float = 0.7
    clamp_zone_mm: float = 3.0
    end_zones: str = "open-loop"
    hold_mode0: bool = False
    switch_spread_k: float = 0.0
    mode0_trim_s: float = 0.0


@dataclass(frozen=True)
class TargetSpec:
    """How kbar*(s, t) = base + alpha p(s) is placed inside the reachable range.

    base: "auto" (least heating that keeps the target reachable, chosen every tick) or a
        fixed kbar offset in 1/L. affine: for clamped ends also use the linear part a + b s,
        which does not deform the arch in the shallow limit, to reduce heating.
    headroom_k: the hottest target temperature is limits.max_temp_c minus this, K, so that
        holding a target never trips the over-temperature interlock.
    """

    base: str | float = "auto"
    affine: bool = False
    headroom_k: float = 5.0


@dataclass(frozen=True)
class RecordingSpec:
    """What the session file keeps: frames (every visible/thermal frame the loop used),
    high_rate_visible_fps (an extra visible stream; None for none), compression filter."""

    frames: bool = True
    high_rate_visible_fps: float | None = None
    compression: str = DEFAULT_FRAME_COMPRESSION


@dataclass(frozen=True)
class Protocol:
    """A validated protocol. ``text`` is the file as read (recorded with the session)."""

    name: str
    description: str
    bc: str
    eps: float
    profiles: tuple[ProfileSpec, ...]
    program: Program
    limits: Limits
    control: ControlSpec
    target: TargetSpec
    recording: RecordingSpec
    source: str | None = None
    text: str = ""

    @property
    def duration_s(self) -> float:
        return self.program.duration_s


def load_protocol(path: str | Path) -> Protocol:
    """Read and validate a protocol file; ConfigError naming file, field and value."""
    sec = load_yaml(path, what="protocol")
    return dataclasses.replace(parse_protocol(sec), text=sec.text)  # the text load_yaml read (UTF-8 checked)


def parse_protocol(sec: Section) -> Protocol:
    """Validate an already-loaded protocol mapping."""
    name = sec.string("protocol", default=Path(sec.file).stem if sec.file else "protocol")
    description = sec.raw("description", "")
    if not isinstance(description, str):
        raise sec.error("description", description, "must be text")
    bc = sec.choice("bc", BC_NAMES, default="clamped")
    eps = sec.number("eps", min=0.0, max=0.5, min_inclusive=False, default=0.012)

    profiles = tuple(_parse_profile(p) for p in sec.sections("profiles", min_length=1))
    initial_alpha = sec.number("initial_alpha", default=0.0)
    initial = State(initial_alpha, tuple(1.0 if k == 0 else 0.0 for k in range(len(profiles))))
    program = parse_program(sec, "program", len(profiles), initial)

    lim = sec.section("limits")
    limits = Limits(
        max_temp_c=lim.number("max_temp_c", default=Limits.max_temp_c, min=20.0, max=200.0),
        max_on_time_s=lim.number("max_on_time_s", default=Limits.max_on_time_s, min=0.0, min_inclusive=False),
        max_run_s=lim.number("max_run_s", min=0.0, min_inclusive=False) if lim.has("max_run_s") else None,
        ffc_hold_s=lim.number("ffc_hold_s", default=Limits.ffc_hold_s, min=0.0, max=10.0),
    )
    lim.reject_unknown()

    ctl = sec.section("control")
    control = ControlSpec(
        controller=ctl.choice("controller", CONTROLLERS, default=ControlSpec.controller),
        hysteresis_k=ctl.number("hysteresis_k", default=ControlSpec.hysteresis_k, min=0.0, max=20.0),
        mask_margin_mm=ctl.number("mask_margin_mm", default=ControlSpec.mask_margin_mm, min=0.0, max=5.0),
        clamp_keepout_mm=ctl.number("clamp_keepout_mm", default=ControlSpec.clamp_keepout_mm, min=0.0, max=10.0),
        power=ctl.number("power", default=ControlSpec.power, min=1.0 / 255, max=1.0),
        mirror=ctl.boolean("mirror", default=ControlSpec.mirror),
        clamp_power=ctl.number("clamp_power", default=ControlSpec.clamp_power, min=1.0 / 255, max=1.0),
        clamp_zone_mm=ctl.number("clamp_zone_mm", default=ControlSpec.clamp_zone_mm, min=0.0, max=20.0),
        end_zones=ctl.choice("end_zones", ("open-loop", "dark"), default=ControlSpec.end_zones),
        hold_mode0=ctl.boolean("hold_mode0", default=ControlSpec.hold_mode0),
        switch_spread_k=ctl.number("switch_spread_k", default=ControlSpec.switch_spread_k, min=0.0, max=20.0),
        mode0_trim_s=ctl.number("mode0_trim_s", default=ControlSpec.mode0_trim_s, min=0.0, max=3600.0),
    )
    if control.mode0_trim_s and not control.hold_mode0:
        raise ctl.error("mode0_trim_s", control.mode0_trim_s, "the mode-0 trim needs hold_mode0: true")
    if control.hold_mode0 and bc != "clamped":
        raise ctl.error("hold_mode0", True, "the clamp zone model holds the mode-0 content of clamped ends only")
    ctl.reject_unknown()

    tgt = sec.section("target")
    base_raw = tgt.raw("base", "auto")
    if base_raw != "auto":
        base_raw = tgt.number("base")
    affine = tgt.boolean("affine", default=False)
    if affine and bc != "clamped":
        raise tgt.error("affine", affine, "the affine part only leaves the arch undeformed for clamped ends")
    headroom = tgt.number("headroom_k", default=TargetSpec.headroom_k, min=0.0, max=50.0)
    target = TargetSpec(base=base_raw, affine=affine, headroom_k=headroom)
    tgt.reject_unknown()

    rec = sec.section("recording")
    fps = rec.number("high_rate_visible_fps", min=0.0, max=1000.0, min_inclusive=False) \
        if rec.has("high_rate_visible_fps") and rec.raw("high_rate_visible_fps") is not None else None
    recording = RecordingSpec(
        frames=rec.boolean("frames", default=True),
        high_rate_visible_fps=fps,
        compression=rec.choice("compression", tuple(COMPRESSIONS), default=DEFAULT_FRAME_COMPRESSION),
    )
    rec.reject_unknown()
    sec.reject_unknown()
    return Protocol(name, description, bc, eps, profiles, program, limits, control, target, recording,
                    source=sec.file)


def _parse_profile(sec: Section) -> ProfileSpec:
    name = sec.choice("name", NAMES)
    params: dict[str, float] = {}
    file = None
    if name == "rect":
        params["width"] = sec.number("width", min=0.0, max=1.0, min_inclusive=False)
        params["offset"] = sec.number("offset", default=0.0, min=-0.5, max=0.5)
    if name == "file":
        file = sec.path_value("path")
    mirrored = sec.boolean("mirrored", default=False)
    inverted = sec.boolean("inverted", default=False)
    sec.reject_unknown()
    return ProfileSpec(name, params, file, mirrored, inverted, sec.path)


def describe(protocol: Protocol) -> list[str]:
    """The programme as lines a person reads before a run (used by ``--dry-run``)."""
    lines = [f"protocol {protocol.name}: bc {protocol.bc}, eps {protocol.eps:g}",
             "profiles: " + ", ".join(f"[{k}] {p.label}" for k, p in enumerate(protocol.profiles))]
    for t0, t1, start, end, seg in protocol.program.timeline():
        what = {
            "hold": "hold",
            "step": f"step to alpha {end.alpha_per_L:+.3f}/L",
            "ramp": f"ramp alpha {start.alpha_per_L:+.3f} -> {end.alpha_per_L:+.3f}/L",
            "morph": "morph weights " + _fmt_w(start.weights) + " -> " + _fmt_w(end.weights),
        }[seg.kind]
        until = f" (or until {seg.until})" if seg.until else ""
        lines.append(f"  {t0:8.1f} - {t1:8.1f} s  {what}{until}")
    lo, hi = protocol.program.alpha_range()
    lines.append(f"duration {protocol.duration_s:.1f} s (at most); alpha range [{lo:+.3f}, {hi:+.3f}]/L")
    return lines


def _fmt_w(w: tuple[float, ...]) -> str:
    return "(" + ", ".join(f"{x:.2f}" for x in w) + ")"
