"""Issue 15's benchmark: time per frame of every ``raymarch`` mode on the peer scene,
against VTK's same mode where VTK has one, with the two images compared.

    python benchmarks/peer/modes_compare.py [--quick] [--out docs/benchmarks] [--no-vtk] [--modes a,b]
    python benchmarks/peer/modes_compare.py --report-only     # the fragment again, from modes.json

Every mode runs in a process of its own (``--child MODE``): it builds mitvol's peer
scene (:func:`benchmarks.peer.peer_mitvol.peer_scene`) and VTK's
(:class:`benchmarks.peer.vtk_peer.VtkPeer`) for that mode, renders each once (the
first frame, which compiles: timed apart), then alternates the renderers' frames,
each after the same small camera move (an orbit about the vertical axis through the
cube's centre), and takes medians; the speed-up is the median of the per-frame ratios.
mitvol's frames are timed by :func:`benchmarks.common.timing.time_frame` (the camera
move inside the timed window), VTK's by its render call. The images compared are
rendered at the peer camera afterwards.

VTK 9.7's ``vtkFixedPointVolumeRayCastMapper`` has composite, MIP, MinIP and (by its
setter) additive; average and iso-surfaces are ``vtkGPUVolumeRayCastMapper``'s, here on
OSMesa's llvmpipe (the CPU). The transfer functions are set so that both renderers
compute the same image (see ``CASES``). ``average`` is also checked against the exact
float64 mean of :func:`mitvol.reference.project` on a subset of the pixel-centre rays.

Writes ``modes.json``, ``modes_vtk.png`` and the fragment ``35-modes.md`` into
``--out``; ``make bench`` then assembles the report. Without VTK (or with
``--no-vtk``) it measures mitvol's side alone and says so in the fragment.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
if __package__ in (None, ""):               # run as a script: import the suite as the package it is
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

MODES = ("composite", "mip", "minip", "average", "additive", "attenuated_mip", "iso")
FULL = {"res": 512, "n": 256, "runs": 7}
QUICK = {"res": 96, "n": 64, "runs": 5}
ORBIT_DEG = 0.4                               # camera move between frames, degrees about +z

GREY = ((0.0, (0.0, 0.0, 0.0)), (0.5, (0.5, 0.5, 0.5)), (1.0, (1.0, 1.0, 1.0)))
ISO_VALUE = 0.5
ISO_COLOUR = (0.9, 0.7, 0.4)
ADDITIVE_ALPHA = 1.0 / 600                    # per step of 1/512: Σα stays below 1 on the longest chord


def windowed(colours, lo, hi):
    """The colour points of ``colours`` (positions in [0, 1]) placed on the window [lo, hi]:
    VTK's colour transfer function for mitvol's windowed colour map (both clamp outside)."""
    return tuple((lo + x * (hi - lo), rgb) for x, rgb in colours)


def cases(data) -> dict:
    """Per mode: mitvol's integrator properties, transfer function, background and
    shading, and the VTK renderers that compute the same image (``peers``)."""
    from benchmarks.peer.peer import COLOURS, STEP
    lo, hi = float(data.min()), float(data.max())
    opaque = ((0.0, 1.0), (1.0, 1.0))
    out = {
        "composite": {"integrator": {}, "transfer": None, "background": 1.0, "window": None,
                      "peers": [{"mapper": "fixed_point", "blend": "Composite"}],
                      "how": "the peer suite's transfer function, unchanged, in both"},
        "mip": {"integrator": {"mode": "mip", "window_min": 0.3, "window_max": 1.0}, "window": (0.3, 1.0),
                "transfer": ("peer", COLOURS), "background": 1.0,
                "peers": [{"mapper": "fixed_point", "blend": "MaximumIntensity",
                           "colours": windowed(COLOURS, 0.3, 1.0), "opacity": opaque}],
                "how": "window [0.3, 1]; VTK's colour points moved onto the window, opacity 1"},
        "minip": {"integrator": {"mode": "minip", "window_min": 0.0, "window_max": 0.5}, "window": (0.0, 0.5),
                  "transfer": ("peer", COLOURS), "background": 1.0,
                  "peers": [{"mapper": "fixed_point", "blend": "MinimumIntensity",
                             "colours": windowed(COLOURS, 0.0, 0.5), "opacity": opaque}],
                  "how": "window [0, 0.5]; VTK's colour points moved onto the window, opacity 1"},
        "average": {"integrator": {"mode": "average", "window_min": lo, "window_max": hi}, "window": (lo, hi),
                    "transfer": ("grey", GREY), "background": 1.0,
                    "peers": [{"mapper": "gpu", "blend": "AverageIntensity", "colours": windowed(GREY, lo, hi),
                               "opacity": opaque}],
                    "how": "grey ramp on the data's range (VTK's GPU average is grey: the mean of "
                           "opacity × value normalised to that range), opacity 1"},
        "additive": {"integrator": {"mode": "additive"}, "window": None,
                     "transfer": ("grey", GREY, ((0.0, ADDITIVE_ALPHA), (1.0, ADDITIVE_ALPHA)), STEP),
                     "background": 0.0,
                     "peers": [{"mapper": "fixed_point", "blend": "Additive", "colours": GREY,
                                "opacity": ((0.0, ADDITIVE_ALPHA), (1.0, ADDITIVE_ALPHA)), "unit_distance": STEP},
                               {"mapper": "gpu", "blend": "Additive", "colours": GREY,
                                "opacity": ((0.0, ADDITIVE_ALPHA), (1.0, ADDITIVE_ALPHA)), "unit_distance": STEP}],
                     "how": f"grey ramp, opacity {ADDITIVE_ALPHA:.5f} per step of 1/512 (unit distance = step), "
                            "black background: mitvol's Σα·c and VTK GPU's Σ opacity × value are then the same sum"},
        "attenuated_mip": {"integrator": {"mode": "attenuated_mip", "window_min": 0.3, "window_max": 1.0,
                                          "attenuation": 0.05}, "window": (0.3, 1.0),
                           "transfer": ("peer", COLOURS), "background": 1.0, "peers": [],
                           "how": "window [0.3, 1], attenuation 0.05 per voxel; no VTK mapper has this mode"},
        "iso": {"integrator": {"mode": "iso", "iso_value": ISO_VALUE, "iso_colour": list(ISO_COLOUR),
                               "iso_opacity": 1.0}, "window": None,
                "transfer": None, "background": 1.0, "shaded": True,
                "peers": [{"mapper": "gpu", "blend": "IsoSurface", "shaded": True, "iso_values": (ISO_VALUE,),
                           "colours": ((0.0, ISO_COLOUR), (1.0, ISO_COLOUR)), "opacity": opaque}],
                "how": f"level {ISO_VALUE}, colour {ISO_COLOUR}, opacity 1, Blinn–Phong (the peer suite's "
                       "shaded parameters) under a headlight in both"},
    }
    return out


def peer_label(peer: dict) -> str:
    kind = "fixed-point" if peer["mapper"] == "fixed_point" else "GPU (llvmpipe)"
    return f"VTK {kind} {peer['blend']}"


# ---------------------------------------------------------------------- one mode, in its own process


def orbit_eye(degrees: float):
    from benchmarks.peer.peer import CENTRE, EYE
    a = math.radians(degrees)
    x, y = EYE[0] - CENTRE[0], EYE[1] - CENTRE[1]
    return (CENTRE[0] + x * math.cos(a) - y * math.sin(a), CENTRE[1] + x * math.sin(a) + y * math.cos(a), EYE[2])


def mitvol_transfer(spec, n):
    import mitvol.transfer as tf
    if spec is None:
        return None
    colours = dict(zip(("low", "mid", "high"), (c for _, c in spec[1])))
    opacity = spec[2] if len(spec) > 2 else ((0.0, 1.0), (1.0, 1.0))
    unit = spec[3] if len(spec) > 3 else 1.0 / n
    return tf.ThreeColour(**colours, mid_position=spec[1][1][0], opacity=[list(p) for p in opacity],
                          opacity_unit="alpha", unit_distance=unit)


SILHOUETTE_PX = 2                             # pixels either side of the cube's outline left out of "away"


def away_from_silhouette(res: int, margin: int = SILHOUETTE_PX) -> np.ndarray:
    """Pixels whose every neighbour within ``margin`` pixels is on the same side of the
    cube's outline (pixel-centre rays against the unit cube, float64): where the two
    tools' half-voxel difference of extent and mitvol's in-pixel ray positions do not
    reach."""
    from numpy.lib.stride_tricks import sliding_window_view

    from mitvol import reference as R
    from benchmarks.peer.peer import CENTRE, EYE, FOV, UP
    o, d = R.pixel_rays(res, res, R.look_at(EYE, CENTRE, UP), FOV, fov_axis="y")
    box = R.translate(CENTRE) @ R.scale(0.5)
    hit = R.box_chord(o.reshape(-1, 3), d.reshape(-1, 3), box)[2].reshape(res, res)
    padded = np.pad(hit, margin, mode="edge")
    windows = sliding_window_view(padded, (2 * margin + 1, 2 * margin + 1))
    return windows.all(axis=(-1, -2)) | ~windows.any(axis=(-1, -2))


def image_diff(a: np.ndarray, b: np.ndarray, away: np.ndarray) -> dict:
    d = np.abs(a.astype(np.float64) - b.astype(np.float64))
    return {"mean_abs_diff": float(d.mean()), "rmse": float(np.sqrt((d ** 2).mean())),
            "p99_abs_diff": float(np.quantile(d, 0.99)), "max_abs_diff": float(d.max()),
            "pixels_over_0.1": float((d.max(axis=-1) > 0.1).mean()),
            "mean_abs_diff_away": float(d[away].mean()), "rmse_away": float(np.sqrt((d[away] ** 2).mean())),
            "away_fraction": float(away.mean())}


def average_against_reference(scene, data, window, res, stride) -> dict:
    """mitvol's average (grey map: the pixel is the windowed mean) against the exact mean
    of the trilinear field over each chord, on the pixel-centre rays of every ``stride``-th
    pixel in each direction."""
    from mitvol import reference as R
    from mitvol.integrators.rays import march_rays
    from benchmarks.peer.peer import CENTRE, EYE, FOV, UP

    o, d = R.pixel_rays(res, res, R.look_at(EYE, CENTRE, UP), FOV, fov_axis="y")
    o, d = o[::stride, ::stride].reshape(-1, 3), d[::stride, ::stride].reshape(-1, 3)
    o32, d32 = o.astype(np.float32), d.astype(np.float32)          # the rays marched, exactly
    L, _ = march_rays(scene, o32, d32)
    box = R.translate(CENTRE) @ R.scale(0.5)                        # the unit cube
    mean, hit = R.project(data, box, o32.astype(np.float64), d32.astype(np.float64), "mean")
    lo, hi = window
    want = np.clip((mean[hit] - lo) / (hi - lo), 0.0, 1.0)
    err = np.abs(L[hit, 0].astype(np.float64) - want) * (hi - lo)   # in the data's units
    return {"rays": int(hit.sum()), "stride": stride, "max_error": float(err.max()), "mean_error": float(err.mean())}


def run_child(mode: str, res: int, n: int, runs: int, tmp: Path, use_vtk: bool) -> dict:
    from mitvol.llvm import select_libllvm
    select_libllvm()
    import drjit as dr
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import mitvol  # noqa: F401
    from mitvol.volumes.procedural import marschner_lobb

    from benchmarks.common import machine
    from benchmarks.common.timing import time_frame
    from benchmarks.peer.peer import AMBIENT, DIFFUSE, EYE, CENTRE, SHININESS, SPECULAR, UP
    from benchmarks.peer.peer_mitvol import peer_scene

    data = marschner_lobb(n)
    case = cases(data)[mode]
    shading = ({"type": "blinn_phong", "k_a": AMBIENT, "k_d": DIFFUSE, "k_s": SPECULAR, "shininess": SHININESS}
               if case.get("shaded") else None)
    scene = peer_scene(data, res=res, transfer=mitvol_transfer(case["transfer"], n), integrator=case["integrator"],
                       background=case["background"], shading=shading, headlight=shading is not None)
    sensor_params = mi.traverse(scene.sensors()[0])

    def move(eye):
        def update():
            sensor_params["to_world"] = mi.Transform4f().look_at(list(eye), list(CENTRE), list(UP))
            sensor_params.update()
            dr.make_opaque(sensor_params["to_world"])
        return update

    peers, skipped = [], []
    if use_vtk:
        from benchmarks.peer.vtk_peer import VtkPeer
        for spec in case["peers"]:
            kw = {k: v for k, v in spec.items() if k in ("mapper", "blend", "colours", "opacity", "unit_distance",
                                                         "iso_values")}
            try:
                peers.append((spec, VtkPeer(data, spec.get("shaded", False), res,
                                            background=(case["background"],) * 3, **kw)))
            except Exception as e:                          # a mapper that cannot run here: say why
                skipped.append({"peer": peer_label(spec), "reason": f"{type(e).__name__}: {e}"})

    move(EYE)()                                           # the camera opaque from the start: moves compile nothing
    _, first = time_frame(scene)                          # compiles (or loads from the kernel cache)
    _, warm = time_frame(scene, seed=1, update=move(orbit_eye(0.5 * ORBIT_DEG)))
    for _, p in peers:
        p.set_eye(orbit_eye(0.5 * ORBIT_DEG))
        p.frame()
    ours, theirs, compiled = [], [[] for _ in peers], 0
    for i in range(runs):
        eye = orbit_eye(ORBIT_DEG * (i + 1))
        _, t = time_frame(scene, seed=2 + i, update=move(eye))
        ours.append(t["wall_s"])
        compiled += t["kernels_compiled"]
        for k, (_, p) in enumerate(peers):
            p.set_eye(eye)
            theirs[k].append(p.frame())

    move(EYE)()
    image = np.clip(np.array(mi.render(scene, seed=99))[..., :3], 0.0, 1.0).astype(np.float32)
    np.save(tmp / f"{mode}_mitvol.npy", image)
    away = away_from_silhouette(res)
    out = {"mode": mode, "res": res, "n": n, "runs": runs, "how": case["how"], "window": case["window"],
           "machine": machine.describe(),
           "mitvol": {"median_s": statistics.median(ours), "runs_s": ours, "first_frame_s": first["wall_s"],
                      "compile_s": first["compile_s"], "kernels_compiled_first": first["kernels_compiled"],
                      "kernels_from_disk_first": first["kernels_from_disk"],
                      "kernels_compiled_second": warm["kernels_compiled"],
                      "kernels_compiled_steady": compiled, "march_ops": first["slowest_kernel_ops"]},
           "peers": [], "skipped": skipped}
    for k, (spec, p) in enumerate(peers):
        p.set_eye(EYE)
        p.frame()
        ref = p.image()
        np.save(tmp / f"{mode}_vtk{k}.npy", ref)
        ratios = [b / a for a, b in zip(ours, theirs[k])]
        out["peers"].append({"label": peer_label(spec), "mapper": spec["mapper"], "blend": spec["blend"],
                             "median_s": statistics.median(theirs[k]), "runs_s": theirs[k],
                             "first_frame_s": p.first_frame_s, "speedup": statistics.median(ratios),
                             "image": f"{mode}_vtk{k}.npy", **image_diff(image, ref, away)})
    if mode == "additive" and peers and any(s["mapper"] == "fixed_point" for s, _ in peers):
        # Does VTK's fixed-point caster blend additively at all? Its composite image, same transfer.
        spec = next(s for s, _ in peers if s["mapper"] == "fixed_point")
        kw = {k: v for k, v in spec.items() if k in ("colours", "opacity", "unit_distance")}
        from benchmarks.peer.vtk_peer import VtkPeer
        comp = VtkPeer(data, False, res, blend="Composite", background=(0.0,) * 3, **kw).image()
        additive = np.load(tmp / f"{mode}_vtk{[s['mapper'] for s, _ in peers].index('fixed_point')}.npy")
        out["fixed_point_additive_vs_its_composite_max_diff"] = float(np.abs(additive - comp).max())
    if mode == "average":
        out["reference"] = average_against_reference(scene, data, case["window"], res, max(res // 32, 1))
    return out


# ---------------------------------------------------------------------- the report


def figure(out: Path, results: list, tmp: Path):
    """One row per mode: mitvol, then each VTK renderer it was compared with."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    cols = max(1 + len(r["peers"]) for r in results)
    fig, axes = plt.subplots(len(results), cols, figsize=(2.3 * cols, 2.3 * len(results)), squeeze=False)
    for row, r in zip(axes, results):
        panels = [("mitvol " + r["mode"], np.load(tmp / f"{r['mode']}_mitvol.npy"))]
        panels += [(p["label"].replace("VTK ", "VTK\n", 1), np.load(tmp / p["image"])) for p in r["peers"]]
        for ax, (title, img) in zip(row, panels + [(None, None)] * (cols - len(panels))):
            ax.axis("off")
            if title is not None:
                step = max(img.shape[0] // 256, 1)
                ax.imshow(np.clip(img[::step, ::step], 0, 1), interpolation="antialiased")
                ax.set_title(title, fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "modes_vtk.png", dpi=110)
    plt.close(fig)


def ms(x: float) -> str:
    return f"{x * 1e3:.0f} ms" if x >= 0.0095 else f"{x * 1e3:.1f} ms"


def fragment(res: dict) -> str:
    from benchmarks.common import machine
    rows = res["results"]
    m = rows[0]["machine"]
    size = f"{rows[0]['res']}×{rows[0]['res']}, a {rows[0]['n']}³ Marschner–Lobb volume"
    quick = " (the `--quick` size: a smoke run, not the peer scene's size)" if res["quick"] else ""
    lines = ["## Rendering modes against VTK", "", machine.markdown(m), "",
             f"CPU: {m['cpu']}; ISA {m.get('isa', '?')} with {m.get('simd') or '?'}; Dr.Jit's LLVM backend "
             f"compiles {m.get('simd_lanes', '?')} float32 lanes per vector (target `{m.get('llvm_target_cpu', '?')}`). "
             "VTK's fixed-point caster runs on the same cores (all threads), its GPU mapper on Mesa's llvmpipe "
             "(also the CPU).", "",
             f"The peer scene ({size}{quick}; eye (2.2, 1.8, 2.6), 35°, trilinear, step 1/512 of the side, jitter "
             "off), one process per mode, run by `benchmarks/peer/modes_compare.py`. In each, both renderers render "
             "once first (mitvol compiles the mode's kernels there, from an empty kernel cache; VTK builds its "
             "tables or compiles its shaders), then their frames alternate, each after the same camera move of "
             f"{ORBIT_DEG}° about the vertical axis through the cube's centre; times are medians of "
             f"{rows[0]['runs']} frames and the speed-up is the median of the per-frame ratios VTK / mitvol (above 1: "
             "mitvol is faster). The images are compared at the peer camera: mean absolute difference and RMSE "
             "over all pixels and channels (values in [0, 1]), and the mean absolute difference *away from the "
             f"silhouette* (the pixels farther than {SILHOUETTE_PX} pixels from the cube's outline, where the two "
             "tools' half-voxel difference in extent does not reach).", ""]
    if not res["vtk"]:
        lines += [f"**VTK was not measured in this run** ({res['vtk_reason']}): mitvol's times alone.", ""]
    lines += ["| mode | mitvol | VTK renderer | VTK | speed-up | mean abs. difference | RMSE | away from the silhouette |",
              "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        mv = ms(r["mitvol"]["median_s"])
        if not r["peers"]:
            reason = "no VTK mapper has this mode" if r["mode"] == "attenuated_mip" else "not measured"
            if r["skipped"]:
                reason = "; ".join(f"{s['peer']}: {s['reason']}" for s in r["skipped"])
            lines.append(f"| `{r['mode']}` | {mv} | — ({reason}) | | | | | |")
        for k, p in enumerate(r["peers"]):
            lines.append(f"| {'`' + r['mode'] + '`' if k == 0 else ''} | {mv if k == 0 else ''} | {p['label']} | "
                         f"{ms(p['median_s'])} | **{p['speedup']:.2f}×** | {p['mean_abs_diff']:.4f} | {p['rmse']:.4f} | "
                         f"{p['mean_abs_diff_away']:.4f} |")
    loads = [r["machine"]["load_average"][0] for r in rows if r["machine"].get("load_average")]
    spread = max(max(r["mitvol"]["runs_s"]) / min(r["mitvol"]["runs_s"]) for r in rows)
    if loads:
        lines += ["", f"The cores were shared with other work: the 1-minute load average was {min(loads):.1f}–"
                  f"{max(loads):.1f} on {m['cores']} cores at the start of the modes' processes, and one renderer's "
                  f"frames varied by up to {spread:.1f}× within a mode. The speed-ups, taken frame by frame between "
                  "alternating frames that saw the same load, are the figures to read; the absolute times less so."]
    lines += ["", "First frames and kernels (mitvol's compile time kept apart from the medians above):", "",
              "| mode | mitvol first frame | of which compiling | kernels compiled | compiled in the timed frames | VTK first frame | load average at the start |",
              "|---|---|---|---|---|---|---|"]
    for r in rows:
        mv = r["mitvol"]
        vtk_first = ", ".join(f"{ms(p['first_frame_s'])} ({'fixed-point' if p['mapper'] == 'fixed_point' else 'GPU'})"
                              for p in r["peers"]) or "—"
        load = r["machine"].get("load_average") or [float("nan")]
        lines.append(f"| `{r['mode']}` | {ms(mv['first_frame_s'])} | {ms(mv['compile_s'])} | "
                     f"{mv['kernels_compiled_first']} | {mv['kernels_compiled_steady']} | {vtk_first} | {load[0]:.1f} |")
    lines += ["", "![each mode: mitvol left, the VTK renderers it is compared with to the right]"
              "(benchmarks/modes_vtk.png)", "", "How each pair is made to compute the same image:", ""]
    for r in rows:
        lines.append(f"- `{r['mode']}`: {r['how']}.")
    add = next((r for r in rows if r["mode"] == "additive"), None)
    if add is not None and "fixed_point_additive_vs_its_composite_max_diff" in add:
        same = add["fixed_point_additive_vs_its_composite_max_diff"]
        if same == 0.0:
            lines += ["", "**VTK's fixed-point `Additive` is compositing.** `SetBlendModeToAdditive` is accepted (no "
                      "error, unlike `AverageIntensity`), but its image is bit-identical to the same mapper's "
                      "`Composite` image with the same transfer function: VTK 9.7's fixed-point caster renders "
                      "additive as composite. Its time is therefore a composite frame's, and its difference from "
                      "mitvol's additive image is that of compositing against summing; the like-for-like additive "
                      "comparison is the GPU mapper's."]
        else:
            lines += ["", f"VTK's fixed-point `Additive` image differs from the same mapper's `Composite` image "
                      f"(same transfer function) by at most {same:.1e}."]
    avg = next((r for r in rows if r["mode"] == "average" and "reference" in r), None)
    if avg is not None:
        ref = avg["reference"]
        lines += ["", f"**`average` against the exact reference.** On the {ref['rays']} pixel-centre rays that cross "
                  f"the volume among those of one pixel in {ref['stride']} each way, marched by `mitvol.integrators.rays.march_rays`, mitvol's mean "
                  "differs from `mitvol.reference.project(..., \"mean\")` (the float64 integral of the trilinear "
                  f"field over each chord, divided by its length) by at most {ref['max_error']:.1e} "
                  f"(mean {ref['mean_error']:.1e}) in the data's units."]
    lines += ["", "The differences that remain are the two tools' conventions, as in the peer comparison: VTK's "
              "volume ends at its outermost sample points, half a voxel inside mitvol's cube (a ring at the "
              "silhouette); mitvol takes one camera ray at a random position in each pixel (1 sample per pixel), "
              "VTK the pixel centre; VTK writes 8-bit colour and quantises scalars (fixed-point) or samples a "
              "texture (GPU). The GPU mapper's iso-surface is shaded at the first sample past the level (mitvol "
              "refines the crossing), with its own gradient, and lit on both sides (the renderer's two-sided "
              "lighting), where mitvol's `blinn_phong` lights one side (n = −∇v: the diffuse and specular terms "
              "vanish where n faces away from the light): the surface's underside, seen from its high-value side, "
              "is ambient-only in mitvol and lit in VTK, which is most of the larger `iso` differences. "
              "The GPU mapper runs on llvmpipe, Mesa's CPU rasteriser: its times are not a GPU's.", ""]
    return "\n".join(lines)


def vtk_status() -> tuple[bool, str]:
    try:
        import vtk  # noqa: F401
    except ImportError as e:
        return False, f"VTK is not installed ({e}); `make bench` installs it"
    return True, ""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help=f"small scene, few frames (a smoke run): {QUICK}")
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks"), help="where results and the fragment go")
    ap.add_argument("--no-vtk", action="store_true", help="measure mitvol alone")
    ap.add_argument("--modes", default=",".join(MODES), help="comma-separated subset of " + ",".join(MODES))
    ap.add_argument("--report-only", action="store_true",
                    help="rewrite 35-modes.md from the modes.json in --out, without measuring")
    ap.add_argument("--child", help=argparse.SUPPRESS)          # internal: one mode, in this process
    ap.add_argument("--tmp", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    size = QUICK if args.quick else FULL
    use_vtk, reason = vtk_status()
    if args.no_vtk:
        use_vtk, reason = False, "--no-vtk"

    if args.report_only:
        out = Path(args.out)
        (out / "35-modes.md").write_text(fragment(json.loads((out / "modes.json").read_text())))
        return 0
    if args.child:
        res = run_child(args.child, size["res"], size["n"], size["runs"], Path(args.tmp), use_vtk)
        (Path(args.tmp) / f"{args.child}.json").write_text(json.dumps(res))
        return 0

    modes = [m for m in args.modes.split(",") if m]
    bad = [m for m in modes if m not in MODES]
    if bad:
        print(f"modes_compare.py: --modes {bad[0]!r} is invalid: expected a subset of {','.join(MODES)}",
              file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for mode in modes:
            cmd = [sys.executable, str(Path(__file__).resolve()), "--child", mode, "--tmp", tmp]
            cmd += ["--quick"] * args.quick + ["--no-vtk"] * args.no_vtk
            print(f"modes_compare: {mode} ...", file=sys.stderr, flush=True)
            # An empty kernel cache per mode: its first frame compiles, so that the compile time
            # reported is LLVM's, not a load from an earlier run's cache
            env = dict(os.environ, DRJIT_CACHE_DIR=str(Path(tmp) / f"kernels-{mode}"))
            run = subprocess.run(cmd, capture_output=True, text=True, env=env)
            if run.returncode != 0:
                print(run.stdout[-2000:], run.stderr[-4000:], file=sys.stderr)
                print(f"modes_compare.py: mode {mode!r} failed (exit status {run.returncode})", file=sys.stderr)
                return 1
            results.append(json.loads((Path(tmp) / f"{mode}.json").read_text()))
            r = results[-1]
            print(f"  mitvol {r['mitvol']['median_s'] * 1e3:.1f} ms"
                  + "".join(f"; {p['label']} {p['median_s'] * 1e3:.1f} ms ({p['speedup']:.2f}x, mean abs diff "
                            f"{p['mean_abs_diff']:.4f})" for p in r["peers"])
                  + "".join(f"; {s['peer']} skipped: {s['reason']}" for s in r["skipped"]), file=sys.stderr)
        figure(out, results, Path(tmp))
    summary = {"quick": args.quick, "vtk": use_vtk, "vtk_reason": reason, "results": results}
    (out / "35-modes.md").write_text(fragment(summary))
    (out / "modes.json").write_text(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
