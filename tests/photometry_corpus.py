"""The generated photometry corpus of ``tests/data/photometry`` (run: ``python3
tests/photometry_corpus.py`` to rewrite it; a test checks the files are what this writes).

Every file samples an analytic distribution that is piecewise linear in its two angles with
every kink on a grid node, so the readers' bilinear table reproduces it exactly everywhere and
its flux has a closed form: the expected values are analytic truth, not the readers' output.
IES files come from the project's own writer (:mod:`usdgonio.photometry.ies_write`), EULUMDAT
files from :func:`ldt_text` below. Variants: LM-63-1986/1991/1995/2002/2019, TILT=NONE / INCLUDE
/ <file>, photometric types A, B and C, every Type C symmetry, Type A/B lateral symmetry,
feet and metres, absolute and relative photometry; EULUMDAT Isym 0-4.

Distributions (I0 = :data:`I0` cd; angles in degrees):

* Type C: I(C, g) = I0 (1 - g/180 + b(g) s(C)), b(g) = tent 0 -> 1 (g = 90) -> 0, s the
  symmetry's shape in [0, 1] (:data:`SHAPES`, each with mean 1/2 over the circle):
  flux = I0 (2 pi + 4) (rotational, s = 0: 2 pi I0).
* Types A and B: I = I0 (1 - |lat|/90) (1 + q(lon)/2), lat the angle from the photometric
  equator (H for Type B, V for Type A), lon the other one, q linear -90..90 -> 0..1 (or |lon|/90
  for Type A lateral files): flux = 5 I0 (the axis half-sphere only; the back is dark).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from usdgonio.photometry.ies_write import format_ies, format_tilt  # noqa: E402
from usdgonio.photometry.model import Tilt  # noqa: E402

ROOT = Path(__file__).resolve().parent / "data" / "photometry"
I0 = 1000.0
GAMMAS = np.arange(0.0, 181.0, 15.0)
LOR = 0.8  # light output ratio of the relative files' rated lamps


def _tent(x, x0, x1, x2):
    """0 at x0, 1 at x1, 0 at x2 (piecewise linear), for x0 <= x <= x2."""
    return np.where(x <= x1, (x - x0) / (x1 - x0), (x2 - x) / (x2 - x1))


def _dist(a, b):
    """Angular distance [deg] between plane angles a and b on the circle, 0..180."""
    return np.abs((np.asarray(a) - b + 180.0) % 360.0 - 180.0)


#: s(C) per Type C symmetry: kinks only at 0, 60, 90, 180, 270 (on every 15 deg grid).
SHAPES = {
    "rotational": lambda c: np.zeros_like(np.asarray(c, float)),
    "quadrant": lambda c: np.abs(90.0 - np.asarray(c, float) % 180.0) / 90.0,
    "bilateral 0-180": lambda c: _dist(c, 0.0) / 180.0,
    "bilateral 90-270": lambda c: _dist(c, 90.0) / 180.0,
    "none": lambda c: np.where(np.asarray(c, float) % 360.0 <= 60.0,
                               np.asarray(c, float) % 360.0 / 60.0,
                               (360.0 - np.asarray(c, float) % 360.0) / 300.0),
}


def type_c_intensity(symmetry: str, c_deg, g_deg):
    """Absolute candela of the Type C distribution at plane C and gamma g [deg]."""
    g = np.asarray(g_deg, float)
    return I0 * (1.0 - g / 180.0 + _tent(g, 0.0, 90.0, 180.0) * SHAPES[symmetry](c_deg))


def type_ab_intensity(lateral_lon: bool, lat_deg, lon_deg):
    """Absolute candela of the Type A/B distribution (lat, lon in -90..90 deg)."""
    lat, lon = np.asarray(lat_deg, float), np.asarray(lon_deg, float)
    q = np.abs(lon) / 90.0 if lateral_lon else (lon + 90.0) / 180.0
    return I0 * (1.0 - np.abs(lat) / 90.0) * (1.0 + 0.5 * q)


def _type_c_antiderivatives(g: float) -> tuple[float, float]:
    """Antiderivatives at g [rad] of (1 - g/pi) sin g and of b(g) sin g (b: the tent)."""
    a = -math.cos(g) - (math.sin(g) - g * math.cos(g)) / math.pi
    if g <= math.pi / 2:
        b = 2.0 / math.pi * (math.sin(g) - g * math.cos(g))
    else:   # b = 2 (pi - g) / pi; continuous at pi/2, where both pieces give 2/pi
        b = 2.0 / math.pi * (-math.pi * math.cos(g) - (math.sin(g) - g * math.cos(g)) + 2.0)
    return a, b


def analytic_flux(entry: dict) -> float:
    """Closed-form luminous flux [lm] of an entry's distribution (over its vertical range:
    intensity outside it is dark)."""
    if entry["type"] != "C":
        return 5.0 * I0
    lo, hi = (math.radians(x) for x in entry.get("vertical_range", (0.0, 180.0)))
    (a0, b0), (a1, b1) = _type_c_antiderivatives(lo), _type_c_antiderivatives(hi)
    shape_integral = 0.0 if entry["symmetry"] == "rotational" else math.pi  # mean 1/2
    return I0 * (2.0 * math.pi * (a1 - a0) + shape_integral * (b1 - b0))


def intensity(entry: dict, directions: np.ndarray) -> np.ndarray:
    """Analytic candela of ``entry`` in light-frame unit ``directions`` (BRIEF §1: nadir -Z,
    C0 +X, C90 +Y; Type B: d = (cos H sin V, sin H, -cos H cos V); Type A: d = (sin V,
    cos V sin H, -cos V cos H)). Directions the file does not cover are dark."""
    d = np.asarray(directions, float)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    if entry["type"] == "C":
        g = np.degrees(np.arccos(np.clip(-z, -1.0, 1.0)))
        c = np.degrees(np.arctan2(y, x)) % 360.0
        lo, hi = entry["vertical_range"]
        return np.where((g >= lo) & (g <= hi), type_c_intensity(entry["symmetry"], c, g), 0.0)
    if entry["type"] == "B":
        lat = np.degrees(np.arcsin(np.clip(y, -1.0, 1.0)))      # H
        lon = np.degrees(np.arctan2(x, -z))                      # V
        lateral = False
    else:
        lat = np.degrees(np.arcsin(np.clip(x, -1.0, 1.0)))      # V
        lon = np.degrees(np.arctan2(y, -z))                      # H
        lateral = entry["symmetry"] == "lateral"
    front = np.abs(lon) <= 90.0
    return np.where(front, type_ab_intensity(lateral, lat, np.clip(lon, -90, 90)), 0.0)


# ------------------------------------------------------------------------------------ IES
IES_PLANES = {"rotational": [0.0], "quadrant": np.arange(0.0, 91.0, 15.0),
              "bilateral 0-180": np.arange(0.0, 181.0, 15.0),
              "bilateral 90-270": np.arange(90.0, 271.0, 15.0),
              "none": np.arange(0.0, 361.0, 15.0)}
TILT = Tilt(1, np.array([0.0, 30.0, 60.0, 90.0]), np.array([1.0, 0.97, 0.93, 0.9]))

#: name: (version, type, symmetry, header) - header: multiplier, ballast factor, record 2
#: field 2, (lamps, relative photometry?), units, opening [m], tilt ("NONE", "INCLUDE", file name)
IES_FILES = {
    "c_1986_rotational.ies": ("LM-63-1986", "C", "rotational",
                              dict(multiplier=2.0, ballast_factor=1.0, field2=0.8, lamps=(1, True),
                                   units="feet", opening=(-0.1524, -0.1524, 0.0), tilt="NONE")),
    "c_1991_quadrant.ies": ("LM-63-1991", "C", "quadrant",
                            dict(multiplier=0.5, ballast_factor=0.95, field2=1.1, lamps=(2, True),
                                 units="meters", opening=(0.3, 0.6, 0.0), tilt="INCLUDE")),
    "c_1995_bilateral_0_180.ies": ("LM-63-1995", "C", "bilateral 0-180",
                                   dict(multiplier=1.0, ballast_factor=1.0, field2=1.0,
                                        lamps=(1, False), units="meters",
                                        opening=(0.2, 0.2, 0.1), tilt="c_1995.tilt")),
    "c_2002_bilateral_90_270.ies": ("LM-63-2002", "C", "bilateral 90-270",
                                    dict(multiplier=1.5, ballast_factor=0.9, field2=1.0,
                                         lamps=(2, True), units="meters",
                                         opening=(0.1, 0.5, 0.0), tilt="NONE")),
    "c_2002_downlight_0_90.ies": ("LM-63-2002", "C", "quadrant",
                                  dict(multiplier=1.0, ballast_factor=1.0, field2=1.0,
                                       lamps=(1, True), units="meters", opening=(0.0, 0.0, 0.0),
                                       tilt="NONE", gammas=np.arange(0.0, 91.0, 5.0))),
    "c_2002_pair_0_180.ies": ("LM-63-2002", "C", "bilateral 0-180",
                              dict(multiplier=1.0, ballast_factor=1.0, field2=1.0,
                                   lamps=(1, True), units="meters", opening=(0.0, 0.0, 0.0),
                                   tilt="NONE")),
    "c_2019_none.ies": ("LM-63-2019", "C", "none",
                        dict(multiplier=1.0, ballast_factor=1.0, field2=1.1, lamps=(1, False),
                             units="meters", opening=(0.0, 0.0, 0.0), tilt="INCLUDE")),
    "b_2002_lateral.ies": ("LM-63-2002", "B", "lateral",
                           dict(multiplier=1.0, ballast_factor=1.0, field2=1.0, lamps=(1, True),
                                units="meters", opening=(0.4, 0.4, 0.0), tilt="NONE")),
    "b_2019_none.ies": ("LM-63-2019", "B", "none",
                        dict(multiplier=10.0, ballast_factor=1.0, field2=1.00001, lamps=(1, False),
                             units="meters", opening=(0.0, 0.0, 0.0), tilt="NONE")),
    "a_1995_lateral.ies": ("LM-63-1995", "A", "lateral",
                           dict(multiplier=1.0, ballast_factor=0.85, field2=1.0, lamps=(1, True),
                                units="feet", opening=(1.0, 2.0, 0.0), tilt="NONE")),
    "a_2002_none.ies": ("LM-63-2002", "A", "none",
                        dict(multiplier=1.0, ballast_factor=1.0, field2=1.0, lamps=(1, False),
                             units="meters", opening=(0.0, 0.0, 0.0), tilt="NONE")),
}


def _factor(version: str, field2: float) -> float:
    """What multiplies the stored values besides multiplier and ballast factor."""
    return field2 if version in ("LM-63-1986", "LM-63-1991") else 1.0


def _ies_grid(kind: str, symmetry: str, gammas=GAMMAS):
    """(horizontal, vertical, absolute candela (n_h, n_v)) of one IES file."""
    if kind == "C":
        h = np.asarray(IES_PLANES[symmetry], float)
        v = np.asarray(gammas, dtype=float)
        return h, v, type_c_intensity(symmetry, h[:, None], v[None, :])
    lateral = symmetry == "lateral"
    h = np.arange(0.0 if lateral else -90.0, 91.0, 15.0)
    v = np.arange(-90.0, 91.0, 15.0 if kind == "A" or lateral else 30.0)
    if kind == "B":   # lat = H, lon = V
        return h, v, type_ab_intensity(False, h[:, None], v[None, :])
    return h, v, type_ab_intensity(lateral, v[None, :], h[:, None])  # lat = V, lon = H


def ies_file(name: str) -> tuple[str, dict, dict]:
    """(text, manifest entry, {extra file name: text}) of one IES file."""
    version, kind, symmetry, hd = IES_FILES[name]
    h, v, cd = _ies_grid(kind, symmetry, hd.get("gammas", GAMMAS))
    scale = hd["multiplier"] * hd["ballast_factor"] * _factor(version, hd["field2"])
    lamps, relative = hd["lamps"]
    flux = analytic_flux({"type": kind, "symmetry": symmetry,
                          "vertical_range": [float(v[0]), float(v[-1])]})
    # rated lamps for a light output ratio of 0.8 (absolute photometry: lumens = -1)
    lumens = round(flux / hd["ballast_factor"] / LOR / lamps) if relative else -1
    keywords = ([("", f"Synthetic {kind} luminaire, {symmetry}, usdgonio test corpus")]
                if version == "LM-63-1986" else
                [("TEST", f"GEN-{name}"), ("TESTLAB", "usdgonio generated corpus"),
                 ("ISSUEDATE", "2026-01-01"), ("MANUFAC", "usdgonio"),
                 ("LUMINAIRE", f"analytic Type {kind} {symmetry}"),
                 ("OTHER", "piecewise linear in both angles: the table is exact")])
    tilt_mode = hd["tilt"]
    extra = {}
    if tilt_mode not in ("NONE", "INCLUDE"):
        extra[tilt_mode] = format_tilt(TILT)
    text = format_ies(vertical_deg=v, horizontal_deg=h, values=cd / scale,
                      photometric_type=kind, version=version, keywords=keywords, n_lamps=lamps,
                      lumens_per_lamp=lumens, multiplier=hd["multiplier"],
                      ballast_factor=hd["ballast_factor"], field2=hd["field2"],
                      input_watts=25.0, opening_m=hd["opening"], units=hd["units"],
                      tilt=None if tilt_mode == "NONE" else TILT,
                      tilt_file=None if tilt_mode in ("NONE", "INCLUDE") else tilt_mode)
    entry = {"file": f"ies/{name}", "format": "IES", "version": version, "type": kind,
             "symmetry": symmetry, "n_horiz": int(h.size), "n_vert": int(v.size),
             "vertical_range": [float(v[0]), float(v[-1])],
             "multiplier": hd["multiplier"], "ballast_factor": hd["ballast_factor"],
             "scale": scale, "rated_lumens": None if lumens == -1 else lamps * lumens,
             "units": hd["units"], "opening_m": list(hd["opening"]), "tilt": tilt_mode,
             "candela_max": float(cd.max()), "warns": []}
    entry["flux_lm"] = analytic_flux(entry)
    return text, entry, extra


# ------------------------------------------------------------------------------- EULUMDAT
#: name: (Isym, conversion factor, options of :func:`ldt_text`)
LDT_FILES = {
    "isym0_none.ldt": (0, 1.0, {}),
    "isym1_rotational.ldt": (1, 1.0, {}),
    "isym1_mc1_negative_lamps.ldt": (1, 1.0, dict(mc=1, dc=0.0, n_lamps=-1)),
    "isym2_pair_0_180.ldt": (2, 1.0, {}),
    "isym2_non_equidistant_to_140.ldt": (2, 1.0, dict(
        gammas=[0, 5, 10, 20, 35, 50, 70, 90, 100, 115, 125, 140], dg=0.0)),
    "isym3_90_270.ldt": (3, 1.5, {}),
    "isym4_quadrant.ldt": (4, 0.8, {}),
    "isym4_two_lamp_sets.ldt": (4, 1.0, dict(second_set_lm=2500.0)),
}
LDT_SYMMETRY = {0: "none", 1: "rotational", 2: "bilateral 0-180", 3: "bilateral 90-270",
                4: "quadrant"}
#: warnings the reader must give per variant (substrings)
LDT_WARNINGS = {"isym1_mc1_negative_lamps.ldt": ["negative number of lamps"],
                "isym4_two_lamp_sets.ldt": ["2 lamp sets"]}


def _ldt_stored_planes(isym: int, mc: int, dc: float) -> list[float]:
    c = [i * dc for i in range(mc)]
    return {0: c, 1: c[:1], 2: c[:mc // 2 + 1], 4: c[:mc // 4 + 1],
            3: [c[(3 * mc // 4 + i) % mc] for i in range(mc // 2 + 1)]}[isym]


def ldt_text(isym: int, factor: float, name: str, *, mc: int = 24, dc: float = 15.0,
             gammas=GAMMAS, dg: float = 15.0, n_lamps: int = 1,
             second_set_lm: float | None = None) -> tuple[str, dict]:
    """(EULUMDAT text, manifest entry) of the Type C distribution of symmetry ``isym``: ``mc``
    planes ``dc`` apart (``dc`` 0: declared non-equidistant), the gamma list (``dg`` 0 likewise),
    lamp set 1 sized for a light output ratio (luminaire flux / lamp flux) of 0.8, an optional
    second lamp set. Line 23 (LORL) holds flux / (lamp flux x conversion factor), as the reader
    computes it."""
    symmetry = LDT_SYMMETRY[isym]
    gammas = np.asarray(gammas, dtype=float)
    entry = {"format": "LDT", "type": "C", "symmetry": symmetry,
             "vertical_range": [float(gammas[0]), float(gammas[-1])]}
    flux_lm = analytic_flux(entry)
    flux = float(round(flux_lm / LOR))
    planes = np.asarray(_ldt_stored_planes(isym, mc, dc))
    cd = type_c_intensity(symmetry, planes[:, None], gammas[None, :])
    per_klm = cd / (flux / 1000.0 * factor)
    entry.update({"file": f"ldt/{name}", "isym": isym, "mc": mc,
                  "n_stored_planes": int(planes.size), "n_vert": int(gammas.size),
                  "stored_c_range": [float(planes[0]), float(planes[-1])],
                  "rated_lumens": flux, "multiplier": factor, "scale": flux / 1000.0 * factor,
                  "candela_max": float(cd.max()), "flux_lm": flux_lm,
                  "warns": LDT_WARNINGS.get(name, [])})
    lorl = 100.0 * flux_lm / (flux * factor)
    sets = [(n_lamps, flux)] + ([(1, second_set_lm)] if second_set_lm else [])
    lines = ["usdgonio generated corpus", "1" if isym == 1 else "3", str(isym), str(mc),
             f"{dc:g}", str(gammas.size), f"{dg:g}", f"GEN-{name}", f"analytic Type C {symmetry}",
             f"GEN-{isym}", name, "2026-01-01 usdgonio",
             "600", "0" if isym == 1 else "300", "80",       # luminaire length, width, height
             "400", "0" if isym == 1 else "200",             # luminous area length, width
             "0", "0", "0", "0",                             # luminous heights C0..C270
             "50", f"{lorl:.1f}", f"{factor:g}", "0", str(len(sets))]
    for k, (lamps, lm) in enumerate(sets):
        lines += [str(lamps), f"LED module {k + 1}", f"{lm:g}", "4000 K", "80", "30"]
    lines += ["0.5"] * 10                                    # direct ratios
    lines += [f"{i * dc:g}" for i in range(mc)]
    lines += [f"{g:g}" for g in gammas]
    lines += [f"{v:.7g}" for v in per_klm.ravel()]
    return "\r\n".join(lines) + "\r\n", entry


# ----------------------------------------------------------------------------------- corpus
def corpus_files() -> dict[str, bytes]:
    """Every file of the corpus, relative path -> bytes (``manifest.json`` included)."""
    files, entries = {}, []
    for name in IES_FILES:
        text, entry, extra = ies_file(name)
        files[entry["file"]] = text.encode("utf-8")
        files.update({f"ies/{k}": v.encode("utf-8") for k, v in extra.items()})
        entries.append(entry)
    for name, (isym, factor, options) in LDT_FILES.items():
        text, entry = ldt_text(isym, factor, name, **options)
        files[entry["file"]] = text.encode("utf-8")
        entries.append(entry)
    manifest = {"about": "generated by tests/photometry_corpus.py: analytic distributions, "
                         "expected values in closed form", "files": entries}
    files["manifest.json"] = (json.dumps(manifest, indent=1, sort_keys=True) + "\n").encode()
    return files


def write_corpus(root: Path = ROOT) -> None:
    for rel, data in corpus_files().items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)


if __name__ == "__main__":
    write_corpus()
    print(f"wrote {ROOT}")
