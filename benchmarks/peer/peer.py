"""The peer scene of issue 7, shared by mitvol's and VTK's renderers.

A 256³ Marschner–Lobb volume filling the unit cube, 512×512, eye (2.2, 1.8, 2.6)
looking at the cube's centre, up +z, 35° field of view, trilinear, step 1/512 of the
side, colour blue → white → red, opacity 0 up to intensity 0.3 then linear to 0.8
at 1.0 with unit distance one voxel, early termination at opacity 0.99. The volume is
``mitvol.volumes.procedural.marschner_lobb(N)``.
"""

from __future__ import annotations

RES = 512
N = 256
EYE = (2.2, 1.8, 2.6)
CENTRE = (0.5, 0.5, 0.5)
UP = (0.0, 0.0, 1.0)
FOV = 35.0
STEP = 1.0 / 512
UNIT_DISTANCE = 1.0 / N                         # per-sample opacities are given per voxel
COLOURS = ((0.0, (0.0, 0.0, 1.0)), (0.5, (1.0, 1.0, 1.0)), (1.0, (1.0, 0.0, 0.0)))
OPACITY = ((0.0, 0.0), (0.3, 0.0), (1.0, 0.8))  # (intensity, opacity per unit distance)
ERT = 0.99
# Blinn–Phong for the shaded variant: a headlight, VTK's default light.
AMBIENT, DIFFUSE, SPECULAR, SHININESS = 0.1, 0.7, 0.2, 10.0
