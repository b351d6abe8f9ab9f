"""What a sensor design can feel: ``palpate design`` (docs/simulator.md, "Design report").

For a device file's geometry, through the simulator's own contact model
(``sim.cell``, ``sim.contact``) and the pipeline's own channels:

- the force ratio against modulus (at one thickness) and against thickness (at
  a few moduli): where the ratio is sensitive, and whether it needs the jaw gap;
- each channel's sensing depth: the force ratio's is the depth holding 95 % of
  the strain energy of the pillars' pattern, ln(20) / (2 k_1) with
  k_1 = 3.832 sqrt(pi) / pitch (the cell's first mode): it scales with the
  pitch, as elasticity says; the pressure contrast's is the deepest top of a
  reference lump (``radius_mm``) that the buried-lump alert finds on this jaw;
- the smallest inclusion of a given modulus that each channel finds at each
  depth in a given background: the ratio one whose top lies within its
  sensing depth and which covers the stiff spot's least area; the pressure
  contrast the smallest radius the buried-lump alert raises on (the device
  file's noise added to the simulator's loads, 40 hops).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from feedback.alerts import AlertContext, AlertMonitor, AlertSettings, HopInputs
from feedback.pipeline_settings import PipelineSettings
from feedback.pressure_contrast import ContrastReference, pressure_contrast
from feedback.types import Flag
from feedback.uniform_pattern import UniformPattern
from sim.contact import FaceGeometry, jaw_contact
from sim.phantoms import parse_phantom

ENERGY_SHARE = 0.95  # the ratio senses the depth holding this share of its pattern's strain energy
HOPS = 40  # hops of a held grasp the alert is run on
DEFAULT_MODULI_KPA = (5.0, 35.0, 150.0)
DEFAULT_DEPTHS_MM = tuple(float(d) for d in range(1, 11))
DEFAULT_RADII_MM = (1.0, 1.5, 2.0, 3.0, 4.0, 5.0)
# the uniform sheets a calibration records for the pressure contrast's pattern (thickness mm, modulus kPa):
# those scripts/make_sim_calibration.py records for the shipped calibration (a test holds the two equal)
UNIFORM_SHEETS = tuple((t, e) for t in (1.5, 2.1, 3.0, 4.2, 6.0, 8.0, 10.0, 12.0, 14.0, 16.0, 20.0)
                       for e in (1.5, 3.0, 8.0, 20.0, 50.0, 120.0, 300.0))


@dataclass(frozen=True)
class DesignReport:
    """The design report of one device geometry (``as_dict`` is ``palpate design --json``)."""

    device_id: str
    rows: int
    cols: int
    pitch_mm: float
    pillar_radius_mm: float
    area_ratio: float
    compliant_kpa_per_mm: float
    noise_counts_rms: float
    noise_n_per_hop: float
    ratio_vs_modulus: dict
    ratio_vs_thickness: dict
    sensing_depth_mm: dict
    detection: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {
            "device": {"id": self.device_id, "rows": self.rows, "cols": self.cols, "pitch_mm": self.pitch_mm,
                       "pillar_radius_mm": self.pillar_radius_mm, "area_ratio": self.area_ratio,
                       "compliant_kpa_per_mm": self.compliant_kpa_per_mm,
                       "noise_counts_rms": self.noise_counts_rms, "total_force_noise_n_per_hop": self.noise_n_per_hop},
            "force_ratio_vs_modulus": self.ratio_vs_modulus,
            "force_ratio_vs_thickness": self.ratio_vs_thickness,
            "sensing_depth_mm": self.sensing_depth_mm,
            "detection": self.detection,
        }


def ratio_sensing_depth_mm(face: FaceGeometry) -> float:
    """Depth holding ``ENERGY_SHARE`` of the pillars' pattern's strain energy (exp(-2 k_1 z)): what the ratio feels."""
    return math.log(1.0 / (1.0 - ENERGY_SHARE)) / face.sensing_decay_per_mm


def ratio_curves(face: FaceGeometry, thickness_mm: float, moduli_kpa=DEFAULT_MODULI_KPA,
                 thicknesses_mm=(1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 20.0)) -> tuple[dict, dict]:
    """The cell's force ratio against modulus (at ``thickness_mm``) and against thickness (at ``moduli_kpa``)."""
    grid = np.geomspace(1.0, 200.0, 25)
    ratio, _k = face.cell(thickness_mm).lookup(grid)
    by_t = [face.cell(t).lookup(np.asarray(moduli_kpa, float))[0] for t in thicknesses_mm]
    return ({"thickness_mm": thickness_mm, "modulus_kpa": grid.tolist(), "force_ratio": np.asarray(ratio).tolist()},
            {"modulus_kpa": list(moduli_kpa), "thickness_mm": list(thicknesses_mm),
             "force_ratio": np.asarray(by_t).T.tolist()})


def uniform_pattern_of(face: FaceGeometry, grasp_n: float = 6.0) -> UniformPattern:
    """What a calibration on uniform sheets (``UNIFORM_SHEETS``: thickness mm, modulus kPa; 60 x 30 mm or
    the face and 11 mm around it, the jaw at their middle) would measure of this face's pattern, through the
    simulator (no film noise)."""
    size = [max(60.0, face.rows * face.pitch_mm + 22.0), max(30.0, face.cols * face.pitch_mm + 22.0)]
    forces = []
    for t, e in UNIFORM_SHEETS:
        sheet = parse_phantom({"name": "uniform", "thickness_mm": t, "size_mm": size, "modulus_kpa": e})
        forces.append(jaw_contact(sheet, face, (size[0] / 2, size[1] / 2)).solve().unit_loads()[..., 1] * grasp_n)
    return UniformPattern.from_forces(forces, [t for t, _ in UNIFORM_SHEETS], [e for _, e in UNIFORM_SHEETS],
                                      face.pitch_mm, face.hinge_mm,
                                      source=f"simulated: {len(forces)} uniform sheets (sim.design)")


def lump_found(reference: ContrastReference, pitch_mm: float, loads_n: np.ndarray, noise_n, background_kpa: float,
               thickness_mm: float, rng: np.random.Generator, hop_s: float = 0.025, with_z: bool = False):
    """Run the pressure contrast (on ``reference``) and the buried-lump alert on ``HOPS`` held hops of
    ``loads_n`` plus noise.

    Returns the peak contrast (with ``with_z`` then its significance, the largest log contrast over its
    standard error, of the last hop), whether the alert raised, and its centre (mm along, across from
    the first taxel's centre, its uncertainty in mm, and the face edge it lies beyond or None) or None. The surface reads the background everywhere (a 1 mm face's ratio
    does not see a buried lump).
    """
    noise = np.broadcast_to(np.asarray(noise_n, float), loads_n.shape)
    force = loads_n[None] + rng.standard_normal((HOPS, *loads_n.shape)) * noise
    contact = np.broadcast_to(loads_n > 0.02 * loads_n.max(), force.shape)
    modulus = np.where(contact, background_kpa, np.nan)
    pc = pressure_contrast(reference, force, contact, noise, modulus, np.full(HOPS, thickness_mm))
    flag = np.where(contact, int(Flag.OK), int(Flag.NO_READING)).astype(np.int8)
    t = hop_s * np.arange(1, HOPS + 1)
    monitor = AlertMonitor(AlertSettings(), AlertContext(hop_s=hop_s, pitch_mm=pitch_mm,
                                                         modulus_range_kpa=(0.01, 1e5)))
    updates = monitor.update(HopInputs(t, t, force.sum(axis=(1, 2)), force, contact, modulus, modulus * 0.97, flag,
                                       np.zeros(force.shape, np.int8), pc.contrast, pc.contrast_se))
    raised = [e for u in updates for e in u.edges if e.kind == "buried_lump" and e.active]
    last = pc.contrast[-1]
    peak = float(np.nanmax(last)) if np.isfinite(last).any() else float("nan")
    with np.errstate(invalid="ignore", divide="ignore"):
        z = float(np.nanmax(np.log(last) / pc.contrast_se[-1])) if np.isfinite(last).any() else float("nan")
    centre = None
    if raised:
        where = raised[0].location  # the alert's own centre (feedback.types.AlertLocation), not its message
        centre = (where.along_mm, where.across_mm, where.sd_mm, where.beyond_edge)
    return (peak, z, bool(raised), centre) if with_z else (peak, bool(raised), centre)


def _loads(face: FaceGeometry, background_kpa, thickness_mm, inclusion_kpa, radius_mm, depth_mm, height_mm,
           grasp_n) -> np.ndarray:
    size = (face.rows * face.pitch_mm + 8 * thickness_mm, face.cols * face.pitch_mm + 8 * thickness_mm)
    centre = (size[0] / 2, size[1] / 2)
    # the lump off the taxel grid, so that a centred answer is not one by symmetry
    lump = (centre[0] + 0.3 * face.pitch_mm, centre[1] - 0.2 * face.pitch_mm)
    phantom = parse_phantom({"name": "design", "thickness_mm": thickness_mm, "size_mm": list(size),
                             "modulus_kpa": background_kpa, "inclusions": [
                                 {"shape": "disc", "center_mm": list(lump), "radius_mm": radius_mm,
                                  "modulus_kpa": inclusion_kpa, "depth_mm": depth_mm, "height_mm": height_mm}]})
    return jaw_contact(phantom, face, centre).solve().unit_loads()[..., 1] * grasp_n


def design_report(device, *, background_kpa: float = 6.0, inclusion_kpa: float = 60.0, thickness_mm: float = 14.0,
                  radius_mm: float = 3.0, height_mm: float = 3.0, depths_mm=DEFAULT_DEPTHS_MM,
                  radii_mm=DEFAULT_RADII_MM, grasp_n: float = 6.0, progress=None) -> DesignReport:
    """The design report of ``device`` (a ``feedback.device_config.DeviceConfig``)."""
    from sim.forward import face_of

    face = face_of(device)
    hop_frames = PipelineSettings().frames(device.sample_rate_hz)[0]
    noise_counts = float(device.noise_counts_rms[-1])
    noise_n = noise_counts * device.newtons_per_count[..., -1] / math.sqrt(hop_frames)
    by_e, by_t = ratio_curves(face, min(3.0, thickness_mm))
    ratio_depth = ratio_sensing_depth_mm(face)
    rng = np.random.default_rng(0)
    pattern = uniform_pattern_of(face, grasp_n)
    reference = ContrastReference(face.rows, face.cols, pattern)
    min_area_mm2 = AlertSettings().of("stiff_spot").min_area_mm2
    ratio_radius = max(math.sqrt(min_area_mm2 / math.pi), face.pitch_mm)
    depths = [d for d in depths_mm if d + height_mm <= thickness_mm]
    smallest_ratio, smallest_pressure, peaks = [], [], []
    deepest_reference = None
    for i, depth in enumerate(depths):
        smallest_ratio.append(ratio_radius if depth < ratio_depth else None)
        found_at, peak_row = None, []
        for r in sorted(radii_mm):
            loads = _loads(face, background_kpa, thickness_mm, inclusion_kpa, r, depth, height_mm, grasp_n)
            peak, hit, _centre = lump_found(reference, face.pitch_mm, loads, noise_n, background_kpa, thickness_mm,
                                            rng, hop_frames / device.sample_rate_hz)
            peak_row.append(peak)
            if hit:
                found_at = r
                break
        smallest_pressure.append(found_at)
        peaks.append(peak_row)
        if found_at is not None and found_at <= radius_mm:
            deepest_reference = depth
        if progress is not None:
            progress((i + 1) / len(depths))
    detection = {"background_kpa": background_kpa, "inclusion_kpa": inclusion_kpa, "thickness_mm": thickness_mm,
                 "height_mm": height_mm, "grasp_n": grasp_n, "depths_mm": depths, "radii_tried_mm": sorted(radii_mm),
                 "smallest_radius_mm": {"force_ratio": smallest_ratio, "pressure_contrast": smallest_pressure},
                 "peak_contrast_per_radius_tried": peaks,
                 "reference": {"uniform_sheets": pattern.sheets, "shapes": len(pattern.components),
                               "misfit_median": float(np.median(pattern.misfit)),
                               "misfit_most": float(pattern.misfit.max()),
                               "threshold_standard_errors": AlertSettings().of("buried_lump").z_on}}
    sensing = {"force_ratio": ratio_depth,
               "pressure_contrast": deepest_reference,
               "pressure_contrast_reference_lump": {"radius_mm": radius_mm, "height_mm": height_mm,
                                                    "inclusion_kpa": inclusion_kpa, "background_kpa": background_kpa,
                                                    "thickness_mm": thickness_mm}}
    return DesignReport(device.info.device_id, device.rows, device.cols, device.info.pitch_mm,
                        face.pillar_radius_mm, face.area_ratio, face.compliant_stiffness_kpa_per_mm, noise_counts,
                        float(np.median(noise_n)), by_e, by_t, sensing, detection)
