#!/usr/bin/env python3
"""Writes cornell-measured.mgf: the Cornell box from the measured data in
../shared/scenes/cornell-box-data/README.md (geometry in millimetres, reflectance spectra
400-700 nm every 4 nm, the 4-sample light spectrum).

This is photonstore's own conversion, not a found file. Choices (ours):
  * rd = the photometric (CIE 1931 y-bar weighted) reflectance of each spectrum under
    equal-energy white, zero outside 400-700 nm, on the MGF library's 10 nm grid;
  * the light's ed = 8258.0514 lm/m^2, the value of ../shared/scenes/cornell-box/cornell.mgf,
    so both boxes are lit alike; its reflectance 0.78 (grey);
  * the light quad is lowered 0.5 mm below the ceiling (y = 548.3), as in
    ../shared/scenes/cornell-box/cornell.mgf, so the two do not coincide;
  * no scale transform: units are the published millimetres (radiance does not depend on
    scale).
Run: python3 scenes/make_cornell.py > scenes/cornell-measured.mgf
"""
import re
import sys

DATA = "../shared/scenes/cornell-box-data/README.md"
# CIE 1931 y-bar, 380..780 nm step 10 (x 1e-4), the MGF library's table.
YBAR = [0, 1, 4, 12, 40, 116, 230, 380, 600, 910, 1390, 2080, 3230, 5030, 7100, 8620,
        9540, 9950, 9950, 9520, 8700, 7570, 6310, 5030, 3810, 2650, 1750, 1070, 610, 320,
        170, 82, 41, 21, 10, 5, 2, 1, 1, 0, 0]


def photometric(wl, vals):
    """y-bar weighted mean of a spectrum sampled at wl (linear interpolation, 0 outside)."""
    num = den = 0.0
    for i, y in enumerate(YBAR):
        lam = 380 + 10 * i
        den += y
        if lam < wl[0] or lam > wl[-1]:
            continue
        j = max(k for k in range(len(wl)) if wl[k] <= lam)
        if j == len(wl) - 1:
            v = vals[j]
        else:
            t = (lam - wl[j]) / (wl[j + 1] - wl[j])
            v = vals[j] * (1 - t) + vals[j + 1] * t
        num += y * v
    return num / den


def main():
    text = open(sys.argv[1] if len(sys.argv) > 1 else DATA).read()
    rows = re.findall(r"^\| (\d{3}) \| ([\d.]+) \| ([\d.]+) \| ([\d.]+) \|$", text, re.M)
    wl = [int(r[0]) for r in rows]
    spectra = {name: [float(r[k]) for r in rows] for k, name in ((1, "white"), (2, "green"), (3, "red"))}
    assert wl[0] == 400 and wl[-1] == 700 and len(wl) == 76, "unexpected spectrum table"
    out = ["# Cornell box from the Cornell PCG measured data (photonstore's own conversion,",
           "# written by scenes/make_cornell.py; not a found file). Millimetres, Y up.",
           "# Camera: eye (278,273,-800), look (278,273,0), up +y, vertical fov 39.3077 deg."]
    for name, vals in spectra.items():
        out += [f"m {name} =", "\tsides 2", "\tc",
                "\t\tcspec 400 700 " + " ".join(f"{v:g}" for v in vals),
                f"\trd {photometric(wl, vals):.6f}"]
    out += ["m light =", "\tsides 1", "\tc", "\t\tcspec 400 700 0 8 15.6 18.4",
            "\ted 8258.0514", "\tc", "\trd 0.78"]
    faces = re.findall(r"^\| (floor|light|ceiling|back wall|right wall \(green\)|left wall \(red\)|top|side) \| ([^|]+) \|", text, re.M)
    block = 0
    for name, verts in faces:
        pts = [p.split() for p in verts.split("·")]
        mat = {"light": "light", "right wall (green)": "green", "left wall (red)": "red"}.get(name, "white")
        if name == "top":
            block += 1
        obj = {"right wall (green)": "green_wall", "left wall (red)": "red_wall",
               "back wall": "back_wall"}.get(name, name)
        if name in ("top", "side"):
            obj = ("short_block" if block == 1 else "tall_block") + "/" + name
        out.append(f"o {obj.replace('/', '_')}")
        out.append(f"m {mat}")
        if name == "light":
            pts = [[p[0], "548.3", p[2]] for p in pts]
        for i, p in enumerate(pts):
            out += [f"v p{i} =", f"\tp {p[0]} {p[1]} {p[2]}"]
        out.append("f " + " ".join(f"p{i}" for i in range(len(pts))))
        out.append("o")
    print("\n".join(out))


if __name__ == "__main__":
    main()
