"""``palpate design --plot``: the design report's four panels, matplotlib's Agg canvas (no pyplot, no GUI)."""

from __future__ import annotations

from devices.outpath import atomic_output


def write_design_plot(report, path: str) -> None:
    """Force ratio against modulus and thickness, sensing depths, smallest lumps found against depth."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    d = report.as_dict()
    fig = Figure(figsize=(11, 8), dpi=100)
    FigureCanvasAgg(fig)
    (a, b), (c, e) = fig.subplots(2, 2)
    fr = d["force_ratio_vs_modulus"]
    a.semilogx(fr["modulus_kpa"], fr["force_ratio"], color="tab:blue")
    a.set(xlabel="tissue modulus (kPa)", ylabel="force ratio",
          title=f"force ratio against modulus ({fr['thickness_mm']:g} mm tissue)")
    ft = d["force_ratio_vs_thickness"]
    for e_kpa, row in zip(ft["modulus_kpa"], ft["force_ratio"], strict=True):
        b.plot(ft["thickness_mm"], row, marker="o", label=f"{e_kpa:g} kPa")
    b.set(xlabel="tissue thickness (mm)", ylabel="force ratio", title="force ratio against thickness")
    b.legend()
    det = d["detection"]
    sm = det["smallest_radius_mm"]
    for key, colour, label in (("force_ratio", "tab:blue", "force ratio (surface)"),
                               ("pressure_contrast", "tab:orange", "pressure contrast (below)")):
        xs = [x for x, r in zip(det["depths_mm"], sm[key], strict=True) if r is not None]
        ys = [r for r in sm[key] if r is not None]
        c.plot(xs, ys, marker="o", color=colour, label=label)
    c.set(xlabel="depth of the inclusion's top (mm)", ylabel="smallest radius found (mm)",
          xlim=(0, max(det["depths_mm"], default=10) + 0.5), ylim=(0, max(det["radii_tried_mm"], default=5) + 0.5),
          title=f"{det['inclusion_kpa']:g} kPa in {det['background_kpa']:g} kPa, {det['thickness_mm']:g} mm thick")
    c.legend()
    s = d["sensing_depth_mm"]
    dev = d["device"]
    deep = s["pressure_contrast"]
    e.axis("off")
    e.text(0.0, 0.9, "\n".join([
        f"{dev['id']}",
        f"{dev['rows']} x {dev['cols']} taxels at {dev['pitch_mm']:g} mm",
        f"pillar radius {dev['pillar_radius_mm']:.3f} mm, A = {dev['area_ratio']:.3g}",
        f"annuli {dev['compliant_kpa_per_mm']:.3g} kPa/mm",
        f"total-film noise {dev['noise_counts_rms']:g} counts rms",
        "",
        "sensing depth",
        f"  force ratio: {s['force_ratio']:.3f} mm",
        f"  pressure contrast: {'none found' if deep is None else f'{deep:g} mm'}",
        f"  (a {s['pressure_contrast_reference_lump']['radius_mm']:g} mm lump)",
    ]), va="top", family="monospace", fontsize=11)
    fig.tight_layout()
    with atomic_output(path, overwrite=True) as tmp:  # a picture made again from the device file
        fig.savefig(tmp, format="png")
