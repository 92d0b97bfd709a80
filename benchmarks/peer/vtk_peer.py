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
    """The peer scene set up once in VTK; :meth:`frame` times one render.

    The defaults are the peer comparison's (the fixed-point caster, composite, the peer
    transfer function, white background). ``blend`` names a blend mode as VTK's setter
    does (``"Composite"``, ``"MaximumIntensity"``, ``"MinimumIntensity"``,
    ``"AverageIntensity"``, ``"Additive"``, ``"IsoSurface"``); ``mapper`` is
    ``"fixed_point"`` (``vtkFixedPointVolumeRayCastMapper``) or ``"gpu"``
    (``vtkGPUVolumeRayCastMapper``, on OSMesa's llvmpipe here); ``colours`` and ``opacity``
    replace the transfer function's points, ``iso_values`` are the GPU mapper's surfaces.
    """

    def __init__(self, data: np.ndarray, shaded: bool, res: int = RES, *, blend: str = "Composite",
                 mapper: str = "fixed_point", colours=COLOURS, opacity=OPACITY,
                 unit_distance: float = UNIT_DISTANCE, background=(1.0, 1.0, 1.0), iso_values=(),
                 step: float = STEP):
        import vtk
        from vtkmodules.util import numpy_support

        self._support = numpy_support
        nz, ny, nx = data.shape
        image = vtk.vtkImageData()
        image.SetDimensions(nx, ny, nz)
        image.SetSpacing(1.0 / nx, 1.0 / ny, 1.0 / nz)
        image.SetOrigin(0.5 / nx, 0.5 / ny, 0.5 / nz)
        image.GetPointData().SetScalars(numpy_support.numpy_to_vtk(np.ascontiguousarray(data).ravel(), deep=True))

        colour = vtk.vtkColorTransferFunction()
        for x, rgb in colours:
            colour.AddRGBPoint(x, *rgb)
        opacity_function = vtk.vtkPiecewiseFunction()
        for x, a in opacity:
            opacity_function.AddPoint(x, a)

        prop = vtk.vtkVolumeProperty()
        prop.SetColor(colour)
        prop.SetScalarOpacity(opacity_function)
        prop.SetScalarOpacityUnitDistance(unit_distance)
        prop.SetInterpolationTypeToLinear()
        if shaded:
            prop.ShadeOn()
            prop.SetAmbient(AMBIENT)
            prop.SetDiffuse(DIFFUSE)
            prop.SetSpecular(SPECULAR)
            prop.SetSpecularPower(SHININESS)
        for i, v in enumerate(iso_values):
            prop.GetIsoSurfaceValues().SetValue(i, v)

        if mapper == "fixed_point":
            volume_mapper = vtk.vtkFixedPointVolumeRayCastMapper()
            volume_mapper.SetNumberOfThreads(os.cpu_count() or 1)
        elif mapper == "gpu":
            volume_mapper = vtk.vtkGPUVolumeRayCastMapper()
        else:
            raise ValueError(f"VtkPeer: mapper = {mapper!r} is invalid: expected 'fixed_point' or 'gpu'")
        volume_mapper.SetInputData(image)
        volume_mapper.SetAutoAdjustSampleDistances(False)
        volume_mapper.SetSampleDistance(step)
        volume_mapper.SetImageSampleDistance(1.0)
        if hasattr(volume_mapper, "SetInteractiveSampleDistance"):
            volume_mapper.SetInteractiveSampleDistance(step)
        getattr(volume_mapper, f"SetBlendModeTo{blend}")()
        self.mapper = volume_mapper

        self.volume = vtk.vtkVolume()
        self.volume.SetMapper(volume_mapper)
        self.volume.SetProperty(prop)
        self.renderer = renderer = vtk.vtkRenderer()
        renderer.AddVolume(self.volume)
        renderer.SetBackground(*background)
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
        t0 = time.perf_counter()
        self.window.Render()                   # warm-up: builds the mapper's tables (GPU: compiles shaders)
        self.first_frame_s = time.perf_counter() - t0
        self._vtk = vtk

    def set_eye(self, eye) -> None:
        """Moves the camera to ``eye``, still looking at the cube's centre (no render)."""
        self.renderer.GetActiveCamera().SetPosition(*eye)
        self.renderer.ResetCameraClippingRange()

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
