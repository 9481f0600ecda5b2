"""Run by ParaView's own Python (pvpython): open a sootdem .pvd, report what ParaView sees, save a PNG.

Usage: pvpython paraview_check.py FRAMES.pvd OUT.png ; prints one JSON line.
"""

import json
import sys

from paraview.simple import CreateRenderView, PVDReader, ResetCamera, SaveScreenshot, Show, servermanager

reader = PVDReader(FileName=sys.argv[1])
reader.UpdatePipeline()
times = list(reader.TimestepValues) if hasattr(reader.TimestepValues, "__len__") else [reader.TimestepValues]
data = servermanager.Fetch(reader)
if data.IsA("vtkMultiBlockDataSet"):
    data = data.GetBlock(0)
radius = data.GetPointData().GetArray("radius")
view = CreateRenderView()
view.ViewSize = [320, 240]
Show(reader, view)
ResetCamera(view)
SaveScreenshot(sys.argv[2], view)
print(json.dumps({"n_times": len(times), "times": times, "n_points": data.GetNumberOfPoints(),
                  "has_radius": radius is not None,
                  "radius_range": list(radius.GetRange()) if radius is not None else None}))
