"""VTK's ``vtkFixedPointVolumeRayCastMapper`` on the peer scene, offscreen (OSMesa).

Run with ``VTK_DEFAULT_OPENGL_WINDOW=vtkOSOpenGLRenderWindow`` (set below before VTK
loads). The volume's points sit at the texel centres of mitvol's grid (origin
½ voxel, spacing 1 voxel), so both tools sample the same trilinear field; VTK's
volume ends at the outermost points, half a voxel inside the cube.
"""

from __future__ import annotations

import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkOSOpenGLRenderWindow")
if __package__ in (None, ""):               # run as a script: import the suite as the package it is
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import numpy as np  # noqa: E402

from benchmarks.peer.peer import (AMBIENT, CENTRE, COLOURS, DIFFUSE, EYE, FOV, N, OPACITY, RES,  # noqa: E402
                                  SHININESS, SPECULAR, STEP, UNIT_DISTANCE, UP)


class VtkPeer:
    """The peer scene set up once in VTK; :meth:`frame` times one render."""

    def __init__(self, data: np.ndarray, shaded: bool, res: int = RES):
        import vtk
        from vtk.util import numpy_support

        self._support = numpy_support
        image = vtk.vtkImageData()
        image.SetDimensions(N, N, N)
        image.SetSpacing(1.0 / N, 1.0 / N, 1.0 / N)
        image.SetOrigin(0.5 / N, 0.5 / N, 0.5 / N)
        image.GetPointData().SetScalars(numpy_support.numpy_to_vtk(np.ascontiguousarray(data).ravel(), deep=True))

        colour = vtk.vtkColorTransferFunction()
        for x, rgb in COLOURS:
            colour.AddRGBPoint(x, *rgb)
        opacity = vtk.vtkPiecewiseFunction()
        for x, a in OPACITY:
            opacity.AddPoint(x, a)

        prop = vtk.vtkVolumeProperty()
        prop.SetColor(colour)
        prop.SetScalarOpacity(opacity)
        prop.SetScalarOpacityUnitDistance(UNIT_DISTANCE)
        prop.SetInterpolationTypeToLinear()
        if shaded:
            prop.ShadeOn()
            prop.SetAmbient(AMBIENT)
            prop.SetDiffuse(DIFFUSE)
            prop.SetSpecular(SPECULAR)
            prop.SetSpecularPower(SHININESS)

        mapper = vtk.vtkFixedPointVolumeRayCastMapper()
        mapper.SetInputData(image)
        mapper.SetAutoAdjustSampleDistances(False)
        mapper.SetSampleDistance(STEP)
        mapper.SetInteractiveSampleDistance(STEP)
        mapper.SetImageSampleDistance(1.0)
        mapper.SetNumberOfThreads(os.cpu_count() or 1)

        self.volume = vtk.vtkVolume()
        self.volume.SetMapper(mapper)
        self.volume.SetProperty(prop)
        renderer = vtk.vtkRenderer()
        renderer.AddVolume(self.volume)
        renderer.SetBackground(1.0, 1.0, 1.0)
        camera = renderer.GetActiveCamera()
        camera.SetPosition(*EYE)
        camera.SetFocalPoint(*CENTRE)
        camera.SetViewUp(*UP)
        camera.SetViewAngle(FOV)
        renderer.ResetCameraClippingRange()
        self.window = vtk.vtkRenderWindow()
        self.window.SetOffScreenRendering(1)
        self.window.AddRenderer(renderer)
        self.window.SetSize(res, res)
        self.window.Render()                   # warm-up: builds the mapper's tables
        self._vtk = vtk

    def frame(self) -> float:
        self.volume.Modified()
        t0 = time.perf_counter()
        self.window.Render()
        return time.perf_counter() - t0

    def image(self) -> np.ndarray:
        grab = self._vtk.vtkWindowToImageFilter()
        grab.SetInput(self.window)
        grab.ReadFrontBufferOff()
        grab.Update()
        out = grab.GetOutput()
        w, h, _ = out.GetDimensions()
        rgb = self._support.vtk_to_numpy(out.GetPointData().GetScalars()).reshape(h, w, -1)[::-1, :, :3]
        return rgb.astype(np.float32) / 255.0


def render_vtk(data: np.ndarray, shaded: bool, runs: int = 7):
    """Median frame time (s) over ``runs`` renders after a warm-up, the image, the times."""
    peer = VtkPeer(data, shaded)
    times = [peer.frame() for _ in range(runs)]
    return statistics.median(times), peer.image(), times


if __name__ == "__main__":
    from mitvol.volumes.procedural import marschner_lobb
    data = marschner_lobb(N)
    for shaded in (False, True):
        t, img, times = render_vtk(data, shaded)
        print(f"VTK fixed-point, shaded={shaded}: median {t * 1e3:.1f} ms  runs {[round(x * 1e3) for x in times]}")
