"""The benchmark's fixed scenes, each described once and built twice: as a Mitsuba
scene (for ``raymarch`` and ``volpath``) and as a :mod:`mitvol.reference` medium
(the float64 truth), so that the two cannot drift apart.

==================  ==============  =============================================================
name                kind            what
==================  ==============  =============================================================
``homogeneous``     transmittance   a rotated, non-uniformly scaled box of constant RGB extinction
``transmittance``   transmittance   a smoke-like cloud of Gaussian blobs (64³ grid), albedo 0
``marschner_lobb``  emission        the Marschner–Lobb signal (64³) classified by ``threecolour``
``ct_like``         emission        :func:`mitvol.volumes.procedural.ct_like` (128³): ~95 % empty
``dense``           emission        a blob field (64³) classified into an almost opaque medium
==================  ==============  =============================================================

*Transmittance* scenes are absorbing (albedo 0) media in front of a white
environment (radiance 1), so every pixel's radiance is its transmittance: both
``raymarch`` and ``volpath`` render them. *Emission* scenes use mitvol's
``classified`` medium, which emits; Mitsuba 3.9's media do not, so ``volpath`` has
no counterpart for them.

Every scene is the box ``to_world · [-1, 1]³`` seen by a 35° perspective camera
from ``EYE``, far enough that the whole box is in view with a margin of background.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mitsuba as mi
import numpy as np

from mitvol import reference as R
from mitvol.io.scene_dict import classified_volume
from mitvol.transfer import Piecewise, ThreeColour
from mitvol.volumes import procedural

ST = mi.ScalarTransform4f

EYE = (3.0, 2.4, 3.5)
TARGET = (0.0, 0.0, 0.0)
UP = (0.0, 0.0, 1.0)
FOV = 35.0
WHITE = (1.0, 1.0, 1.0)

# ------------------------------------------------------------------ media, as plain data

@dataclass(frozen=True)
class Homogeneous:
    """Constant extinction (RGB), albedo 0."""
    sigma: tuple[float, float, float]


@dataclass(frozen=True)
class Grid:
    """Mitsuba's ``heterogeneous`` medium: ``σ = scale · grid``, albedo 0."""
    data: np.ndarray
    scale: float


@dataclass(frozen=True)
class Classified:
    """mitvol's ``classified`` medium under a piecewise-linear transfer function,
    given by its control points: ``opacity`` ``[(u, σ)]`` in extinction units and
    ``colour`` ``[(u, (r, g, b))]``; the data range is ``[0, 1]``."""
    data: np.ndarray
    opacity: tuple
    colour: tuple
    scale: float = 1.0
    three_colour: bool = False       # build it as a ``threecolour`` TF (colour points low, mid, high)


@dataclass(frozen=True)
class Scene:
    name: str
    kind: str
    title: str
    medium: Homogeneous | Grid | Classified
    to_world: np.ndarray = field(default_factory=lambda: np.eye(4))
    background: tuple[float, float, float] = WHITE

    @property
    def resolution(self) -> tuple[int, int, int] | None:
        """Voxels ``(x, y, z)`` of the scene's grid (None for the homogeneous box)."""
        data = getattr(self.medium, "data", None)
        return None if data is None else tuple(int(n) for n in data.shape[2::-1])

    @property
    def max_colour(self) -> float:
        """The brightest emitted colour channel (0: the medium only absorbs)."""
        if isinstance(self.medium, Classified):
            return float(max(max(c) for _, c in self.medium.colour))
        return 0.0

    @property
    def default_step(self) -> float:
        """Half the smallest voxel extent, raymarch's own default (for a grid filling the box);
        a fiftieth of the box's smallest extent for the homogeneous box."""
        extent = 2.0 * np.linalg.norm(self.to_world[:3, :3], axis=0)
        res = self.resolution
        return float(np.min(extent / (50.0 if res is None else np.asarray(res)))) * (1.0 if res is None else 0.5)

    @property
    def empty_at_faces(self) -> bool:
        """Whether the extinction vanishes on the box's faces (its outer layer of voxels)."""
        m = self.medium
        if isinstance(m, Homogeneous):
            return max(m.sigma) == 0.0
        d = np.asarray(m.data, np.float64)
        outer = np.concatenate([d[[0, -1]].ravel(), d[:, [0, -1]].ravel(), d[:, :, [0, -1]].ravel()])
        if isinstance(m, Classified):
            outer = np.interp(outer, [u for u, _ in m.opacity], [v for _, v in m.opacity])
        return bool(np.all(outer == 0.0))

    def predicted_order(self, jitter: bool) -> tuple[float | None, str]:
        """The order in the step size the scheme predicts here, and why (None: exact).

        Jitter off, the midpoint rule: 2 (the trilinear field and the TF kink in
        finitely many steps per ray). Jitter on, per ray: the offset rule's error
        starts with ``(ξ - ½)·h·(f(b) - f(a))`` for an integrand ``f`` on ``[a, b]``: first
        order, unless the medium is empty at the faces where rays enter and leave, when
        that term vanishes and the kinks leave second order. A constant medium is
        integrated exactly by every step, whatever its offset.
        """
        if isinstance(self.medium, Homogeneous):
            return None, "exact: constant σ per step"
        if not jitter:
            return 2.0, "midpoint rule"
        if self.empty_at_faces:
            return 2.0, "offset rule, σ = 0 where rays enter and leave"
        return 1.0, "offset rule, σ ≠ 0 at the faces"

    # -------------------------------------------------------------- Mitsuba

    def shape_dict(self) -> dict:
        m, box = self.medium, ST(self.to_world)
        if isinstance(m, Classified):
            return classified_volume(m.data, self._transfer_function(), box, (0.0, 1.0), m.scale)
        if isinstance(m, Homogeneous):
            # An RGB extinction above 1 is no reflectance: scale a [0, 1] colour.
            peak = max(m.sigma)
            medium = {"type": "homogeneous", "albedo": 0.0, "scale": peak,
                      "sigma_t": {"type": "rgb", "value": [s / peak for s in m.sigma]}}
        else:
            medium = {"type": "heterogeneous", "albedo": 0.0, "scale": float(m.scale),
                      "sigma_t": {"type": "gridvolume", "to_world": ST(R.default_grid_to_world(self.to_world)),
                                  "grid": mi.VolumeGrid(np.ascontiguousarray(m.data[..., None], np.float32))}}
        return {"type": "cube", "to_world": box, "bsdf": {"type": "null"}, "interior": medium}

    def _transfer_function(self):
        m = self.medium
        if m.three_colour:
            (_, low), (mid_at, mid), (_, high) = m.colour
            return ThreeColour(low, mid, high, mid_at, opacity=list(m.opacity))
        return Piecewise(colour=[(u, tuple(c)) for u, c in m.colour], opacity=list(m.opacity))

    def load(self, integrator: dict, sampler: dict, width: int, height: int | None = None) -> mi.Scene:
        """The Mitsuba scene: this volume before a constant environment, seen by the
        benchmark camera on a box-filtered ``width × height`` film."""
        return mi.load_dict({
            "type": "scene",
            "integrator": integrator,
            "sensor": {"type": "perspective", "fov": FOV, "sampler": sampler,
                       "to_world": ST().look_at(origin=EYE, target=TARGET, up=UP),
                       "film": {"type": "hdrfilm", "width": int(width), "height": int(height or width),
                                "rfilter": {"type": "box"}, "pixel_format": "rgb"}},
            "volume": self.shape_dict(),
            "env": {"type": "constant", "radiance": {"type": "rgb", "value": list(self.background)}},
        })

    # -------------------------------------------------------------- reference

    def reference_medium(self):
        """The same medium for :func:`mitvol.reference.integrate` (float64)."""
        m = self.medium
        if isinstance(m, Homogeneous):
            return R.HomogeneousMedium(self.to_world, np.array(m.sigma))
        if isinstance(m, Grid):
            # The float32 values the renderer sees, so that the reference is exact for them.
            return R.GridMedium(m.data.astype(np.float32), self.to_world, m.scale)
        tf = R.TransferFunction([u for u, _ in m.opacity], [s for _, s in m.opacity],
                                [u for u, _ in m.colour], [c for _, c in m.colour])
        return R.ClassifiedMedium(m.data.astype(np.float32), self.to_world, tf, (0.0, 1.0), m.scale)

    def rays(self, width: int, height: int | None = None, offsets=None):
        """The camera's rays through pixel centres (or ``offsets`` within each pixel),
        as :func:`mitvol.reference.pixel_rays` gives them."""
        return R.pixel_rays(int(width), int(height or width), R.look_at(EYE, TARGET, UP), FOV, offsets=offsets)


# ------------------------------------------------------------------ fields

def blobs(n: int, count: int, seed: int, width=(0.12, 0.35)) -> np.ndarray:
    """A smooth field of ``count`` random Gaussian blobs at the texel centres of an ``n³``
    grid on ``[-1, 1]³``, normalised to a maximum of 1 (float32, deterministic)."""
    rng = np.random.default_rng(seed)
    x, y, z = procedural.grid(n)
    out = np.zeros((n, n, n))
    for _ in range(count):
        c = rng.uniform(-0.55, 0.55, 3)
        s = rng.uniform(*width)
        out += rng.uniform(0.4, 1.0) * (np.exp(-(x - c[0]) ** 2 / (2 * s * s))
                                        * np.exp(-(y - c[1]) ** 2 / (2 * s * s))
                                        * np.exp(-(z - c[2]) ** 2 / (2 * s * s)))
    return (out / out.max()).astype(np.float32)


# ------------------------------------------------------------------ the scenes

def _homogeneous(n):
    axis = np.array([1.0, 2.0, 0.5]) / math.sqrt(5.25)
    box = np.array((ST().rotate(list(axis), 25.0) @ ST().scale([0.9, 0.7, 0.8])).matrix, np.float64)
    return Scene("homogeneous", "transmittance", "Homogeneous box (RGB extinction)",
                 Homogeneous((0.6, 1.0, 1.6)), box)


def _transmittance(n):
    # Denser blobs in a haze that thickens downwards, from σ = 0 at the top face to 1.8
    # at the bottom: rays enter and leave at different extinctions.
    z = procedural.grid(n)[2]
    haze = np.broadcast_to(0.15 * (1.0 - z), (n, n, n))
    return Scene("transmittance", "transmittance", f"Blob cloud in haze, albedo 0 ({n}³)",
                 Grid((haze + 0.7 * blobs(n, 40, seed=7, width=(0.04, 0.16))).astype(np.float32), 6.0))


def _marschner_lobb(n):
    # The three-colour TF at its defaults (blue, white, red; mid at 0.5), opacity off below 0.3.
    return Scene("marschner_lobb", "emission", f"Marschner–Lobb, three-colour TF ({n}³)",
                 Classified(procedural.marschner_lobb(n),
                            opacity=((0.0, 0.0), (0.3, 0.0), (1.0, 6.0)),
                            colour=((0.0, (0.0, 0.0, 1.0)), (0.5, (1.0, 1.0, 1.0)), (1.0, (1.0, 0.0, 0.0))),
                            three_colour=True))


def _ct_like(n):
    # Air (0) is transparent; leaves, soil, wood and pot rise in extinction and change colour.
    return Scene("ct_like", "emission", f"CT-like potted tree, mostly empty ({n}³)",
                 Classified(procedural.ct_like(n),
                            opacity=((0.0, 0.0), (0.2, 0.0), (0.3, 3.0), (0.45, 6.0), (0.6, 12.0), (0.9, 30.0)),
                            colour=((0.0, (0.0, 0.0, 0.0)), (0.3, (0.2, 0.7, 0.2)), (0.45, (0.45, 0.3, 0.15)),
                                    (0.6, (0.7, 0.5, 0.3)), (0.9, (0.85, 0.4, 0.25)))),
                 background=(0.1, 0.1, 0.12))


def _dense(n):
    # Extinction 4 to 60 per unit length (optical depth up to ~1 per voxel): a fog that
    # turns into a surface, with no empty border.
    return Scene("dense", "emission", f"Dense, nearly opaque blobs ({n}³)",
                 Classified(blobs(n, 24, seed=11),
                            opacity=((0.0, 4.0), (0.3, 20.0), (1.0, 60.0)),
                            colour=((0.0, (0.2, 0.2, 0.6)), (0.5, (0.9, 0.8, 0.5)), (1.0, (0.9, 0.2, 0.1)))),
                 background=(0.1, 0.1, 0.12))


#: name -> (builder taking the grid resolution, default resolution, kind)
SCENES = {
    "homogeneous": (_homogeneous, None, "transmittance"),
    "transmittance": (_transmittance, 32, "transmittance"),
    "marschner_lobb": (_marschner_lobb, 64, "emission"),
    "ct_like": (_ct_like, 128, "emission"),
    "dense": (_dense, 64, "emission"),
}


def check_names(requested) -> list[str]:
    """``requested`` scene names, refused by name if unknown."""
    unknown = [n for n in requested if n not in SCENES]
    if unknown:
        raise ValueError(f"unknown scene(s) {', '.join(map(repr, unknown))}: expected some of {', '.join(SCENES)}")
    return list(requested)


_CACHE: dict = {}


def make(name: str, n: int | None = None) -> Scene:
    """The scene ``name`` at grid resolution ``n`` (default: the scene's own); cached."""
    check_names([name])
    build, default, _ = SCENES[name]
    key = (name, n or default)
    if key not in _CACHE:
        _CACHE[key] = build(n or default)
    return _CACHE[key]
