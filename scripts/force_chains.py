"""Render the force chains of a pdem run's last contact frame to a PNG (pvpython script).

    pvpython --force-offscreen-rendering scripts/force_chains.py OUT_DIR PNG [WIDTH HEIGHT]

(``xvfb-run -a`` in front without a display.) OUT_DIR holds ``contacts.pvd`` (a run with
``[output] contacts = true``) and ``particles.xmf``. The contacts are drawn as tubes between
the centres, thickness and colour by the normal force ``fn`` (cell data moved to
the points, so that the tube radius can follow it), among the particles as translucent
spheres, seen from the front (-y), as the README's recipe does by hand. On a loaded machine
ParaView sometimes fails to open its X window ("bad X server connection"): run it again.

docs/force-chains.png was made from::

    python -m pdem run sandpile --steps 200000 --out chains --set output.contacts=true \\
        --set output.interval=0.1 --set simulation.max_impact_speed=1.5 \\
        --set interactions.0.restitution=0.5 --set interactions.1.restitution=0.5 \\
        --set inlets.0.count=400 --set inlets.0.rate=4000.0 \\
        --set 'inlets.0.region={ lo = [0.13, 0.0, 0.01], hi = [0.1969, 0.03, 0.08] }' \\
        --set 'inlets.0.velocity=[0.5, 0.0, -0.5]'
    xvfb-run -a pvpython --force-offscreen-rendering scripts/force_chains.py chains \\
        docs/force-chains.png 900 300

then reduced to 128 colours (Pillow: ``Image.open(p).convert("RGB").quantize(128).save(p,
optimize=True)``) to keep it small.
"""
import sys

from paraview.simple import (CellDatatoPointData, ColorBy, ExtractSurface,
                             GetActiveViewOrCreate, GetScalarBar, Glyph, OpenDataFile,
                             PVDReader, Render, SaveScreenshot, Show, Tube, UpdatePipeline)

out, png = sys.argv[1], sys.argv[2]
size = [int(sys.argv[3]), int(sys.argv[4])] if len(sys.argv) > 4 else [900, 300]

contacts = PVDReader(FileName=out + "/contacts.pvd")
last = contacts.TimestepValues[-1] if contacts.TimestepValues else 0.0
UpdatePipeline(time=last, proxy=contacts)
points = CellDatatoPointData(Input=contacts)
tubes = Tube(Input=ExtractSurface(Input=points))    # Tube takes poly data
tubes.Scalars = ["POINTS", "fn"]
tubes.VaryRadius = "By Scalar"
tubes.Radius = 0.0003
tubes.RadiusFactor = 4.0
tubes.NumberofSides = 12

view = GetActiveViewOrCreate("RenderView")
view.ViewSize = size
view.ViewTime = last
view.UseColorPaletteForBackground = 0
view.Background = [1.0, 1.0, 1.0]
view.OrientationAxesVisibility = 0

grains = Glyph(Input=OpenDataFile(out + "/particles.xmf"), GlyphType="Sphere")
grains.ScaleArray = ["POINTS", "radius"]
grains.ScaleFactor = 2.0
grains.GlyphMode = "All Points"
shown = Show(grains, view)
shown.ColorArrayName = ["POINTS", ""]
shown.DiffuseColor = [0.75, 0.75, 0.75]
shown.Opacity = 0.25

# walls.vtu is left out: seen from the front, the front and back walls would cover the pile

chains = Show(tubes, view)
ColorBy(chains, ("POINTS", "fn"))
lut = chains.LookupTable
lut.ApplyPreset("Inferno (matplotlib)", True)
lut.InvertTransferFunction()
chains.SetScalarBarVisibility(view, True)
bar = GetScalarBar(lut, view)
bar.Title = "normal force fn [N]"
bar.ComponentTitle = ""
bar.TitleColor = bar.LabelColor = [0.1, 0.1, 0.1]
bar.WindowLocation = "Upper Left Corner"     # the empty space above the pile
bar.Orientation = "Horizontal"

Render(view)          # the first render places the camera on everything: then move it
# the pile against the baffle (x = 0.2 m), from the front
view.CameraPosition = [0.145, -0.5, 0.02]
view.CameraFocalPoint = [0.145, 0.015, 0.02]
view.CameraViewUp = [0, 0, 1]
view.CameraParallelProjection = 1
view.CameraParallelScale = 0.025
Render(view)
SaveScreenshot(png, view, ImageResolution=size)
print(f"wrote {png} (t = {last} s)")
