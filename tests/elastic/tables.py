"""Print the reference's measured tables: ``python -m tests.elastic.tables [cell|pitch|mesh|inclusion]``.

The tables and the mesh study as measured are kept in the docstrings of cell.py (problem A)
and inclusion.py (problem B); this prints them again from the code.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from tests.elastic.cell import CellMesh, cell_solution, lam_law_ratio, thin_layer_ratio
from tests.elastic.inclusion import LayerMesh, layer_with_inclusion


def cell_table() -> None:
    print("Force ratio, 1 mm pitch (array outer condition); lam = the paper's law")
    print("E kPa " + "".join(f"  T={t:<4g}" for t in (1, 2, 4, 6, 8)) + "  lam T=1  lam T=8")
    for modulus in (5.0, 35.0, 150.0):
        ratios = [cell_solution(modulus, t, 1.0).force_ratio for t in (1.0, 2.0, 4.0, 6.0, 8.0)]
        print(f"{modulus:5g} " + "".join(f"  {x:.4f}" for x in ratios)
              + f"   {lam_law_ratio(modulus, 1.0):.4f}   {lam_law_ratio(modulus, 8.0):.4f}")


def pitch_table() -> None:
    print("35 kPa: FR(T=2) / FR(T=6) by pitch; confined = u_r = 0 at r = b")
    print("pitch  FR T=2  FR T=6  T2/T6   confined T2/T6  total N confined/array (T=2)")
    for pitch in (1.0, 3.0, 10.0, 30.0, 100.0):
        two, six = cell_solution(35.0, 2.0, pitch), cell_solution(35.0, 6.0, pitch)
        two_c, six_c = (cell_solution(35.0, t, pitch, outer="confined") for t in (2.0, 6.0))
        print(f"{pitch:5g}  {two.force_ratio:.4f}  {six.force_ratio:.4f}  "
              f"{two.force_ratio / six.force_ratio:.3f}   {two_c.force_ratio / six_c.force_ratio:.3f}"
              f"           {two_c.total_n / two.total_n:.2f}")
    print(f"lam law T2/T6 {lam_law_ratio(35.0, 2.0) / lam_law_ratio(35.0, 6.0):.3f}; thin-layer "
          f"membrane limit {thin_layer_ratio(35.0, 2.0) / thin_layer_ratio(35.0, 6.0):.3f}")
    print("Poisson's ratio: T2/T6 at pitch 30 and 100 mm, FR at 1 mm pitch, T = 2")
    for nu in (0.0, 0.3, 0.45, 0.49, 0.499):
        ratio = [cell_solution(35.0, 2.0, p, nu=nu).force_ratio
                 / cell_solution(35.0, 6.0, p, nu=nu).force_ratio for p in (30.0, 100.0)]
        print(f"  nu {nu:<5g}  {ratio[0]:.3f}  {ratio[1]:.3f}   "
              f"FR {cell_solution(35.0, 2.0, 1.0, nu=nu).force_ratio:.4f}")


def _study(label, values, seconds, n_dof) -> None:
    v = np.array(values)
    d = np.diff(v)
    order = np.log2(abs(d[0] / d[1]))
    limit = v[-1] + d[-1] / (2**order - 1)
    print(f"{label}  " + "  ".join(f"{x:.6f}" for x in v) + f"  order {order:.2f}"
          f"  extrapolated {limit:.6f}  default off by {v[0] / limit - 1:+.1e}"
          f"  ({n_dof} DOFs, {seconds:.2f} s)")


def mesh_table() -> None:
    print("Mesh study: every element split in 2 and 4 (nested), Richardson extrapolation")
    for modulus, thickness, pitch in ((35.0, 2.0, 1.0), (5.0, 8.0, 1.0), (35.0, 6.0, 10.0),
                                      (150.0, 1.0, 30.0), (35.0, 2.0, 100.0)):
        start = time.perf_counter()
        base = cell_solution.__wrapped__(modulus, thickness, pitch)
        seconds = time.perf_counter() - start
        values = [base.force_ratio] + [
            cell_solution(modulus, thickness, pitch, mesh=CellMesh(subdivide=s)).force_ratio
            for s in (2, 4)]
        _study(f"FR E={modulus:g} T={thickness:g} p={pitch:g}", values, seconds, base.n_dof)
    for depth in (0.0, 1.0, 4.0, 8.0):
        start = time.perf_counter()
        base = layer_with_inclusion.__wrapped__(depth)
        seconds = time.perf_counter() - start
        values = [base.contrast] + [layer_with_inclusion(depth, mesh=LayerMesh(subdivide=s))
                                    .contrast for s in (2, 4)]
        _study(f"contrast D={depth:g}", values, seconds, base.n_dof)


def inclusion_table() -> None:
    print("60 kPa cylinder R 3 H 3 in 6 kPa, T 12, rigid face, R_dom 10 T, array outer")
    print("depth  p(0)/p(far)  taxel 1 mm  taxel 3 mm  free outer  R_dom 5 T  p(far)/(E d/T)")
    for depth in (0.0, 1.0, 2.0, 4.0, 6.0, 8.0):
        layer = layer_with_inclusion(depth)
        free = layer_with_inclusion(depth, outer="free")
        narrow = layer_with_inclusion(depth, domain_radius_mm=60.0)
        print(f"{depth:5g}  {layer.contrast:.4f}       {layer.taxel_contrast(1.0):.4f}"
              f"      {layer.taxel_contrast(3.0):.4f}      {free.contrast:.4f}      "
              f"{narrow.contrast:.4f}     {layer.far_pressure_kpa / (6.0 * 0.1 / 12.0):.6f}")


TABLES = {"cell": cell_table, "pitch": pitch_table, "mesh": mesh_table,
          "inclusion": inclusion_table}

if __name__ == "__main__":
    for name in sys.argv[1:] or list(TABLES):
        if name not in TABLES:
            sys.exit(f"tables: unknown table {name!r} (one of {', '.join(TABLES)})")
        TABLES[name]()
        print()
