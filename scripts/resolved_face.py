"""The sensor face resolved: each rigid pillar and its annulus meshed under a 3D tissue layer.

A check of the simulator's homogenised face (``sim/contact.py``), not part of
the simulator: docs/simulator.md ("What a resolved face predicts") quotes what
this prints. The tissue is a layer of thickness T and modulus E between the
rigid jaw (z = T, moved down by 1) and the face (z = 0). Its vertical
displacement u(x, y, z) is the one unknown field (lateral displacements
neglected: Vlasov's assumption, without fixing the profile through the
thickness), so the energy density is 1/2 [E (du/dz)^2 + G |grad_xy u|^2] with
G = E/3 (nearly incompressible). At the face each pillar (a square of area
A_r = pitch^2/(1 + A) at its taxel's centre) is rigid; the rest of the taxel is
the annulus, a Winkler layer E_c/T_c in series with the tissue. Cell-centred
finite volumes on a tensor grid aligned with every pillar's edges, layers graded
geometrically from the pillar's cell size at the face; SuperLU.

    .venv/bin/python scripts/resolved_face.py            # the tables of docs/simulator.md
    .venv/bin/python scripts/resolved_face.py --quick    # coarser meshes (a smoke run)
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from sim.contact import FaceGeometry, closed_form_ratio  # noqa: E402

SHEAR_PER_YOUNG = 1.0 / 3.0


@dataclass(frozen=True)
class Mesh:
    """Cells across a pillar, across each annulus strip beside it, and through the thickness."""

    pillar_cells: int = 2
    annulus_cells: int = 2
    layers: int = 8

    def refined(self, factor: int = 2) -> Mesh:
        return Mesh(self.pillar_cells * factor, self.annulus_cells * factor, self.layers * factor)


def pillar_side_mm(face: FaceGeometry) -> float:
    return face.pitch_mm / math.sqrt(1.0 + face.area_ratio)


def axis(n_taxels: int, face: FaceGeometry, mesh: Mesh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cell centres and widths along one axis (taxel 0 centred at 0), and which cells lie on a pillar."""
    p, s = face.pitch_mm, pillar_side_mm(face)
    one = np.concatenate([np.linspace(-p / 2, -s / 2, mesh.annulus_cells + 1)[:-1],
                          np.linspace(-s / 2, s / 2, mesh.pillar_cells + 1)[:-1],
                          np.linspace(s / 2, p / 2, mesh.annulus_cells + 1)[:-1]])
    edges = np.append((one[None, :] + p * np.arange(n_taxels)[:, None]).ravel(), (n_taxels - 0.5) * p)
    on = np.zeros(one.size, bool)
    on[mesh.annulus_cells:mesh.annulus_cells + mesh.pillar_cells] = True
    return 0.5 * (edges[1:] + edges[:-1]), np.diff(edges), np.tile(on, n_taxels)


def layer_heights_mm(thickness_mm: float, face: FaceGeometry, mesh: Mesh) -> np.ndarray:
    """Heights through the layer, face first, growing geometrically from a pillar cell's width."""
    from scipy.optimize import brentq

    n = mesh.layers
    first = min(thickness_mm / n, pillar_side_mm(face) / mesh.pillar_cells)
    if n == 1 or first * n >= thickness_mm * (1 - 1e-12):
        return np.full(n, thickness_mm / n)
    q = brentq(lambda q: first * (q**n - 1) / (q - 1) - thickness_mm, 1.0 + 1e-9, 1e3)
    return first * q ** np.arange(n)


def _harmonic(a, b):
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where((a > 0) & (b > 0), 2 * a * b / (a + b), 0.0)


def solve(modulus, thickness_mm: float, face: FaceGeometry, mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """Per-taxel (pillar, total) reactions for a 1 mm squeeze; ``modulus`` a number or f(x, y) in kPa."""
    x, dx, px = axis(face.rows, face, mesh)
    y, dy, py = axis(face.cols, face, mesh)
    xx, yy = np.meshgrid(x, y, indexing="ij")
    e = np.broadcast_to(np.asarray(modulus(xx, yy) if callable(modulus) else modulus, float), xx.shape).ravel()
    pillar = (px[:, None] & py[None, :]).ravel()
    nx, ny, nz = x.size, y.size, mesh.layers
    n = nx * ny
    dz = layer_heights_mm(thickness_mm, face, mesh)
    area = (dx[:, None] * dy[None, :]).ravel()
    ea = e * area
    half = 2 * ea / dz[0]  # bottom cell centre to the face
    kc = face.compliant_stiffness_kpa_per_mm * area
    bottom = np.where(pillar, half, half * kc / (half + kc))
    top = 2 * ea / dz[-1]
    g = (SHEAR_PER_YOUNG * e).reshape(nx, ny)
    cx = _harmonic(g[1:], g[:-1]) * dy[None, :] / (0.5 * (dx[1:] + dx[:-1]))[:, None]
    cy = _harmonic(g[:, 1:], g[:, :-1]) * dx[:, None] / (0.5 * (dy[1:] + dy[:-1]))[None, :]
    idx = np.arange(n).reshape(nx, ny)
    ii, jj, vv = [], [], []
    diag = np.zeros((nz, n))
    diag[0] += bottom
    diag[-1] += top
    for k in range(nz - 1):
        v = ea / (0.5 * (dz[k] + dz[k + 1]))
        diag[k] += v
        diag[k + 1] += v
        a = k * n + np.arange(n)
        ii += [a, a + n]
        jj += [a + n, a]
        vv += [-v, -v]
    for c, a, b in ((cx, idx[1:].ravel(), idx[:-1].ravel()), (cy, idx[:, 1:].ravel(), idx[:, :-1].ravel())):
        c = c.ravel()
        for k in range(nz):
            cv = c * dz[k]
            ii += [a + k * n, b + k * n]
            jj += [b + k * n, a + k * n]
            vv += [-cv, -cv]
            np.add.at(diag[k], a, cv)
            np.add.at(diag[k], b, cv)
    size = nz * n
    ii.append(np.arange(size))
    jj.append(np.arange(size))
    vv.append(diag.ravel())
    mat = sp.csc_matrix((np.concatenate(vv), (np.concatenate(ii), np.concatenate(jj))), shape=(size, size))
    rhs = np.zeros(size)
    rhs[(nz - 1) * n:] = top
    u = spla.spsolve(mat, rhs, permc_spec="MMD_AT_PLUS_A")
    reaction = (bottom * u[:n]).reshape(nx, ny)
    per = 2 * mesh.annulus_cells + mesh.pillar_cells
    blocks = (face.rows, per, face.cols, per)
    total = reaction.reshape(blocks).sum(axis=(1, 3))
    rigid = np.where(pillar.reshape(nx, ny), reaction, 0.0).reshape(blocks).sum(axis=(1, 3))
    return rigid, total


def ratio(modulus, thickness_mm, face, mesh) -> np.ndarray:
    rigid, total = solve(modulus, thickness_mm, face, mesh)
    return rigid / total


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="coarser meshes")
    args = ap.parse_args(argv)
    mesh = Mesh(1, 1, 6) if args.quick else Mesh()
    start = time.perf_counter()
    # the shipped device: 1 mm pitch, A = 11.6 (pillar 0.28 mm square), E_c 24 kPa, T_c 2.6 mm
    small = FaceGeometry(6, 6, 1.0, 11.6, 24.0, 2.6)
    print(f"# shipped face: pitch 1 mm, pillar {pillar_side_mm(small):.3f} mm square; 6 x 6 taxels, "
          f"centre taxels; mesh {mesh}")
    print("| E (kPa) | T (mm) | resolved ratio | closed form (lam law) |")
    print("|---|---|---|---|")
    for e in (5.0, 30.0, 150.0):
        for t in (2.0, 4.0, 6.0):
            fr = ratio(e, t, small, mesh)[2:4, 2:4].mean()
            print(f"| {e:g} | {t:g} | {fr:.4f} | {float(closed_form_ratio(e, t, small)):.4f} |")
    print("\n# mesh refinement (30 kPa, 3 mm, centre taxels)")
    for m in (mesh, mesh.refined(), mesh.refined(3)) if not args.quick else (mesh, mesh.refined()):
        print(f"{m}: {ratio(30.0, 3.0, small, m)[2:4, 2:4].mean():.4f}")
    print("\n# pillar size against thickness: one taxel scaled from the shipped one (A = 11.6), "
          "ratio at T = 2 and 6 mm, 30 kPa")
    print("| pitch (mm) | pillar side (mm) | resolved T=2 | resolved T=6 | ratio T=2/T=6 | lam law T=2/T=6 |")
    print("|---|---|---|---|---|---|")
    for pitch in (1.0, 3.0, 10.0, 30.0, 100.0):
        face = FaceGeometry(3, 3, pitch, 11.6, 24.0, 2.6)
        f2 = ratio(30.0, 2.0, face, mesh)[1, 1]
        f6 = ratio(30.0, 6.0, face, mesh)[1, 1]
        law = float(closed_form_ratio(30.0, 2.0, face) / closed_form_ratio(30.0, 6.0, face))
        print(f"| {pitch:g} | {pillar_side_mm(face):.2f} | {f2:.4f} | {f6:.4f} | {f2 / f6:.3f} | {law:.3f} |")
    print("\n# a 90 kPa disc (r 3 mm) in 15 kPa on 16 x 8 taxels: apparent contrast of the centre taxels,")
    print("# inverted through the resolved model's own uniform-layer ratio at that T")
    face = FaceGeometry(16, 8, 1.0, 11.6, 24.0, 2.6)
    cx, cy = 7.5, 3.5  # the face's centre in taxel coordinates (taxel (0, 0) at 0)
    for t in (2.0, 3.0, 6.0):
        def disc(x, y):
            return np.where((x - cx) ** 2 + (y - cy) ** 2 <= 9.0, 90.0, 15.0)
        fr = ratio(disc, t, face, mesh)
        grid = np.geomspace(2.0, 2000.0, 25)
        uniform = np.array([ratio(e, t, FaceGeometry(3, 3, 1.0, 11.6, 24.0, 2.6), mesh)[1, 1] for e in grid])
        apparent = np.exp(np.interp(fr, uniform, np.log(grid)))
        print(f"T = {t:g} mm: contrast {apparent[7:9, 3:5].mean() / np.median(apparent[:2]):.2f} (true 6)")
    print(f"\n# {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
