"""``palpate calibrate``: fit the force-ratio curve to calibration data and write a calibration file."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser(
        "calibrate",
        help="fit the force-ratio curve to calibration data and write a calibration file",
        description=(
            "Fit s = T_c/(E_c*T_s) and the flexibility kappa of the curve "
            "FR(E_s) = model(lam = s*E_s, A, kappa) to a calibration data file (TOML: samples "
            "with a modulus interval, a thickness and either a measured force ratio or a recording "
            "of the sample, whose ratio is measured here through the pipeline; an optional "
            "uniform-load recording gives each taxel's film gains, stored with the calibration; "
            "[[contrast_sheet]] recordings of uniform sheets under the whole jaw give uniform tissue's "
            "pressure pattern on the face, the pressure contrast's reference), "
            "write the calibration file and print the fit: parameters, uncertainties, residual "
            "per sample, RMS error."
        ),
    )
    p.add_argument("data", metavar="DATA",
                   help="calibration data file, e.g. resources/calibration/paper-table3.toml")
    p.add_argument("--out", required=True, metavar="FILE", help="calibration file to write (TOML; an existing one is replaced only once the new one is complete)")
    p.add_argument("--device-id", default="", metavar="ID",
                   help="the device instance this calibration is for (its device id, as probe or info print "
                        "it), written into the file so that opening another device warns; default the device "
                        "of the uniform-load recording, if any (none: the file names no device)")
    p.set_defaults(handler=run)


def run(args) -> int:
    import os

    from devices.errors import InvalidValueError
    from devices.outpath import check_output_path
    from feedback.calibration import fit_calibration, load_calibration_data, write_calibration
    from feedback.types import Flag

    check_output_path(args.out, "--out", overwrite=True)
    data = load_calibration_data(args.data)
    if os.path.exists(args.out) and os.path.samefile(args.out, args.data):
        raise InvalidValueError(f"--out {args.out}: is the calibration data {args.data} itself; "
                                "name another file")
    equilibration = None
    if data.needs_measuring or data.equilibration_recording is not None or data.contrast_recordings:
        data, equilibration = _measure(data)
    measured_on = equilibration.device_id if equilibration is not None else ""
    if args.device_id and measured_on and args.device_id != measured_on:
        raise InvalidValueError(f"--device-id {args.device_id}: the uniform-load recording "
                                f"{data.equilibration_recording} is of device {measured_on}; give that id or none")
    pattern = _uniform_pattern(data, equilibration) if data.contrast_recordings else None
    fit = fit_calibration(data)
    device_id = args.device_id or measured_on
    write_calibration(fit, args.out, equilibration=equilibration, contrast_pattern=pattern, device_id=device_id)
    kappa_se = "at bound" if fit.flexibility_at_bound else f"+/- {fit.flexibility_se:.3g}"
    print(f"calibration data: {data.path} ({len(data.samples)} samples)")
    print(f"area ratio A = {data.area_ratio:g}, E_c = {data.compliant_modulus_kpa:g} kPa, "
          f"T_s = {data.tissue_thickness_mm:g} mm")
    print(f"s = {fit.s_per_kpa:.5g} +/- {fit.s_per_kpa_se:.2g} /kPa")
    print(f"thickness law: {fit.thickness_law.describe()}")
    print(f"kappa = {fit.flexibility:.4g} {kappa_se} (bounds {data.flexibility_bounds[0]:g}"
          f"..{data.flexibility_bounds[1]:g}), correlation {fit.correlation:.2f}")
    print(f"chi2 = {fit.chi2:.3g} on {fit.dof} dof, RMS ratio error = {fit.rms_ratio_error:.4f}, "
          f"scatter per dof = {fit.ratio_scatter:.4f}")
    lo, hi = fit.modulus_range_kpa
    print(f"measurable range: {lo:.4g} - {hi:.4g} kPa (ratio {fit.curve.ratio_range[0]:.4f} - "
          f"{fit.curve.ratio_range[1]:.4f})")
    print(f"{'sample':>6} {'modulus kPa':>15} {'T mm':>5} {'ratio':>7} {'fitted':>7} {'residual':>9} "
          f"{'predicted kPa':>14}  in interval")
    for r in fit.residuals:
        s = r.sample
        pred = f"{r.predicted_modulus_kpa:14.1f}" if r.flag == Flag.OK else f"{Flag(r.flag).text:>14}"
        print(f"{s.sample_id:>6} {s.modulus_lo_kpa:7.1f}-{s.modulus_hi_kpa:<7.1f} "
              f"{data.sample_thickness_mm(s):5.2f} {s.force_ratio:7.3f} "
              f"{r.fitted_ratio:7.3f} {r.residual:+9.4f} {pred}  {'yes' if r.within_interval else 'NO'}")
    print(f"for device: {device_id or 'none named (give --device-id: a source cannot be checked against it)'}")
    print(f"wrote {args.out}")
    return 0


def _measure(data):
    """Measure the samples' recordings (after equilibrating from the uniform-load one, if any)."""
    import dataclasses

    from sim.analysis import measure_equilibration, measure_force_ratio

    _check_recordings(data)
    equilibration = None
    if data.equilibration_recording is not None:
        equilibration = measure_equilibration(data.equilibration_recording)
        g = equilibration
        print(f"equilibration: {data.equilibration_recording.name} (device {g.device_id or '?'}): film gains "
              f"rigid {g.rigid_gain.min():.3f}-{g.rigid_gain.max():.3f}, total {g.total_gain.min():.3f}-"
              f"{g.total_gain.max():.3f} (sd {g.gain_sd:.2g})")
        if g.rigid_tau_s is not None:
            print(f"  time constants rigid {g.rigid_tau_s.min():.3f}-{g.rigid_tau_s.max():.3f} s, total "
                  f"{g.total_tau_s.min():.3f}-{g.total_tau_s.max():.3f} s (sd {g.tau_sd:.2g})")
    samples = []
    for s in data.samples:
        if s.recording is not None:
            ratio, spread, windows = measure_force_ratio(s.recording, equilibration)
            print(f"measured sample {s.sample_id}: {s.recording.name}: ratio {ratio:.4f} "
                  f"(taxel spread {spread:.4f}, {windows} windows)")
            s = dataclasses.replace(s, force_ratio=ratio)
        samples.append(s)
    return dataclasses.replace(data, samples=tuple(samples)), equilibration


def _uniform_pattern(data, equilibration):
    """Uniform tissue's pressure pattern from the data file's [[contrast_sheet]] recordings (their device's
    geometry), after the equilibration."""
    import numpy as np

    from devices.errors import InvalidValueError
    from feedback.uniform_pattern import UniformPattern
    from sim.analysis import measure_uniform_forces

    shares, thickness, modulus, devices = [], [], [], []
    for path in data.contrast_recordings:
        share, t_mm, e_kpa, hops, device = measure_uniform_forces(path, equilibration)
        shares.append(share)
        thickness.append(t_mm)
        modulus.append(e_kpa)
        devices.append(device)
        print(f"uniform sheet {path.name}: {hops} hops, read {t_mm:.2f} mm, {e_kpa:.3g} kPa; end rows over "
              f"middle row {share[[0, -1]].mean() / share[share.shape[0] // 2].mean():.3f}")
    device = devices[0]
    for path, other in zip(data.contrast_recordings, devices, strict=True):
        if (other.rows, other.cols) != (device.rows, device.cols) or other.info.pitch_mm != device.info.pitch_mm \
                or other.hinge_mm != device.hinge_mm:
            raise InvalidValueError(f"{path}: recorded on another face than {data.contrast_recordings[0].name} "
                                    "(shape, pitch or hinge): a uniform pattern is of one device")
    pattern = UniformPattern.from_forces(shares, thickness, modulus, device.info.pitch_mm, device.hinge_mm,
                                         source=f"{data.path.name}: {len(shares)} uniform sheets")
    print(f"uniform pattern: {len(pattern.components)} shapes of {pattern.sheets} sheets, "
          f"{min(thickness):.3g}-{max(thickness):.3g} mm, {min(modulus):.3g}-{max(modulus):.3g} kPa; misfit "
          f"{100 * float(np.median(pattern.misfit)):.2f} % median, {100 * float(pattern.misfit.max()):.2f} % most "
          "(a sheet left out)")
    return pattern


def _check_recordings(data) -> None:
    """Every recording the data file names is there, or one line saying which are not and what makes
    them (the data file's [source] says: the shipped sim-16x8-data.toml's are made by
    scripts/make_sim_calibration.py and not shipped)."""
    import re

    from devices.errors import FileFormatError

    named = [data.equilibration_recording] if data.equilibration_recording is not None else []
    named += [s.recording for s in data.samples if s.recording is not None]
    named += list(data.contrast_recordings)
    missing = [p for p in named if not p.is_file()]
    if not missing:
        return
    more = f" and {len(missing) - 1} more" if len(missing) > 1 else ""
    script = re.search(r"scripts/[\w.-]+\.py", f"{data.title} {data.source}")
    how = (f"make them with `python {script.group(0)}` (it writes them and this data file)" if script
           else f"its [source] says where they come from: {data.title!r}")
    raise FileFormatError(f"{data.path}: {missing[0]}{more} of the {len(named)} recordings it names "
                          f"are not there; {how}")
