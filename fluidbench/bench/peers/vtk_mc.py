"""VTK's ``vtkFlyingEdges3D`` on the shared field.

VTK's wheel runs its SMP filters sequentially unless a threaded backend is chosen, so the
``STDThread`` backend is set with the point's thread count (recorded in the row).  The time is
``Update()``: points and triangles (an indexed mesh, without normals) into memory, the work
fluidbench's ``compact`` row times on the GPU (whose vertices also carry normals).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from fluidbench.bench.peers.work import mesh_metrics, mesh_work


class FlyingEdges:
    def __init__(self, params: Mapping[str, Any]) -> None:
        from vtkmodules.util.numpy_support import numpy_to_vtk, vtk_to_numpy
        from vtkmodules.vtkCommonCore import vtkSMPTools, vtkVersion
        from vtkmodules.vtkCommonDataModel import vtkImageData
        from vtkmodules.vtkFiltersCore import vtkFlyingEdges3D

        self.threads = int(params.get("threads", 1))
        vtkSMPTools.SetBackend("STDThread")
        vtkSMPTools.Initialize(self.threads)
        self.backend = vtkSMPTools.GetBackend()
        self.version = vtkVersion.GetVTKVersion()
        self.to_numpy = vtk_to_numpy
        self.work = w = mesh_work(int(params["S"]), int(params.get("seed", 0)))
        image = vtkImageData()
        image.SetDimensions(w.samples, w.samples, w.samples)
        image.SetSpacing(w.spacing, w.spacing, w.spacing)
        # VTK's point order is x fastest: the [i, j, k] = (x, y, z) array in Fortran order.
        scalars = numpy_to_vtk(np.ravel(w.field, order="F"), deep=True)
        image.GetPointData().SetScalars(scalars)
        self.filter = vtkFlyingEdges3D()
        self.filter.SetInputData(image)
        self.filter.SetValue(0, w.iso)
        self.filter.ComputeNormalsOff()
        self.filter.ComputeGradientsOff()
        self.filter.ComputeScalarsOff()

    def setup(self) -> None:
        self.filter.Modified()  # else Update() returns the cached output in no time

    def run(self) -> dict[str, float]:
        start = time.perf_counter()
        self.filter.Update()
        return {"mesh": (time.perf_counter() - start) * 1e3}

    def info(self) -> dict[str, Any]:
        out = self.filter.GetOutput()
        vertices = self.to_numpy(out.GetPoints().GetData())
        cells = self.to_numpy(out.GetPolys().GetConnectivityArray()).reshape(-1, 3)
        return {"S": self.work.samples, "renderer": f"VTK {self.version} ({self.backend})",
                "threads": self.threads, **mesh_metrics(vertices, cells)}


PEERS = {"vtk-flyingedges": FlyingEdges}
