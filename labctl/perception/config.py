"""Settings of the perception stages (track, shape, thermal sampling, kbar reconstruction).

Every setting has a documented default chosen for the lab's rig (PHYSICS.md section 1,
HARDWARE.md: a 1920 x 1080 visible camera at ~40 px/mm, a 160 x 120 Lepton at ~3.5 px/mm, a
0.6 mm strip seen side-on). Lengths in pixels are in the pixels of the camera the stage
works on (visible px for tracking, thermal px for sampling); lengths along the strip in L.

Each dataclass validates itself (ValueError naming the field and the value) and can be read
from a YAML mapping with :func:`perception_config_from_section` (ConfigError naming the file,
the field and the value), e.g. a rig file's ``perception:`` block::

    perception:
      tracking: {n_stations: 201, refine_passes: 2}
      thermal: {drift_limit_px: 0.75}
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from labctl.config import Section

__all__ = [
    "TrackingConfig",
    "ShapeConfig",
    "ThermalConfig",
    "ReconstructConfig",
    "PerceptionConfig",
    "perception_config_from_section",
]

POLARITIES = ("auto", "dark", "bright")
OUT_OF_RANGE_POLICIES = ("invalid", "clamp")
MIXINGS = ("radiance", "temperature")
BACKGROUND_MODELS = ("quadratic", "linear")


def _positive(obj: Any, *names: str) -> None:
    for name in names:
        v = getattr(obj, name)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f"{type(obj).__name__}.{name}: must be finite and > 0, got {v!r}")


def _non_negative(obj: Any, *names: str) -> None:
    for name in names:
        v = getattr(obj, name)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            raise ValueError(f"{type(obj).__name__}.{name}: must be finite and >= 0, got {v!r}")


def _fraction(obj: Any, *names: str) -> None:
    for name in names:
        v = getattr(obj, name)
        if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
            raise ValueError(f"{type(obj).__name__}.{name}: must be in [0, 1], got {v!r}")


def _integer(obj: Any, name: str, lo: int, hi: int | None = None) -> None:
    v = getattr(obj, name)
    if isinstance(v, bool) or int(v) != v or v < lo or (hi is not None and v > hi):
        bound = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise ValueError(f"{type(obj).__name__}.{name}: must be a whole number {bound}, got {v!r}")
    object.__setattr__(obj, name, int(v))


@dataclass(frozen=True)
class TrackingConfig:
    """Tracking the strip in the visible frame (stage 2).

    n_stations: material stations S_j, evenly spaced in arc length from the left clamp,
        ends included (201: 0.2 mm = ~8 px apart on the lab's rig).
    refine_passes: largest number of edge-measurement passes per frame; each pass
        re-centres the profiles on the previous pass's curve and re-aims them along its
        normals. converge_px, converge_rad: passes stop once no measured centre moved by
        more than converge_px from where its profile was centred and no normal turned by
        more than converge_rad (the edge positions do not depend on where in its window the
        band sits, and a profile crossing the band a little obliquely gives the same
        midpoint), so quasi-static frames take one pass.
    lines_per_profile: parallel sample lines along the tangent averaged into one profile
        across the strip (noise falls as 1/sqrt of it). line_spacing_px: their spacing.
    search_px: how far (along the normal) the strip may have moved since the previous track;
        beyond it the follow fails and the frame is re-acquired (a snap: ~100 px in a tick;
        quasi-static driving: well under 1 px per tick at 9 Hz).
    edge_window_px: half-length of the search for each edge around its predicted position
        once the strip's centre is found (absorbs width changes and perspective).
    polarity: "dark" (strip darker than its surroundings, the rig's backdrop), "bright", or
        "auto" (decided every frame from the profiles: the stronger of the two).
    smooth_profiles: differentiate the profiles through a 1 px binomial smoothing (a
        near-matched filter for the camera's ~1 px blur: half the edge noise; off: plain
        central differences).
    width_tolerance: relative tolerance on the band's apparent width (measured edge distance
        against the geometry's band width at the local scale); outside it a station is invalid.
    min_edge_snr: smallest edge step height / profile noise for an edge to count.
    max_edge_asymmetry: largest ratio of the two edges' step heights (an occluder or clutter
        on one side makes them unequal).
    max_edge_spread_px: largest equivalent width of an edge (sqrt(2 pi) x the fitted Gaussian
        sigma of the edge's derivative; ~4.5 px for a 1 px PSF with smooth_profiles): blurrier
        edges (motion blur
        during a snap, defocus) make the station invalid ("motion-blur").
    outlier_px, outlier_mad: a station whose centre leaves the smooth curve through its
        neighbours by more than outlier_px and outlier_mad robust sigmas is invalid.
    min_valid_fraction: below this fraction of measured stations the strip is "lost" (a
        follow then re-acquires in the same call).
    clamp_margin_mm: stations whose world x is within this distance of a clamp face are not
        measured (the clamp's own edge sits in their profiles); the clamp points themselves
        are known from the rig and anchor the curve.
    clamp_tangent: the strip leaves the clamps tangent to the clamp line (flat clamps); used
        as the end tangents of the curve.
    max_gap_L: a stretch without measured points longer than this (in L) is a gap in the
        curve (its stations are invalid, flag "gap" or "occluded"). Independently, only a
        single unmeasured station between measured neighbours stays valid (interpolated).
    clamp_bridge_L: an unmeasured stretch next to a clamp (occluded by it) up to this long
        (in L) is bridged from the clamp's position and tangent for the arc-length count;
        longer ones, and any unmeasured stretch elsewhere, are not counted across: stations
        are then placed at the nominal arc length from the clamp on their side, and those in
        the unseen stretch are invalid.
    acquire_*: acquisition (no prior): the frame is rectified onto a world grid between the
        clamps (columns acquire_columns, rows every acquire_step_mm up to
        +-acquire_max_height_L x L from the clamp line), filtered across the band, and the
        strip is the best path from clamp to clamp with slope <= acquire_max_slope (a graph
        over x: any arch shape up to ~60 degrees). Columns whose response is below
        acquire_min_snr noise sigmas do not seed the curve. acquire_search_px: search range of
        the first refinement after acquisition.
    """

    n_stations: int = 201
    refine_passes: int = 3
    converge_px: float = 4.0
    converge_rad: float = 0.03
    lines_per_profile: int = 3
    smooth_profiles: bool = True
    line_spacing_px: float = 1.5
    search_px: float = 10.0
    edge_window_px: float = 4.0
    polarity: str = "auto"
    width_tolerance: float = 0.3
    min_edge_snr: float = 10.0
    max_edge_asymmetry: float = 3.0
    max_edge_spread_px: float = 6.0
    outlier_px: float = 0.5
    outlier_mad: float = 6.0
    min_valid_fraction: float = 0.3
    clamp_margin_mm: float = 0.15
    clamp_tangent: bool = True
    max_gap_L: float = 0.03
    clamp_bridge_L: float = 0.08
    acquire_columns: int = 161
    acquire_step_mm: float = 0.05
    acquire_max_height_L: float = 0.4
    acquire_max_slope: float = 1.8
    acquire_min_snr: float = 6.0
    acquire_search_px: float = 8.0

    def __post_init__(self) -> None:
        _integer(self, "n_stations", 5)
        _integer(self, "refine_passes", 1, 10)
        _integer(self, "lines_per_profile", 1, 15)
        _integer(self, "acquire_columns", 16)
        _positive(self, "converge_px", "converge_rad", "line_spacing_px", "search_px", "edge_window_px",
                  "width_tolerance", "min_edge_snr", "max_edge_spread_px", "outlier_px", "outlier_mad",
                  "acquire_step_mm", "acquire_max_height_L",
                  "acquire_max_slope", "acquire_min_snr", "acquire_search_px", "max_gap_L", "clamp_bridge_L")
        _non_negative(self, "clamp_margin_mm")
        _fraction(self, "min_valid_fraction")
        if not self.max_edge_asymmetry >= 1.0:
            raise ValueError(f"TrackingConfig.max_edge_asymmetry: must be >= 1, got {self.max_edge_asymmetry!r}")
        if self.polarity not in POLARITIES:
            raise ValueError(f"TrackingConfig.polarity: must be one of {', '.join(POLARITIES)}, got {self.polarity!r}")


@dataclass(frozen=True)
class ShapeConfig:
    """Shape measures from a track (stage 4, shape part).

    basis_size: clamped buckling modes (flat clamps, alternating symmetric/antisymmetric,
        mode 0 the symmetric arch) in which the tangent angle is decomposed.
    curvature_window_L, curvature_degree: local polynomial (Savitzky-Golay) fit of the
        centreline in arc length for tangent angle and curvature: window length in L and
        polynomial degree (>= 2). The window sets the curvature's resolution along the strip
        (a jump of curvature is seen as a ramp about this long). Degree 5 over 0.15 L keeps
        the bias on smooth arches below ~0.01/L up to eps = 0.15 (bench/perception.py).
    centre_window_L: window of the local quadratic fit of the height at s = 0.
    state_dead_band: the state is up (+1) / down (-1) when the symmetric mode's amplitude
        exceeds this fraction of the total amplitude sqrt(sum a_i^2), else 0 (uncertain).
    mid_snap_fraction: mid-snap when the antisymmetric modes carry more than this fraction
        of sum a_i^2 (a snap through the antisymmetric mode passes through such shapes; a
        resting arch is symmetric-dominated).
    min_valid_fraction: below this fraction of valid stations the measures are not computed
        (NaN, state 0, flag "too-few-stations").
    """

    basis_size: int = 8
    curvature_window_L: float = 0.15
    curvature_degree: int = 5
    centre_window_L: float = 0.1
    state_dead_band: float = 0.3
    mid_snap_fraction: float = 0.5
    min_valid_fraction: float = 0.5

    def __post_init__(self) -> None:
        _integer(self, "basis_size", 1, 60)
        _integer(self, "curvature_degree", 2, 6)
        _positive(self, "curvature_window_L", "centre_window_L")
        _fraction(self, "state_dead_band", "mid_snap_fraction", "min_valid_fraction")
        if self.curvature_window_L > 0.5 or self.centre_window_L > 0.5:
            raise ValueError("ShapeConfig: curvature_window_L and centre_window_L must be <= 0.5 (L)")


@dataclass(frozen=True)
class ThermalConfig:
    """Sampling temperature along the strip in the thermal frame (stage 3).

    mixing: how a pixel that sees strip and background forms its reading: "radiance" (a
        microbolometer: the temperature of the pixel's mean in-band radiance, as the Lepton
        in TLinear mode reports) or "temperature" (the mean temperature). The partial-coverage
        correction works in that quantity. band_low_um, band_high_um: the camera's spectral
        band (Lepton: 8-14 um).
    psf_sigma_px: the thermal camera's Gaussian PSF, thermal px (the Lepton's is not
        published; 0.5 px is the simulator's assumption and must be measured on the rig).
        Used for the integration margin and the reported coverage.
    step_px: sample spacing across the strip, thermal px; 0 (default): a quarter of the
        band's apparent width, within 0.25 .. 1 px (0.5 px at 160 x 120, 1 px at 640 x 480).
    lines: parallel sample lines along the strip per station, spread over +-along_half_px
        with triangular weights (the along-strip footprint of one station's temperature).
    integrate_margin_px: the excess over the background is integrated over the band's width
        plus this margin each side (at least ~3 PSF sigmas plus one pixel, so the blurred
        strip's whole signal is collected: the partial-coverage correction).
    background_px: width of the background flanks each side, beyond the integration range.
    background_model: "quadratic" (a parabola through both flanks: interpolates a warm
        spot's or a heated halo's curvature under the strip) or "linear".
    max_background_error_k: a station is invalid ("background") when the flanks' deviation
        from a straight line, propagated to its temperature, exceeds this (a hot clamp, a
        sharp warm spot, another object next to the strip).
    min_width_px, min_coverage: stations whose band is narrower than min_width_px thermal px,
        or whose best pixel is covered by the strip less than min_coverage (after the PSF),
        are background-dominated and invalid ("narrow").
    clamp_exclusion_px: stations nearer a clamp point than this (thermal px, plus the
        along-strip footprint) are invalid ("clamp": the clamp hides part of their pixels).
    registration_search_px: how far from the predicted position the strip is looked for to
        check the visible->thermal registration. registration_min_contrast_k: stations with a
        smaller |T_strip - T_background| do not take part; at least
        registration_min_stations of them are needed, else the check is skipped
        ("registration-unchecked"); every registration_stride-th station is used (the
        translation is an average: 2 halves the cost). drift_limit_px: largest acceptable normal misregistration
        (thermal px); beyond it every station is invalid ("registration-drift").
    footprint_correction: undo the averaging along the strip over each station's footprint to
        second order (labctl.perception.thermal.footprint_correction: T - sigma^2 T'' / 2;
        it reads up to ~1 K low next to a clamp without it).
    """

    mixing: str = "radiance"
    band_low_um: float = 8.0
    band_high_um: float = 14.0
    psf_sigma_px: float = 0.5
    step_px: float = 0.0
    lines: int = 3
    along_half_px: float = 1.0
    integrate_margin_px: float = 2.0
    background_px: float = 2.0
    background_model: str = "quadratic"
    max_background_error_k: float = 0.5
    min_width_px: float = 1.0
    min_coverage: float = 0.3
    clamp_exclusion_px: float = 2.5
    registration_search_px: float = 4.0
    registration_min_contrast_k: float = 1.0
    registration_min_stations: int = 10
    registration_stride: int = 2
    drift_limit_px: float = 0.75
    footprint_correction: bool = True

    def __post_init__(self) -> None:
        _integer(self, "lines", 1, 21)
        _integer(self, "registration_min_stations", 1)
        _integer(self, "registration_stride", 1)
        _positive(self, "integrate_margin_px", "background_px", "max_background_error_k",
                  "registration_search_px", "registration_min_contrast_k", "drift_limit_px")
        _non_negative(self, "psf_sigma_px", "along_half_px", "min_width_px", "clamp_exclusion_px")
        _fraction(self, "min_coverage")
        if self.background_model not in BACKGROUND_MODELS:
            raise ValueError(f"ThermalConfig.background_model: must be one of {', '.join(BACKGROUND_MODELS)}, "
                             f"got {self.background_model!r}")
        if self.mixing not in MIXINGS:
            raise ValueError(f"ThermalConfig.mixing: must be one of {', '.join(MIXINGS)}, got {self.mixing!r}")
        if not (0.0 < self.band_low_um < self.band_high_um < 100.0):
            raise ValueError(f"ThermalConfig.band_low_um, band_high_um: need 0 < low < high < 100 um, got "
                             f"{self.band_low_um!r}, {self.band_high_um!r}")
        if not (0.0 <= self.step_px <= 1.0):
            raise ValueError(f"ThermalConfig.step_px: must be in [0, 1] px (0: automatic), got {self.step_px!r}")


@dataclass(frozen=True)
class ReconstructConfig:
    """kbar(S_j) from T(S_j) through the calibration curve (stage 4).

    out_of_range: what a temperature outside the curve's calibrated range means:
        "invalid" (default: the station is flagged out of range and invalid; kbar is the
        curve's end value) or "clamp" (flagged out of range but kept valid with the end
        value: the curve saturates at both ends, as the LCE's does).
    """

    out_of_range: str = "invalid"

    def __post_init__(self) -> None:
        if self.out_of_range not in OUT_OF_RANGE_POLICIES:
            raise ValueError(f"ReconstructConfig.out_of_range: must be one of {', '.join(OUT_OF_RANGE_POLICIES)}, "
                             f"got {self.out_of_range!r}")


@dataclass(frozen=True)
class PerceptionConfig:
    """All perception settings together. Every stage function also accepts this whole
    object in place of its own part."""

    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    shape: ShapeConfig = field(default_factory=ShapeConfig)
    thermal: ThermalConfig = field(default_factory=ThermalConfig)
    reconstruct: ReconstructConfig = field(default_factory=ReconstructConfig)

    @property
    def n_stations(self) -> int:
        return self.tracking.n_stations


def part(cfg: Any, name: str, cls: type) -> Any:
    """The ``name`` part of ``cfg`` when it is a :class:`PerceptionConfig`, ``cfg`` itself
    when it is a ``cls``, defaults for None; TypeError otherwise."""
    if cfg is None:
        return cls()
    if isinstance(cfg, PerceptionConfig):
        return getattr(cfg, name)
    if isinstance(cfg, cls):
        return cfg
    raise TypeError(f"expected a {cls.__name__} or a PerceptionConfig, got {type(cfg).__name__}")


def _from_section(cls: type, sec: Section) -> Any:
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if not sec.has(f.name):
            continue
        kwargs[f.name] = sec.like(f.name, f.default)
    sec.reject_unknown()
    try:
        return cls(**kwargs)
    except ValueError as exc:
        # "Cls.name: problem" -> ConfigError naming the field in the file
        msg = str(exc)
        name = msg.split(":", 1)[0].split(".")[-1]
        key = name if name in kwargs else (next(iter(kwargs)) if kwargs else "")
        raise sec.error(key, kwargs.get(key), msg.split(":", 1)[-1].strip()) from None


def perception_config_from_section(sec: Section) -> PerceptionConfig:
    """A :class:`PerceptionConfig` from a mapping with optional ``tracking``, ``shape``,
    ``thermal`` and ``reconstruct`` sub-mappings; absent fields keep their defaults.
    ConfigError (file, field, value) for unknown fields, wrong types or bad values."""
    parts = {
        "tracking": TrackingConfig,
        "shape": ShapeConfig,
        "thermal": ThermalConfig,
        "reconstruct": ReconstructConfig,
    }
    out = {name: _from_section(cls, sec.section(name)) for name, cls in parts.items()}
    sec.reject_unknown()
    return PerceptionConfig(**out)
