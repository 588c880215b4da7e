"""Open a Gossamer run in ParaView: threads as tubes, the spider as a sphere, coloured by a point array.

Headless (ParaView's own Python, not the project's virtual environment):

    xvfb-run -a pvbatch docs/paraview_tubes.py RUN_DIR --screenshot threads.png
    xvfb-run -a pvbatch docs/paraview_tubes.py RUN_DIR --color-by charge --animation anim/frame.png

In the ParaView GUI: View > Python Shell > Run Script runs it with no
arguments on the run directory in the environment variable GOSSAMER_RUN (or
the current directory) and leaves the pipeline open for you to explore.

Options: --color-by ARRAY (any point array; vectors by magnitude; default
tension), --tube-scale X (drawn tube radius / thread radius; default 5000 for
a 0.5 m thread), --time T (s, the frame shown and saved; default the last),
--size W H (pixels), --screenshot FILE, --animation FILE (one picture per
frame, FILE gets a 4-digit frame number), --info FILE (JSON: the times, point
count and arrays ParaView read; the test suite checks these).

Written against ParaView 5.11 (Debian 12's paraview + python3-paraview).
"""

import argparse
import json
import math
import os
import sys
import tomllib

from paraview.simple import (  # noqa: F401 - the ParaView pipeline API
    AnnotateTimeFilter, ColorBy, ExtractSurface, GetActiveViewOrCreate, GetAnimationScene,
    GetColorTransferFunction, GetScalarBar, Glyph, Hide, PVDReader, Render, SaveScreenshot, Show,
    Text, Threshold, Tube,
)

UNITS = {"velocity": "m/s", "charge": "C", "curvature": "1/m", "tension": "N"}


def nice(value):
    """The 1, 2, 5 x 10^k number at or below ``value``."""
    exponent = math.floor(math.log10(value))
    mantissa = value / 10.0 ** exponent * (1 + 1e-12)
    return next(s for s in (5.0, 2.0, 1.0) if s <= mantissa) * 10.0 ** exponent


def arguments(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("run_dir", nargs="?", default=os.environ.get("GOSSAMER_RUN", "."))
    p.add_argument("--color-by", default="tension")
    p.add_argument("--tube-scale", type=float)
    p.add_argument("--time", type=float)
    p.add_argument("--size", type=int, nargs=2, default=[600, 800], metavar=("W", "H"))
    p.add_argument("--screenshot")
    p.add_argument("--animation")
    p.add_argument("--info")
    return p.parse_args(argv)


def side_view(view, reader, time):
    """Parallel projection looking along +x onto the y-z plane (where two threads spread), z up,
    the frame at ``time`` filling the picture."""
    reader.UpdatePipeline(time)
    x0, x1, y0, y1, z0, z1 = reader.GetDataInformation().GetBounds()
    centre = [0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.5 * (z0 + z1)]
    view.CameraParallelProjection = 1
    view.CameraFocalPoint = centre
    view.CameraPosition = [centre[0] - 10.0 * max(z1 - z0, y1 - y0, 1e-6), centre[1], centre[2]]
    view.CameraViewUp = [0.0, 0.0, 1.0]
    aspect = view.ViewSize[0] / view.ViewSize[1]
    view.CameraParallelScale = 0.6 * max(z1 - z0, (y1 - y0) / aspect, 1e-6)


def main(argv):
    args = arguments(argv)
    run = os.path.abspath(args.run_dir)
    with open(os.path.join(run, "case.toml"), "rb") as f:
        case = tomllib.load(f)
    r_t, length = case["threads"]["radius"], case["threads"]["length"]
    r_s = case["spider"]["radius"]
    scale = args.tube_scale or nice(0.004 * length / r_t)  # tubes 0.4 % of the thread length thick

    reader = PVDReader(registrationName="threads", FileName=os.path.join(run, "threads.pvd"))
    reader.UpdatePipelineInformation()
    times = reader.TimestepValues
    times = [float(t) for t in times] if isinstance(times, (list, tuple)) or hasattr(times, "__len__") \
        else [float(times)]
    time = times[-1] if args.time is None else min(times, key=lambda t: abs(t - args.time))

    # Threads: the poly-line cells (thread index >= 0) as tubes.
    threads = Threshold(registrationName="threads only", Input=reader)
    threads.Scalars = ["CELLS", "thread"]
    threads.LowerThreshold, threads.UpperThreshold = -0.5, 1.0e9
    surface = ExtractSurface(registrationName="lines", Input=threads)
    tubes = Tube(registrationName="tubes", Input=surface)
    tubes.Radius = r_t * scale
    tubes.NumberofSides = 16
    tubes.Capping = 1
    # Spider: the vertex cell (thread index -1) as a sphere, at least three tube radii wide.
    spider = Threshold(registrationName="spider only", Input=reader)
    spider.Scalars = ["CELLS", "thread"]
    spider.LowerThreshold, spider.UpperThreshold = -1.5, -0.5
    spider_radius = max(r_s, 3.0 * r_t * scale)
    sphere = Glyph(registrationName="spider sphere", Input=spider, GlyphType="Sphere")
    sphere.ScaleArray = ["POINTS", "No scale array"]
    sphere.ScaleFactor = 2.0 * spider_radius  # the glyph sphere has radius 0.5
    sphere.GlyphMode = "All Points"

    view = GetActiveViewOrCreate("RenderView")
    view.ViewSize = list(args.size)
    view.OrientationAxesVisibility = 0
    if hasattr(view, "UseColorPaletteForBackground"):
        view.UseColorPaletteForBackground = 0
    view.Background = [1.0, 1.0, 1.0]
    view.ViewTime = time

    shown = Show(tubes, view)
    ColorBy(shown, ("POINTS", args.color_by, "Magnitude"))
    lut = GetColorTransferFunction(args.color_by)
    lut.ApplyPreset("Viridis (matplotlib)", True)
    tubes.UpdatePipeline(time)
    info = tubes.PointData[args.color_by].GetRange(-1)
    lut.RescaleTransferFunction(info[0], info[1] if info[1] > info[0] else info[0] + 1e-30)
    bar = GetScalarBar(lut, view)
    unit = "N" if args.color_by.startswith("force_") else UNITS.get(args.color_by, "")
    bar.Title, bar.ComponentTitle = f"{args.color_by} ({unit})" if unit else args.color_by, ""
    bar.TitleColor = bar.LabelColor = [0.0, 0.0, 0.0]
    bar.WindowLocation, bar.Position, bar.ScalarBarLength = "Any Location", [0.76, 0.25], 0.45
    bar.AutomaticLabelFormat, bar.LabelFormat, bar.RangeLabelFormat = 0, "%-#.2e", "%-#.2e"
    shown.SetScalarBarVisibility(view, True)
    ball = Show(sphere, view)
    ball.ColorArrayName = ["POINTS", ""]  # one solid colour
    ball.AmbientColor = ball.DiffuseColor = [0.3, 0.3, 0.3]

    clock = AnnotateTimeFilter(registrationName="time", Input=reader)
    clock.Format = "t = {time:.4g} s"
    label = Show(clock, view)
    label.Color, label.WindowLocation = [0.0, 0.0, 0.0], "Upper Left Corner"
    note = Text(registrationName="scale note")
    note.Text = f"tube radius x {scale:g}, spider radius x {spider_radius / r_s:.3g}"
    caption = Show(note, view)
    caption.Color, caption.WindowLocation, caption.FontSize = [0.0, 0.0, 0.0], "Lower Left Corner", 12

    side_view(view, reader, time)
    Render(view)
    if args.screenshot:
        SaveScreenshot(args.screenshot, view, ImageResolution=list(args.size))
    if args.animation:
        stem, ext = os.path.splitext(args.animation)
        os.makedirs(os.path.dirname(os.path.abspath(args.animation)), exist_ok=True)
        scene = GetAnimationScene()
        scene.UpdateAnimationUsingDataTimeSteps()
        for k, t in enumerate(times):
            scene.AnimationTime = t
            side_view(view, reader, t)  # the camera follows the rising spider
            SaveScreenshot(f"{stem}.{k:04d}{ext or '.png'}", view, ImageResolution=list(args.size))
        view.ViewTime = time
    if args.info:
        reader.UpdatePipeline(time)
        data = reader.GetDataInformation()
        tubes.UpdatePipeline(time)
        report = {
            "times": times,
            "time_shown": time,
            "points": data.GetNumberOfPoints(),
            "cells": data.GetNumberOfCells(),
            "point_arrays": sorted(reader.PointData.keys()),
            "cell_arrays": sorted(reader.CellData.keys()),
            "field_arrays": sorted(reader.FieldData.keys()),
            "tube_points": tubes.GetDataInformation().GetNumberOfPoints(),
            "tube_bounds": list(tubes.GetDataInformation().GetBounds()),
            "color_range": list(info),
            "tube_radius": r_t * scale,
        }
        with open(args.info, "w") as f:
            json.dump(report, f, indent=2)


if __name__ == "__main__":
    main(sys.argv[1:])
